"""The modal Kalman predictor against the theory of the Kalman filter, and the sensor model's noise."""

import numpy as np
import pytest

from aobook.atmosphere import phase_frames, single_layer
from aobook.config import SystemConfig
from aobook.predictors import KalmanPredictor, predict_sequences
from aobook.predictors.kalman import ar2_from_autocovariance, kalman_gains
from aobook.wfs import slope_noise_covariance

#: Three AR(2) modes: (phi1, phi2, q), each stationary, of clearly different variances.
MODES = ((1.6, -0.7, 1.0), (1.2, -0.5, 0.25), (0.5, 0.2, 0.04))


def _autocovariance(phi1, phi2, q):
    g0 = q * (1 - phi2) / ((1 + phi2) * ((1 - phi2) ** 2 - phi1 ** 2))
    g1 = phi1 * g0 / (1 - phi2)
    return g0, g1, phi1 * g1 + phi2 * g0


def _ar2_slopes(n_sequences, n_frames, noise_std, seed):
    """Slopes that are three AR(2) modes mixed by a fixed rotation, plus white noise; and the clean slopes."""
    rng = np.random.default_rng(seed)
    burn = 200
    a = np.zeros((n_sequences, n_frames + burn, len(MODES)))
    for t in range(2, n_frames + burn):
        for m, (phi1, phi2, q) in enumerate(MODES):
            a[:, t, m] = phi1 * a[:, t - 1, m] + phi2 * a[:, t - 2, m] + np.sqrt(q) * rng.standard_normal(n_sequences)
    rotation, _ = np.linalg.qr(np.random.default_rng(99).standard_normal((len(MODES), len(MODES))))
    clean = a[:, burn:] @ rotation.T
    return clean + noise_std * rng.standard_normal(clean.shape), clean


def test_yule_walker_inverts_the_ar2_autocovariance_exactly():
    for phi1, phi2, q in MODES:
        assert np.allclose(ar2_from_autocovariance(*_autocovariance(phi1, phi2, q)), (phi1, phi2, q), atol=1e-12)
    with pytest.raises(ValueError, match="g0"):
        ar2_from_autocovariance(-1.0, 0.0, 0.0)


@pytest.mark.parametrize("latency", [1, 2])
def test_the_prediction_error_is_the_riccati_equations(latency):
    """Theory check. On three AR(2) modes behind white noise of a known variance, the fit
    recovers each mode's coefficients (within 0.02, about 4 standard errors on 160,000
    frames), and the streaming filter's error in predicting the noise-free slopes L frames
    ahead, after its transient, is the steady-state Riccati solution: e1^T P e1 with P the
    one-step prior covariance for L = 1, and e1^T (A P A^T + Q) e1 for L = 2, summed over
    the modes, within 4% (the error's sampling spread is about 1%). It is below three
    quarters of persistence's (the measured slopes L frames old)."""
    noise_std = 0.5
    slopes, _ = _ar2_slopes(400, 400, noise_std, seed=1)
    kalman = KalmanPredictor.fit(slopes, noise_std ** 2 * np.eye(3), latency_frames=latency)
    fitted = sorted(zip(kalman.phi1, kalman.phi2), reverse=True)
    for (phi1, phi2), (true1, true2, _) in zip(fitted, sorted(MODES, reverse=True)):
        assert phi1 == pytest.approx(true1, abs=0.02) and phi2 == pytest.approx(true2, abs=0.02)
    test, clean = _ar2_slopes(200, 300, noise_std, seed=2)
    predicted = predict_sequences(kalman, test).astype(np.float64)     # predicted[:, t] is made at t - L
    start = 100                                                # past the filter's transient
    mse = float(np.mean(np.sum((predicted[:, start:] - clean[:, start:]) ** 2, axis=-1)))
    _, prior = _steady_prior(kalman)
    if latency == 1:
        theory = float(np.sum(prior[:, 0, 0]))
    else:
        two = kalman._a @ prior @ kalman._a.transpose(0, 2, 1)
        theory = float(np.sum(two[:, 0, 0] + kalman.q))
    assert np.allclose(kalman.steady_prediction_variance, prior[:, 0, 0], rtol=1e-6)
    assert mse == pytest.approx(theory, rel=0.04)
    persistence = float(np.mean(np.sum((test[:, start - latency:-latency] - clean[:, start:]) ** 2, axis=-1)))
    assert mse < 0.75 * persistence


