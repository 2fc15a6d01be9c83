"""Predictive control identified from closed-loop telemetry: the algebra on a linear sensor, and the AO loop."""

from __future__ import annotations

import numpy as np
import pytest

from aobook.controllers import DataDrivenController, Integrator, controlled_modes

RNG = np.random.default_rng(11)
N_SLOPES, N_ACT = 14, 6
INTERACTION = RNG.normal(size=(N_SLOPES, N_ACT))
CONTROL = np.linalg.pinv(INTERACTION)


def _run(controller, open_slopes, latency, dm_gain=1.0, probe_rms=0.0, seed=0):
    """A closed loop on a linear WFS, ``s_t = x_t - g_DM D a_t``, with a probe added to the commands.

    Returns the residual slopes, the commands applied and the probe in them.
    """
    n_seq, n_frames, _ = open_slopes.shape
    rng = np.random.default_rng(seed)
    modes = controlled_modes(CONTROL)
    controller.reset(n_seq)
    queue = [np.zeros((n_seq, N_ACT)) for _ in range(latency)]
    probe = np.zeros((n_seq, n_frames, N_ACT))
    probe[:, latency:] = probe_rms * rng.normal(size=(n_seq, n_frames - latency, modes.shape[1])) @ modes.T
    applied, residual = [], []
    for t in range(n_frames):
        a = queue.pop(0) + probe[:, t]
        s = open_slopes[:, t] - dm_gain * a @ INTERACTION.T
        applied.append(a)
        residual.append(s)
        queue.append(controller.step(s))
    return np.stack(residual, axis=1), np.stack(applied, axis=1), probe


def _sinusoids(n_seq, n_frames, seed):
    """Open-loop slopes of DM-shaped sinusoids, one frequency per mode, random phases: exactly predictable."""
    rng = np.random.default_rng(seed)
    freq = np.linspace(0.02, 0.2, N_ACT)                  # cycles per frame
    phase = rng.uniform(0, 2 * np.pi, (n_seq, 1, N_ACT))
    modes = np.cos(2 * np.pi * freq * np.arange(n_frames)[None, :, None] + phase)
    return modes @ INTERACTION.T


@pytest.mark.parametrize("latency", [1, 2])
@pytest.mark.parametrize("dm_gain", [1.0, 0.7])
def test_identified_model_nulls_a_predictable_disturbance(latency, dm_gain):
    """Sinusoids obey a two-term recursion, so the identified controller leaves almost nothing.

    The response is identified to 0.3 % from the probe (the probe is independent of the
    history, so its coefficient is consistent, not exact, in a finite sample).

    The integrator, at its gain, leaves a residual of tens of per cent; the identified
    model reads the DM's true response (0.7 of the calibrated one) from the probe.
    """
    telemetry = _sinusoids(256, 120, seed=1)
    residual, applied, probe = _run(Integrator(CONTROL, 0.4, latency), telemetry, latency, dm_gain=dm_gain,
                                    probe_rms=0.2)
    controller = DataDrivenController.fit(CONTROL, residual, applied, probe, latency, n_history=2, ridge=1e-10,
                                          command_ridge=1e-10)
    assert controller.metadata["dm_response"] == pytest.approx(dm_gain, rel=3e-3)
    test = _sinusoids(16, 200, seed=2)
    left = _run(controller, test, latency, dm_gain=dm_gain)[0]
    integrator = _run(Integrator(CONTROL, 0.4, latency), test, latency, dm_gain=dm_gain)[0]
    power = np.mean(test[:, 100:] ** 2)
    assert np.mean(left[:, 100:] ** 2) / power < 1e-3
    assert np.mean(integrator[:, 100:] ** 2) / power > 1e-2


def test_the_probe_not_the_command_identifies_the_response_under_noise():
    """With noisy residuals, the command's coefficient is biased (the command is made of noisy residuals).

    One mode, true response 0.7: the probe's coefficient is within three of its standard
    errors of 0.7, the whole command's further off; without a probe there is nothing to fit.
    """
    control = np.eye(1)
    rng = np.random.default_rng(8)
    n_frames, response, gain, rms, noise = 20000, 0.7, 0.4, 0.05, 0.05
    x = np.cumsum(rng.normal(0, 0.02, n_frames)) + np.sin(0.07 * np.arange(n_frames))
    probe = np.r_[0.0, rms * rng.normal(size=n_frames - 1)]
    y, a, u = np.zeros(n_frames), np.zeros(n_frames), 0.0
    for t in range(n_frames):
        a[t] = u + probe[t]
        y[t] = x[t] - response * a[t] + noise * rng.normal()
        u += gain * y[t]
    fitted = DataDrivenController.fit(control, y[None, :, None], a[None, :, None], probe[None, :, None], 1,
                                      n_history=1, ridge=0.0)
    se = np.sqrt(2 * noise ** 2 + 0.02 ** 2) / (rms * np.sqrt(n_frames))     # residual of the fit / probe
    assert abs(fitted.metadata["dm_response"] - response) < 3 * se
    rows = np.column_stack([y[:-1], a[:-1], a[1:]])                          # y_t, a_t and the command a_{t+1}
    by_command = -np.linalg.lstsq(rows, y[1:], rcond=None)[0][2]
    assert abs(by_command - response) > 5 * se
    with pytest.raises(np.linalg.LinAlgError):
        DataDrivenController.fit(control, y[None, :, None], a[None, :, None], np.zeros((1, n_frames, 1)), 1,
                                 n_history=1, ridge=0.0)


