"""Every streaming predictor of aobook passes the same conformance checks of the protocol."""

import json

import numpy as np
import pytest

from aobook.predictors import (AdaptivePredictor, FrozenFlowPredictor, IteratedPredictor, KalmanPredictor,
                               LinearPredictor, LSTMPredictor, PredictorBank, SlidingLinearPredictor, StreamingLSTM,
                               predict_sequences, predictor_classes)

N_SLOPES = 8


def _linear(n_history, seed, latency_frames=1):
    rng = np.random.default_rng(seed)
    return LinearPredictor(0.3 * rng.standard_normal((n_history * N_SLOPES + 1, N_SLOPES)), n_history,
                           latency_frames=latency_frames)


def _lstm(latency_frames=1):
    return StreamingLSTM(LSTMPredictor(hidden=(6, 5), n_slopes=N_SLOPES, latency_frames=latency_frames, seed=3))


def _kalman(latency_frames=1, n_modes=None):
    """A Kalman predictor identified on AR(1) slopes (coefficient 0.9) behind white noise."""
    rng = np.random.default_rng(8)
    slopes = np.zeros((6, 60, N_SLOPES))
    for t in range(1, 60):
        slopes[:, t] = 0.9 * slopes[:, t - 1] + 0.02 * rng.standard_normal((6, N_SLOPES)) * np.arange(1, N_SLOPES + 1)
    noise = 1e-4 * np.eye(N_SLOPES)
    return KalmanPredictor.fit(slopes + 0.01 * rng.standard_normal(slopes.shape), noise,
                               latency_frames=latency_frames, n_modes=n_modes)


def _frozen_flow(**kwargs):
    """A frozen-flow predictor on a 2 x 2 grid of subapertures (4 x and 4 y slopes), 0.6 m at 150 Hz."""
    return FrozenFlowPredictor([[0, 0], [1, 0], [0, 1], [1, 1]], 0.6, 150.0, **kwargs)


#: One or more small instances of every predictor class, at each horizon it supports.
BUILDERS = {
    "aobook.predictors.linear.LinearPredictor": [lambda: _linear(3, 0), lambda: _linear(2, 1, latency_frames=2)],
    "aobook.predictors.adaptive.AdaptivePredictor": [
        lambda: AdaptivePredictor(N_SLOPES, n_history=2, refit_every=2, ridge=10.0),
        lambda: AdaptivePredictor(N_SLOPES, n_history=1, latency_frames=2, refit_every=3)],
    "aobook.predictors.bank.PredictorBank": [
        lambda: PredictorBank({"a": _linear(2, 2), "b": _linear(2, 3)}, weighting="soft"),      # one fused product
        lambda: PredictorBank({"a": _linear(1, 4), "b": _linear(3, 5)}, weighting="best")],     # members stepped
    "aobook.predictors.streaming.StreamingLSTM": [_lstm, lambda: _lstm(latency_frames=2)],
    "aobook.predictors.kalman.KalmanPredictor": [_kalman, lambda: _kalman(latency_frames=2, n_modes=5)],
    "aobook.predictors.frozen_flow.FrozenFlowPredictor": [
        lambda: _frozen_flow(lag_frames=2, forgetting_frames=5.0),
        lambda: _frozen_flow(latency_frames=2, lag_frames=1, prior_wind=(20.0, 30.0))],
    "aobook.predictors.sliding.SlidingLinearPredictor": [
        lambda: SlidingLinearPredictor(N_SLOPES, n_history=2, window_frames=6, refit_every=3),
        lambda: SlidingLinearPredictor(N_SLOPES, n_history=1, latency_frames=2, window_frames=4, refit_every=4)],
    "aobook.predictors.streaming.IteratedPredictor": [lambda: IteratedPredictor(_lstm(), n_steps=2),
                                                      lambda: IteratedPredictor(_linear(2, 6), n_steps=3)],
}

CASES = [(name, k) for name, builders in BUILDERS.items() for k in range(len(builders))]


def _slopes(n_sequences=3, n_frames=14, seed=11):
    return (0.05 * np.random.default_rng(seed).standard_normal((n_sequences, n_frames, N_SLOPES))).astype(np.float32)


def test_every_predictor_class_of_the_package_has_a_conformance_case():
    found = {name for name in predictor_classes() if name.startswith("aobook.")}
    assert found == set(BUILDERS), f"add a builder to BUILDERS for: {sorted(found - set(BUILDERS))}"


@pytest.mark.parametrize("name, k", CASES)
def test_protocol_attributes_and_flop_count(name, k):
    predictor = BUILDERS[name][k]()
    assert isinstance(predictor.latency_frames, int) and predictor.latency_frames >= 1
    assert predictor.n_slopes == N_SLOPES
    flop = predictor.flop_per_frame()
    assert isinstance(flop, (int, np.integer)) and flop > 0
    json.dumps(predictor.metadata)
    predictor.reset(4)
    assert predictor.batch_size == 4
    with pytest.raises(ValueError, match="batch_size"):
        predictor.reset(0)


@pytest.mark.parametrize("name, k", CASES)
def test_a_prediction_never_reads_a_frame_it_predicts(name, k):
    slopes = _slopes()
    latency = BUILDERS[name][k]().latency_frames
    base = predict_sequences(BUILDERS[name][k](), slopes, fill=0.0)
    changed = slopes.copy()
    frame = 6
    changed[:, frame] += 1.0
    after = predict_sequences(BUILDERS[name][k](), changed, fill=0.0)
    # pred[:, t] reads s_0 .. s_{t - L}: frames before frame + L cannot see the change
    np.testing.assert_array_equal(after[:, :frame + latency], base[:, :frame + latency])
    assert not np.allclose(after[:, frame + latency:], base[:, frame + latency:])


@pytest.mark.parametrize("name, k", CASES)
def test_a_batch_predicts_each_sequence_as_if_it_were_alone(name, k):
    slopes = _slopes()
    together = predict_sequences(BUILDERS[name][k](), slopes, fill=0.0)
    for i in range(len(slopes)):
        alone = predict_sequences(BUILDERS[name][k](), slopes[i:i + 1], fill=0.0)
        np.testing.assert_allclose(together[i], alone[0], rtol=1e-5, atol=1e-7)
    one = BUILDERS[name][k]()
    one.reset(1)
    out = np.asarray(one.step(slopes[0, 0]))
    assert out.shape == (N_SLOPES,)
    with pytest.raises(ValueError, match="shape"):
        one.step(slopes[:2, 0])


@pytest.mark.parametrize("name, k", CASES)
def test_a_restored_state_repeats_the_same_predictions(name, k):
    slopes = _slopes()
    predictor = BUILDERS[name][k]()
    predictor.reset(len(slopes))
    for t in range(5):
        predictor.step(slopes[:, t])
    state = predictor.get_state()
    first = [np.array(predictor.step(slopes[:, t])) for t in range(5, 10)]
    predictor.set_state(state)
    again = [np.array(predictor.step(slopes[:, t])) for t in range(5, 10)]
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