def _steady_prior(kalman):
    """The one-step prior covariance of each mode at the steady state (the Riccati fixed point)."""
    g0, g1, _ = _autocovariance(kalman.phi1, kalman.phi2, kalman.q)
    prior = np.stack([np.stack([g0, g1], -1), np.stack([g1, g0], -1)], -2)
    gains, predicted = kalman_gains(kalman.phi1, kalman.phi2, kalman.q, kalman.r, prior, 2000)
    return gains[-1], predicted[-1]


def test_the_steady_state_gain_balances_the_model_and_the_noise():
    """Theory check. Without noise the filter trusts the measurement (gain 1 on the
    current coefficient, to 1e-9) and its one-step error is the driving variance q; with
    more noise the gain falls."""
    slopes, _ = _ar2_slopes(50, 400, 0.0, seed=3)
    exact = KalmanPredictor.fit(slopes, np.zeros((3, 3)))
    gain, prior = _steady_prior(exact)
    assert np.allclose(gain[:, 0], 1.0, atol=1e-9) and np.allclose(prior[:, 0, 0], exact.q, rtol=1e-9)
    gains = [_steady_prior(KalmanPredictor.fit(_ar2_slopes(50, 400, s, seed=3)[0], s ** 2 * np.eye(3)))[0][:, 0]
             for s in (0.2, 1.0)]
    assert np.all(gains[1] < gains[0])


def test_bad_input_is_refused_by_name():
    slopes, _ = _ar2_slopes(4, 20, 0.1, seed=4)
    with pytest.raises(ValueError, match="noise_covariance has shape"):
        KalmanPredictor.fit(slopes, np.eye(2))
    with pytest.raises(ValueError, match="n_modes = 4"):
        KalmanPredictor.fit(slopes, np.eye(3), n_modes=4)
    with pytest.raises(ValueError, match="n_frames >= 3"):
        KalmanPredictor.fit(slopes[:, :2], np.eye(3))
    with pytest.raises(ValueError, match="latency_frames"):
        KalmanPredictor.fit(slopes, np.eye(3), latency_frames=0)


def test_the_sensor_models_noise_covariance():
    """The noise-free WFS adds none; at magnitude 10 the noise is about 20 mas per slope
    on the default system (threshold 0.1) and grows towards fainter stars."""
    config = SystemConfig(magnitude=10.0)
    phase = phase_frames(single_layer(), config, 1, 64, seed=5)
    assert np.all(slope_noise_covariance(config.replace(noise=False), phase) == 0)
    noise = {m: slope_noise_covariance(config.replace(magnitude=m), phase, seed=6) for m in (8.0, 10.0, 12.0)}
    rms_mas = {m: 1e3 * float(np.sqrt(np.mean(np.diag(c)))) for m, c in noise.items()}
    assert rms_mas[8.0] < rms_mas[10.0] < rms_mas[12.0]
    assert 12.0 < rms_mas[10.0] < 30.0
    with pytest.raises(ValueError, match="at least 2"):
        slope_noise_covariance(config, phase[0, :1])


def test_a_non_stationary_estimate_is_projected_onto_the_nearest_stationary_model():
    """A random walk (a slow mode on little telemetry looks like one) gets roots of modulus max_root
    and a driving variance that keeps the variance it was measured with."""
    rng = np.random.default_rng(12)
    walk = np.cumsum(rng.standard_normal((1, 400, 1)), axis=1)
    model = KalmanPredictor.fit(walk, np.zeros((1, 1)), remove_mean=False, max_root=0.99)
    roots = np.abs(np.roots([1.0, -model.phi1[0], -model.phi2[0]]))
    assert model.metadata["n_modes_projected"] == 1 and roots.max() == pytest.approx(0.99, rel=1e-9)
    phi1, phi2, q = model.phi1[0], model.phi2[0], model.q[0]
    variance = q * (1 - phi2) / ((1 + phi2) * ((1 - phi2) ** 2 - phi1 ** 2))
    assert variance == pytest.approx(np.mean(walk ** 2), rel=1e-9)
    with pytest.raises(ValueError, match="max_root"):
        KalmanPredictor.fit(walk, np.zeros((1, 1)), max_root=1.0)


