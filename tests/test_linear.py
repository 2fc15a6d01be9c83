"""Tests of the linear (LMMSE) predictors: exact recovery, streaming, selection, bad input."""

import numpy as np
import pytest

from aobook.predictors import IteratedPredictor, LinearPredictor, predict_sequences


def drifting(n=40, n_time=30, n_slopes=12, noise=0.0, seed=0):
    """A pattern shifted by one slope per frame (a frozen flow on a ring), plus white noise."""
    rng = np.random.default_rng(seed)
    base = rng.standard_normal((n, n_slopes))
    frames = np.stack([np.roll(base, t, axis=1) for t in range(n_time)], axis=1)
    return frames + noise * rng.standard_normal(frames.shape)


def test_fit_recovers_the_exact_one_frame_shift():
    slopes = drifting()
    model = LinearPredictor.fit(slopes, n_history=1, ridge=0.0, dtype="float64")
    shift = np.roll(np.eye(12), 1, axis=1)                       # s_{t+1} = s_t @ shift
    np.testing.assert_allclose(model.weights[:12], shift, atol=1e-10)
    np.testing.assert_allclose(model.weights[12], 0.0, atol=1e-10)   # the constant
    assert model.flop_per_frame() == 2 * 13 * 12
    assert model.metadata["n_rows"] == 40 * 29


def test_streaming_step_is_the_lagged_regression_and_causal():
    slopes = drifting(noise=0.3, seed=1)
    model = LinearPredictor.fit(slopes, n_history=3, ridge=1e-3, dtype="float64")
    pred = predict_sequences(model, slopes, dtype="float64")
    assert np.all(np.isnan(pred[:, 0]))
    w = model.weights
    for t in (3, 10, 29):
        x = np.concatenate([slopes[:, t - 1], slopes[:, t - 2], slopes[:, t - 3], np.ones((40, 1))], axis=1)
        np.testing.assert_allclose(pred[:, t], x @ w, atol=1e-9)
    # the history starts at zero: frame 1 sees s_0 and two zero frames
    np.testing.assert_allclose(pred[:, 1], slopes[:, 0] @ w[:12] + w[-1], atol=1e-9)
    changed = slopes.copy()
    changed[:, 8:] += 4.0
    np.testing.assert_array_equal(predict_sequences(model, changed, dtype="float64")[:, :9], pred[:, :9])


def test_persistence_weights_are_the_delayed_loop():
    slopes = drifting(noise=0.5, seed=2)
    persistence = LinearPredictor(np.vstack([np.eye(12), np.zeros((1, 12))]), n_history=1, dtype="float64")
    pred = predict_sequences(persistence, slopes, dtype="float64")
    np.testing.assert_array_equal(pred[:, 1:], slopes[:, :-1])


def test_iterated_linear_shift_predicts_two_frames():
    slopes = drifting()
    one = LinearPredictor.fit(slopes, n_history=1, ridge=0.0, dtype="float64")
    pred = predict_sequences(IteratedPredictor(one, n_steps=2), slopes, dtype="float64")
    np.testing.assert_allclose(pred[:, 2:], slopes[:, 2:], atol=1e-9)


def test_select_finds_the_history_an_ar2_process_needs():
    rng = np.random.default_rng(3)
    n, n_time, m = 300, 40, 6
    s = np.zeros((n, n_time, m))
    s[:, :2] = rng.standard_normal((n, 2, m))
    for t in range(2, n_time):   # s_t = 1.2 s_{t-1} - 0.5 s_{t-2} + e_t: one frame is not enough
        s[:, t] = 1.2 * s[:, t - 1] - 0.5 * s[:, t - 2] + 0.1 * rng.standard_normal((n, m))
    model = LinearPredictor.select(s, histories=(1, 2, 4), ridges=(1e-6, 1e-2), seed=0)
    table = model.metadata["selection"]
    assert len(table) == 6 and {row["n_history"] for row in table} == {1, 2, 4}
    by_history = {row["n_history"]: row["val_mse"] for row in table if row["ridge"] == 1e-6}
    assert by_history[1] > 1.25 * by_history[2]          # the second lag matters (stationary: 1.33x)
    assert model.n_history in (2, 4)
    np.testing.assert_allclose(model.weights[:m], 1.2 * np.eye(m), atol=0.03)
    np.testing.assert_allclose(model.weights[m:2 * m], -0.5 * np.eye(m), atol=0.03)
    assert model.metadata["val_mse"] == pytest.approx(min(row["val_mse"] for row in table))
    assert model.metadata["val_mse"] == pytest.approx(0.01, rel=0.1)   # the innovation variance