def test_lagged_rows_are_the_streaming_history():
    """The rows the fit builds are the histories the controller keeps, zeros before the first frame."""
    k = controlled_modes(CONTROL).shape[1]
    c = RNG.normal(size=(1, 6, k))
    rows = DataDrivenController.lagged(c, 2, 1, 0, 5)               # [c_{t+1}, c_t] for t = 0..4
    assert rows.shape == (5, 2 * k)
    np.testing.assert_array_equal(rows[3], np.concatenate([c[0, 4], c[0, 3]]))
    np.testing.assert_array_equal(rows[0], np.concatenate([c[0, 1], c[0, 0]]))
    np.testing.assert_array_equal(DataDrivenController.lagged(c, 2, 0, 0, 5)[0, k:], 0.0)     # c_{-1} = 0


def test_fit_refuses_telemetry_too_short():
    with pytest.raises(ValueError, match="no target"):
        DataDrivenController.fit(CONTROL, np.zeros((2, 1, N_SLOPES)), np.zeros((2, 1, N_ACT)), np.zeros((2, 1, N_ACT)),
                                 1)
    with pytest.raises(ValueError, match="rows"):
        DataDrivenController.fit(CONTROL, np.zeros((1, 5, N_SLOPES)), np.zeros((1, 5, N_ACT)), np.zeros((1, 5, N_ACT)),
                                 1, n_history=4)


def test_identified_on_the_ao_loop_it_beats_the_integrator():
    """On the simulated loop (magnitude 10, 15 m/s), telemetry of 100 probed sequences suffices.

    The identified response is the DM as the TCoG sees it near null (within 0.9-1.3 of
    the calibrated one), and the controller beats the integrator at its best gain by
    more than two standard errors on unseen sequences.
    """
    from aobook.atmosphere import single_layer
    from aobook.closed_loop import ClosedLoopAO, Identification, identify, score_controllers, take_telemetry
    from aobook.config import SystemConfig

    loop = ClosedLoopAO(SystemConfig(magnitude=10.0))
    profile = single_layer(wind_speed=15.0)
    identification = Identification(n_sequences=100, n_history=3)
    telemetry = take_telemetry(loop, profile, 1, 1.1, identification, n_frames=60)
    controller = identify(loop, telemetry, 1, 1.1, identification)
    assert 0.9 < controller.metadata["dm_response"] < 1.3
    scores = score_controllers(loop, profile, {"integrator": Integrator(loop.control, 1.1, 1),
                                               "data-driven": controller.with_gain(0.8)},
                               n_sequences=16, n_frames=60, seed=77, start_frame=30)
    diff, sem = scores.paired("data-driven", "integrator")
    assert diff < -2 * sem and diff < -5.0


def test_the_kalman_predictor_with_lines_is_identified_on_the_loops_own_telemetry():
    """From closed-loop telemetry with the telescope's lines (80 probed sequences of 100
    frames at magnitude 10), the pseudo-open-loop slopes rebuilt with the loop's
    interaction matrix are the open-loop slopes of the same phase to within their noise
    (their difference has less than half the open-loop slopes' RMS, about the noise's
    share at magnitude 10), and the Kalman fit finds both lines in them, each within
    1.5 Hz (one Welch bin at 100 frames) of the frequency put in, among its four
    strongest lines; each contrast offered is scored on the held-out sequences."""
    from aobook.atmosphere import single_layer
    from aobook.closed_loop import ClosedLoopAO, Identification, take_telemetry, telemetry_kalman
    from aobook.config import SystemConfig
    from aobook.telemetry import TELESCOPE_VIBRATIONS

    loop = ClosedLoopAO(SystemConfig(magnitude=10.0))
    profile = single_layer(wind_speed=15.0)
    telemetry = take_telemetry(loop, profile, 1, 1.1, Identification(n_sequences=80), n_frames=100,
                               vibrations=TELESCOPE_VIBRATIONS)
    pol = telemetry.slopes["integrator"] + telemetry.slopes["integrator commands"] @ loop.interaction.T
    open_loop = telemetry.slopes["open loop"]
    assert np.std(pol[:, 1:] - open_loop[:, 1:]) < 0.5 * np.std(open_loop)
    kalman, table = telemetry_kalman(loop, telemetry, profile, 1, n_lines=2, contrasts=(4.0, 30.0), seed=3)
    assert [row["line_contrast"] for row in table] == [4.0, 30.0] and all(np.isfinite(r["mse"]) for r in table)
    strongest = sorted(kalman.metadata["lines"], key=lambda line: -line["variance"])[:4]
    found_hz = [line["frequency"] * loop.config.frame_rate for line in strongest]
    for line in TELESCOPE_VIBRATIONS:
        assert min(abs(f - line.frequency_hz) for f in found_hz) < 1.5, (line, found_hz)
    with pytest.raises(ValueError, match="contrasts"):
        telemetry_kalman(loop, telemetry, profile, 1, n_lines=2, contrasts=())


@pytest.mark.parametrize("changes, name", [({"n_sequences": 0}, "identification.n_sequences"),
                                           ({"n_frames": 20}, "start_frame")])
def test_telemetry_that_would_leave_an_empty_mean_is_refused_before_it_is_taken(changes, name):
    from aobook.atmosphere import single_layer
    from aobook.closed_loop import ClosedLoopAO, Identification, take_telemetry
    from aobook.config import SystemConfig

    loop = ClosedLoopAO(SystemConfig(magnitude=10.0))
    identification = Identification(n_sequences=changes.get("n_sequences", 4))
    with pytest.raises(ValueError, match=name):
        take_telemetry(loop, single_layer(), 1, 1.1, identification, n_frames=changes.get("n_frames", 60),
                       start_frame=30)