def test_a_fixed_basis_is_used_as_given_and_must_be_orthonormal():
    slopes, _ = _ar2_slopes(8, 200, 0.1, seed=13)
    basis, _ = np.linalg.qr(np.random.default_rng(1).standard_normal((3, 3)))
    model = KalmanPredictor.fit(slopes, 0.01 * np.eye(3), modes=basis)
    np.testing.assert_array_equal(model.modes, basis)
    assert model.metadata["basis"] == "a fixed basis"
    with pytest.raises(ValueError, match="orthonormal"):
        KalmanPredictor.fit(slopes, 0.01 * np.eye(3), modes=2 * basis)


def test_on_simulated_telemetry_it_beats_persistence_on_every_mode():
    """Identified on the first 10 s of a 20 s run at magnitude 10 (15 m/s), the Kalman predictor's
    error against the noise-free slopes is below persistence's on every one of the 72 KL modes."""
    from aobook.long_runs import LongRun
    from aobook.wfs import ShackHartmann

    config = SystemConfig(magnitude=10.0)
    run = LongRun(config, 1, 3000, 15.0, 0.0, seed=5)
    measured = run.measure(ShackHartmann(config))
    clean = run.measure(ShackHartmann(config.replace(noise=False)))
    noise = slope_noise_covariance(config, run.phase(0, 300)[0], seed=3)
    model = KalmanPredictor.fit(measured[:, :1500], noise, remove_mean=False)
    predicted = predict_sequences(model, measured)
    later = slice(1600, 3000)
    kalman = np.mean(((predicted[0, later] - clean[0, later]) @ model.modes) ** 2, axis=0)
    persistence = np.mean(((measured[0, later.start - 1:later.stop - 1] - clean[0, later]) @ model.modes) ** 2,
                          axis=0)
    assert np.all(kalman < persistence)


def _resonant(frequency, radius):
    """AR(2) coefficients of a line at ``frequency`` (cycles per frame) with pole radius ``radius``."""
    return 2 * radius * np.cos(2 * np.pi * frequency), -radius ** 2


def test_a_mode_with_a_line_is_filtered_as_the_riccati_equations_say():
    """Theory check. One mode that is the sum of an AR(2) turbulence and a resonant AR(2)
    line (0.2 cycles per frame, pole radius 0.99) behind white noise: the filter with the
    true model predicts the noise-free mode one frame ahead with the steady-state error
    h^T P h of the joint Riccati equation, within 4 %, and below the filter that models the
    mode as one AR(2) fitted to its autocovariance."""
    rng = np.random.default_rng(21)
    (phi1, phi2, q), (l1, l2), lq, r = MODES[0], _resonant(0.2, 0.99), 0.05, 0.25
    n_seq, n_frames, burn = 200, 600, 400
    a, v = np.zeros((n_seq, n_frames + burn)), np.zeros((n_seq, n_frames + burn))
    for t in range(2, n_frames + burn):
        a[:, t] = phi1 * a[:, t - 1] + phi2 * a[:, t - 2] + np.sqrt(q) * rng.standard_normal(n_seq)
        v[:, t] = l1 * v[:, t - 1] + l2 * v[:, t - 2] + np.sqrt(lq) * rng.standard_normal(n_seq)
    clean = (a + v)[:, burn:, None]
    noisy = clean + np.sqrt(r) * rng.standard_normal(clean.shape)
    model = KalmanPredictor(np.eye(1), np.zeros(1), [phi1], [phi2], [q], [r], n_transient=400,
                            lines=([[l1]], [[l2]], [[lq]]))
    start = 200
    mse = float(np.mean((predict_sequences(model, noisy)[:, start:] - clean[:, start:]) ** 2))
    assert mse == pytest.approx(float(model.steady_prediction_variance[0]), rel=0.04)
    single = KalmanPredictor.fit(noisy[:, :300], r * np.eye(1), remove_mean=False)
    assert mse < float(np.mean((predict_sequences(single, noisy)[:, start:] - clean[:, start:]) ** 2))
    assert model.flop_per_frame() > single.flop_per_frame()