def test_bad_input_is_refused_with_the_parameter_named():
    slopes = drifting(n=5, n_time=6)
    with pytest.raises(ValueError, match="n_sequences = 0"):
        LinearPredictor.fit(slopes[:0])
    with pytest.raises(ValueError, match="n_history = 6"):
        LinearPredictor.fit(slopes, n_history=6)
    with pytest.raises(ValueError, match="ridge"):
        LinearPredictor.fit(slopes, ridge=-1.0)
    with pytest.raises(ValueError, match="val_fraction"):
        LinearPredictor.select(slopes, val_fraction=1.0)
    with pytest.raises(ValueError, match="cannot split"):
        LinearPredictor.select(slopes[:1], histories=(1,))
    model = LinearPredictor.fit(slopes, n_history=2)
    model.reset(5)
    with pytest.raises(ValueError, match="expected"):
        model.step(slopes[:2, 0])
    with pytest.raises(ValueError, match="weights have shape"):
        LinearPredictor(np.zeros((10, 12)), n_history=1)


def test_eof_with_every_mode_is_least_squares_and_truncation_sets_the_rank():
    slopes = drifting(noise=0.3, seed=5)
    full = LinearPredictor.fit(slopes, n_history=2, ridge=0.0, dtype="float64")
    eof = LinearPredictor.fit(slopes, n_history=2, n_modes=24, dtype="float64")
    np.testing.assert_allclose(eof.weights, full.weights, atol=1e-8)
    assert eof.metadata["n_modes"] == 24 and "ridge" not in eof.metadata
    low = LinearPredictor.fit(slopes, n_history=2, n_modes=5, dtype="float64")
    assert np.linalg.matrix_rank(low.weights[:-1], tol=1e-8) == 5
    # the constant restores the means: a constant offset of every slope is predicted exactly
    shifted = LinearPredictor.fit(slopes + 2.0, n_history=2, n_modes=5, dtype="float64")
    x = np.concatenate([slopes[:, 5] + 2.0, slopes[:, 4] + 2.0, np.ones((40, 1))], axis=1)
    x0 = np.concatenate([slopes[:, 5], slopes[:, 4], np.ones((40, 1))], axis=1)
    assert np.mean(x @ shifted.weights - 2.0) == pytest.approx(np.mean(x0 @ low.weights), abs=0.05)
    with pytest.raises(ValueError, match=r"n_modes = 25 must be in \[1, 24\]"):
        LinearPredictor.fit(slopes, n_history=2, n_modes=25)


def test_select_eof_keeps_the_modes_the_signal_needs():
    """Three modes rotating in 12 slopes (an AR(1) process), under white noise on all 12:
    the signal lives in 3 EOFs per frame, the noise in every direction."""
    rng = np.random.default_rng(6)
    n, n_time = 12, 30                      # few sequences: a full regression overfits the noise
    mixing = np.linalg.qr(rng.standard_normal((12, 3)))[0].T                     # (3, 12), orthonormal rows
    c, s_ = np.cos(0.4), np.sin(0.4)
    rotate = 0.97 * np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    modes = np.zeros((n, n_time, 3))
    modes[:, 0] = rng.standard_normal((n, 3))
    for t in range(1, n_time):
        modes[:, t] = modes[:, t - 1] @ rotate.T + 0.25 * rng.standard_normal((n, 3))
    noisy = modes @ mixing + 0.5 * rng.standard_normal((n, n_time, 12))
    model = LinearPredictor.select(noisy, histories=(1, 2), n_modes=(1, 3, 6, 12, 24), dtype="float64")
    assert model.metadata["n_modes"] in (3, 6)              # the signal's 3 modes per frame read
    assert {row.get("n_modes") for row in model.metadata["selection"]} == {1, 3, 6, 12, 24}
    assert not any(row["n_history"] == 1 and row["n_modes"] == 24 for row in model.metadata["selection"])
    ridge = LinearPredictor.select(noisy, histories=(1, 2), ridges=(0.0,), dtype="float64")
    assert model.metadata["val_mse"] < ridge.metadata["val_mse"]        # truncation filters the noise
    with pytest.raises(ValueError, match="n_modes"):
        LinearPredictor.select(noisy, histories=(1,), n_modes=(0,))
