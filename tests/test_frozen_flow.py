"""The frozen-flow predictor: the wind it reads from the slopes, its prediction against persistence, drift."""

import numpy as np
import pytest

from aobook.atmosphere import single_layer
from aobook.config import SystemConfig
from aobook.loop import simulate
from aobook.predictors import FrozenFlowPredictor

N_SEQUENCES, N_FRAMES = 8, 100
SPEED = 15.0


def _slopes(direction, seed, noise=True, wind_speed=None, n_frames=N_FRAMES):
    """Slopes (arcsec) of one 15 m/s layer at magnitude 10; the same seed gives the same phase with or without noise."""
    return simulate(SystemConfig(magnitude=10, noise=noise), single_layer(wind_speed=SPEED, wind_direction=direction),
                    N_SEQUENCES, n_frames, seed=seed, latencies=(), progress=False, wind_speed=wind_speed).slopes


@pytest.fixture(scope="module")
def runs():
    """Noisy and noise-free slopes of the same phase, at three directions (deg)."""
    return {d: (_slopes(d, seed), _slopes(d, seed, noise=False)) for seed, d in enumerate((0.0, 45.0, 200.0))}


def _run(predictor, slopes):
    """Every frame's prediction, and the wind estimates after the last frame."""
    predictor.reset(len(slopes))
    predictions = np.stack([predictor.step(slopes[:, t]) for t in range(slopes.shape[1])], axis=1)
    return predictions, predictor.wind_speed, predictor.wind_direction


@pytest.mark.parametrize("direction", [0.0, 45.0, 200.0])
@pytest.mark.parametrize("noise", [True, False], ids=["magnitude 10", "noise-free"])
def test_it_recovers_the_simulated_wind(runs, direction, noise):
    slopes = runs[direction][0 if noise else 1]
    _, speed, heading = _run(FrozenFlowPredictor.from_config(SystemConfig(), lag_frames=6, forgetting_frames=50),
                             slopes)
    heading_error = (heading - direction + 180.0) % 360.0 - 180.0
    # measured (8 x 100 frames): mean speed 14.2-15.7 m/s, mean direction error within 2.5 deg
    assert abs(speed.mean() / SPEED - 1) < 0.10, speed
    assert abs(heading_error.mean()) < 10.0, heading_error
    assert np.all(np.abs(speed / SPEED - 1) < 0.2) and np.all(np.abs(heading_error) < 10.0), (speed, heading_error)


def test_its_prediction_beats_persistence_on_unseen_sequences(runs):
    # constants chosen on telemetry apart from the test: another direction, another seed
    tuned = FrozenFlowPredictor.tune(_slopes(120.0, seed=7), SystemConfig(magnitude=10), lags=(2, 6),
                                     forgetting=(20.0, 50.0))
    assert {row["lag_frames"] for row in tuned.metadata["selection"]} == {2, 6}
    first = 20                                    # frames scored, after the estimate has settled
    for direction, (noisy, clean) in runs.items():
        predicted, _, _ = _run(tuned, noisy)
        mse = np.mean((predicted[:, first - 1:-1] - clean[:, first:]) ** 2)
        persistence = np.mean((noisy[:, first - 1:-1] - clean[:, first:]) ** 2)
        # measured: 0.85-0.87 of persistence's MSE against the noise-free slopes of the same phase
        assert mse < 0.92 * persistence, (direction, mse, persistence)


def test_the_estimate_follows_a_step_in_the_wind_within_the_forgetting_time():
    n_frames, step, tau, lag = 160, 80, 10.0, 6
    speed = np.where(np.arange(n_frames) < step, 10.0, SPEED) * np.ones((N_SEQUENCES, 1))
    slopes = _slopes(0.0, seed=9, wind_speed=speed, n_frames=n_frames)
    predictor = FrozenFlowPredictor.from_config(SystemConfig(), lag_frames=lag, forgetting_frames=tau)
    predictor.reset(N_SEQUENCES)
    estimate = []
    for t in range(n_frames):
        predictor.step(slopes[:, t])
        estimate.append(predictor.wind_speed.mean())
    estimate = np.array(estimate)
    before = estimate[step - int(2 * tau):step]
    assert np.all(np.abs(before / 10.0 - 1) < 0.1), before
    # frame t pairs with t - lag: the new wind enters the correlation at step + lag
    settled = estimate[step + lag + int(tau):]
    assert np.all(np.abs(settled / SPEED - 1) < 0.1), settled


def test_reset_restarts_the_wind_at_the_prior_and_persistence_is_the_default():
    positions = [[0, 0], [1, 0], [0, 1], [1, 1]]
    frame = np.arange(8.0)
    blind = FrozenFlowPredictor(positions, 0.6, 150.0)
    blind.reset(1)
    np.testing.assert_array_equal(blind.step(frame), frame)          # no pair yet, no wind: persistence
    prior = FrozenFlowPredictor(positions, 0.6, 150.0, prior_wind=(45.0, 0.0))   # half a subaperture per frame
    prior.reset(1)
    out = prior.step(frame)
    # x slopes on the right column come half from the left one; the left column's source is outside: persistence
    np.testing.assert_allclose(out[[1, 3]], 0.5 * (frame[[0, 2]] + frame[[1, 3]]))
    np.testing.assert_allclose(out[[0, 2]], frame[[0, 2]])
    np.testing.assert_allclose(prior.wind, [[45.0, 0.0]])


def test_bad_geometry_and_constants_are_refused():
    with pytest.raises(ValueError, match="positions"):
        FrozenFlowPredictor([[0, 0], [0, 0]], 0.6, 150.0)
    with pytest.raises(ValueError, match="2 x 2"):
        FrozenFlowPredictor([[0, 0], [2, 0]], 0.6, 150.0)
    with pytest.raises(ValueError, match="forgetting_frames"):
        FrozenFlowPredictor.from_config(SystemConfig(), forgetting_frames=0.5)
    with pytest.raises(ValueError, match="lag_frames"):
        FrozenFlowPredictor.from_config(SystemConfig(), lag_frames=0)