def _with_lines(n_sequences, n_frames, seed):
    """The three AR(2) modes of :func:`_ar2_slopes` plus a line at 0.3 cycles per frame (RMS 1) in
    the first mode and one at 0.1 (RMS 0.5) in the third, each sequence's frequencies off by
    0.002 RMS; the noisy and the noise-free slopes."""
    noisy, clean = _ar2_slopes(n_sequences, n_frames, 0.5, seed)
    rotation, _ = np.linalg.qr(np.random.default_rng(99).standard_normal((len(MODES), len(MODES))))
    rng = np.random.default_rng(seed + 100)
    for mode, frequency, rms in LINES:
        f = frequency + 0.002 * rng.standard_normal((n_sequences, 1))
        start = rng.uniform(0, 2 * np.pi, (n_sequences, 1))
        line = np.sqrt(2) * rms * np.sin(2 * np.pi * f * np.arange(n_frames) + start)
        noisy, clean = noisy + line[..., None] * rotation[:, mode], clean + line[..., None] * rotation[:, mode]
    return noisy, clean, rotation


#: The lines of :func:`_with_lines`: (mode, frequency in cycles per frame, RMS).
LINES = ((0, 0.3, 1.0), (2, 0.1, 0.5))


def test_vibration_lines_are_found_in_the_telemetry_and_predicted():
    """On 12 s of telemetry (8 sequences of 1,500 frames) the fit finds the two lines and no
    other, each at its frequency within 0.002 cycles per frame and with its variance within
    15 %; on other sequences the Kalman filter with them leaves less than a third of the
    lines' variance (measured 0.26) in its one-frame error beyond that of the same filter on
    the same turbulence without lines, where the filter without line states leaves more
    than twice it (measured 2.4)."""
    fit, _, rotation = _with_lines(8, 1500, 1)
    resonant = KalmanPredictor.fit(fit, 0.25 * np.eye(3), modes=rotation, remove_mean=False, n_lines=2)
    plain = KalmanPredictor.fit(fit, 0.25 * np.eye(3), modes=rotation, remove_mean=False)
    found = sorted((line["mode"], line["frequency"], line["variance"]) for line in resonant.metadata["lines"])
    assert [m for m, _, _ in found] == [mode for mode, _, _ in LINES]
    for (_, frequency, variance), (_, true_frequency, rms) in zip(found, LINES):
        assert frequency == pytest.approx(true_frequency, abs=0.002) and variance == pytest.approx(rms ** 2, rel=0.15)
    test, clean, _ = _with_lines(50, 600, 2)
    still_fit, _ = _ar2_slopes(8, 1500, 0.5, 1)
    still_test, still_clean = _ar2_slopes(50, 600, 0.5, 2)
    still = KalmanPredictor.fit(still_fit, 0.25 * np.eye(3), modes=rotation, remove_mean=False)
    start = 100

    def mse(model, noisy, truth):
        return float(np.mean(np.sum((predict_sequences(model, noisy)[:, start:] - truth[:, start:]) ** 2, axis=-1)))
    floor, lines = mse(still, still_test, still_clean), sum(rms ** 2 for _, _, rms in LINES)
    assert mse(resonant, test, clean) - floor < lines / 3
    assert mse(plain, test, clean) - floor > 2 * lines
    with pytest.raises(ValueError, match="n_lines"):
        KalmanPredictor.fit(fit, 0.25 * np.eye(3), n_lines=-1)
    with pytest.raises(ValueError, match="too few"):
        KalmanPredictor.fit(fit[:, :10], 0.25 * np.eye(3), n_lines=1)
