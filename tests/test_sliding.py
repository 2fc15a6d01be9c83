"""The sliding-window LMMSE filter: its fits are the ridge solution on exactly its window."""

import numpy as np
import pytest

from aobook.predictors import SlidingLinearPredictor, predict_sequences
from aobook.predictors.linear import normal_equations, persistence, ridge_solve


def _ar_slopes(n_sequences=2, n_frames=120, n_slopes=6, seed=4):
    rng = np.random.default_rng(seed)
    slopes = np.zeros((n_sequences, n_frames, n_slopes))
    for t in range(1, n_frames):
        slopes[:, t] = 0.8 * np.roll(slopes[:, t - 1], 1, axis=-1) + rng.standard_normal((n_sequences, n_slopes))
    return slopes


@pytest.mark.parametrize("latency", [1, 2])
def test_each_fit_is_the_ridge_solution_on_the_window_it_holds(latency):
    slopes = _ar_slopes()
    model = SlidingLinearPredictor(6, n_history=3, latency_frames=latency, ridge=1e-2, window_frames=40,
                                   refit_every=10)
    model.reset(2)
    for t in range(100):          # the tenth fit is made after frame 99 is measured
        model.step(slopes[:, t])
    assert model.n_fits == 10
    first = 100 - 40              # the window's targets: frames 60 to 99
    for b in range(2):
        gram, cross, n_rows = normal_equations(slopes[b:b + 1, :100], 3, latency, first_target=first)
        assert n_rows == 40
        expected = ridge_solve(gram, cross, 1e-2, towards=persistence(3, 6), constant=False)
        np.testing.assert_allclose(model.get_state()["weights"][b], expected, rtol=1e-8, atol=1e-10)


def test_it_is_persistence_before_its_first_fit_and_learns_the_dynamics_after():
    slopes = _ar_slopes(n_frames=400)
    model = SlidingLinearPredictor(6, n_history=1, ridge=1e-6, window_frames=200, refit_every=50)
    predicted = predict_sequences(model, slopes)
    np.testing.assert_array_equal(predicted[:, 1:50], slopes[:, :49].astype(np.float32))
    # the true one-step filter is a rolled 0.8: fitted on 200 frames (each weight's standard error is
    # about sqrt((1 - 0.8^2) / 200) = 0.04), every weight is within 0.15 of it
    weights = model.get_state()["weights"][0][:6]
    truth = 0.8 * np.roll(np.eye(6), 1, axis=1)
    assert np.abs(weights - truth).max() < 0.15
    late = slice(250, 400)
    persistence_mse = np.mean((slopes[:, late.start - 1:late.stop - 1] - slopes[:, late]) ** 2)
    assert np.mean((predicted[:, late] - slopes[:, late]) ** 2) < 0.7 * persistence_mse


def test_bad_constants_are_refused_by_name():
    with pytest.raises(ValueError, match="window_frames = 5 must be >= refit_every = 10"):
        SlidingLinearPredictor(6, window_frames=5, refit_every=10)
    with pytest.raises(ValueError, match="ridge"):
        SlidingLinearPredictor(6, ridge=-1.0)
    with pytest.raises(ValueError, match="n_history"):
        SlidingLinearPredictor(6, n_history=0)
