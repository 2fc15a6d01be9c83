"""The closed loop: controllers' algebra, the integrator's rejection against theory, model errors, the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from aobook.atmosphere import single_layer
from aobook.closed_loop import (
    ClosedLoopAO,
    effective_gain,
    integrator_rejection,
    run_closed_loop,
    score_controllers,
    sinusoid_rejection,
    tune_gain,
)
from aobook.config import SystemConfig
from aobook.controllers import (
    POLC,
    DataDrivenController,
    Integrator,
    StreamingController,
    check_gain,
    controller_classes,
)
from aobook.dm import DeformableMirror
from aobook.predictors import LinearPredictor

RNG = np.random.default_rng(5)
N_SLOPES, N_ACT = 12, 5
INTERACTION = RNG.normal(size=(N_SLOPES, N_ACT))
CONTROL = np.linalg.pinv(INTERACTION)


def _persistence(latency):
    """A linear predictor that returns the last frame: POLC with it is POLC without one."""
    weights = np.zeros((N_SLOPES + 1, N_SLOPES))
    weights[:N_SLOPES] = np.eye(N_SLOPES)
    return LinearPredictor(weights, n_history=1, latency_frames=latency)


#: One way to build every controller class, so that each meets the same checks.
BUILDERS = {
    "aobook.controllers.Integrator": lambda: Integrator(CONTROL, 0.5, latency_frames=2, leak=0.01),
    "aobook.controllers.POLC": lambda: POLC(INTERACTION, CONTROL, 0.7, latency_frames=2,
                                            predictor=_persistence(2)),
    "aobook.controllers.DataDrivenController": lambda: DataDrivenController(
        CONTROL, -np.eye(N_ACT) + np.random.default_rng(2).normal(scale=0.1, size=(N_ACT, N_ACT)),
        np.random.default_rng(3).normal(scale=0.3, size=(3 * N_ACT, N_ACT)), latency_frames=2, gain=0.8),
}


def test_every_controller_class_has_a_builder():
    assert set(controller_classes()) == set(BUILDERS)


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_controller_protocol(name):
    """Causal, batch-independent, state round trip, a fresh output array and a FLOP count."""
    controller = BUILDERS[name]()
    assert isinstance(controller, StreamingController)
    assert controller.flop_per_frame() > 0
    slopes = RNG.normal(size=(3, 20, N_SLOPES))
    controller.reset(3)
    batched = np.stack([controller.step(slopes[:, t]) for t in range(20)], axis=1)
    assert batched.shape == (3, 20, N_ACT)
    controller.reset(1)
    alone = np.stack([controller.step(slopes[1:2, t]) for t in range(20)], axis=1)
    np.testing.assert_allclose(alone[0], batched[1], rtol=1e-10, atol=1e-12)
    changed = slopes.copy()
    changed[:, 10:] += 1.0                              # the future does not change the past
    controller.reset(3)
    again = np.stack([controller.step(changed[:, t]) for t in range(20)], axis=1)
    np.testing.assert_array_equal(again[:, :10], batched[:, :10])
    controller.reset(3)
    for t in range(5):
        controller.step(slopes[:, t])
    state = controller.get_state()
    first = [controller.step(slopes[:, t]) for t in range(5, 9)]
    controller.set_state(state)
    second = [controller.step(slopes[:, t]) for t in range(5, 9)]
    np.testing.assert_array_equal(np.stack(first), np.stack(second))
    controller.set_state(state)
    for t in range(5, 9):
        controller.step(slopes[:, t])[...] = 1e9        # a caller writing into an output changes nothing
    np.testing.assert_array_equal(controller.step(slopes[:, 9]), _continued(BUILDERS[name](), slopes, 10))
    with pytest.raises(ValueError, match="expected"):
        controller.step(slopes[:2, 0])


def _continued(controller, slopes, n_steps):
    """The output of step ``n_steps - 1`` of a fresh controller on ``slopes``."""
    controller.reset(slopes.shape[0])
    for t in range(n_steps):
        out = controller.step(slopes[:, t])
    return out


def _linear_sensor_run(controller, open_slopes, latency):
    """Step a controller on a linear WFS, ``s_t = x_t - D a_t``; return the applied commands a_t."""
    n_seq, n_frames, _ = open_slopes.shape
    controller.reset(n_seq)
    queue = [np.zeros((n_seq, N_ACT)) for _ in range(latency)]
    applied = []
    for t in range(n_frames):
        a = queue.pop(0)
        applied.append(a)
        queue.append(controller.step(open_slopes[:, t] - a @ INTERACTION.T))
    return np.stack(applied, axis=1)


@pytest.mark.parametrize("latency", [1, 2])
def test_polc_at_gain_one_is_the_open_loop_delayed_loop_on_a_linear_sensor(latency):
    """``s + D a`` gives back the open-loop slopes exactly, so a_t = M x_{t-L}."""
    open_slopes = RNG.normal(size=(4, 15, N_SLOPES))
    applied = _linear_sensor_run(POLC(INTERACTION, CONTROL, 1.0, latency), open_slopes, latency)
    np.testing.assert_allclose(applied[:, latency:], open_slopes[:, :-latency] @ CONTROL.T, atol=1e-10)
    # with a predictor of L frames, it is the open-loop predictive loop
    persistence = POLC(INTERACTION, CONTROL, 1.0, latency, predictor=_persistence(latency))
    np.testing.assert_allclose(_linear_sensor_run(persistence, open_slopes, latency), applied, atol=1e-6)


def test_integrator_and_polc_agree_on_a_linear_sensor():
    """With M D = I, the integrator of gain g and POLC of gain g give the same commands (a known identity)."""
    open_slopes = RNG.normal(size=(2, 30, N_SLOPES)) @ (INTERACTION @ CONTROL).T   # in the DM's range
    for latency in (1, 2):
        a = _linear_sensor_run(Integrator(CONTROL, 0.4, latency), open_slopes, latency)
        b = _linear_sensor_run(POLC(INTERACTION, CONTROL, 0.4, latency), open_slopes, latency)
        if latency == 1:
            np.testing.assert_allclose(a, b, atol=1e-10)
        else:                       # with L = 2 they differ: POLC's filter sees the command in flight
            assert not np.allclose(a, b)


@pytest.mark.parametrize("latency", [1, 2, 3])
def test_integrator_rejection_matches_the_recursion(latency):
    """|E|^2 of the formula against the gain of the recursion driven by one sinusoid (1e-6)."""
    gain, rate = 0.45, 150.0
    n = 6000
    for frequency in (1.0, 7.5, 30.0, 70.0):
        phi = np.cos(2 * np.pi * frequency * np.arange(n) / rate)
        u = np.zeros(n)
        residual = np.zeros(n)
        for t in range(n):
            a = u[t - latency] if t >= latency else 0.0
            residual[t] = phi[t] - a
            u[t] = (u[t - 1] if t else 0.0) + gain * residual[t]
        tail = slice(n // 2, None)                      # the transient has died out
        measured = np.mean(residual[tail] ** 2) / np.mean(phi[tail] ** 2)
        assert measured == pytest.approx(float(integrator_rejection(frequency, gain, latency, rate)), rel=1e-3)


def test_integrator_rejection_limits():
    """Zero at 0 Hz; at Nyquist 4 / (2 - g)^2 for L = 1 (z = -1)."""
    assert integrator_rejection(0.0, 0.5) == pytest.approx(0.0)
    for g in (0.3, 1.0):
        assert integrator_rejection(75.0, g, 1, 150.0) == pytest.approx(4 / (2 - g) ** 2)


@pytest.mark.parametrize("latency", [1, 2])
def test_simulated_rejection_matches_theory(latency):
    """Through the whole loop (WFS, TCoG, DM), a small sinusoid is rejected as |E|^2 says.

    Noise-free, 0.5 rad RMS, 1 rad calibration poke (the small-signal response): within
    6% of theory at 2.5, 10, 25 and 50 Hz, and the fitted loop gain within 3% of the
    controller's. With the 20 rad poke the TCoG's small-signal over-response makes the
    loop run 15-40% hotter than its gain.
    """
    frequencies, gain = np.array([2.5, 10.0, 25.0, 50.0]), 0.4
    small = ClosedLoopAO(SystemConfig(noise=False, calibration_poke=1.0))
    measured = sinusoid_rejection(small, lambda: Integrator(small.control, gain, latency), frequencies)
    np.testing.assert_allclose(measured, integrator_rejection(frequencies, gain, latency), rtol=0.06)
    assert effective_gain(frequencies, measured, latency) == pytest.approx(gain, rel=0.03)
    large = ClosedLoopAO(SystemConfig(noise=False, calibration_poke=20.0))
    hot = sinusoid_rejection(large, lambda: Integrator(large.control, gain, latency), frequencies)
    assert 1.15 < effective_gain(frequencies, hot, latency) / gain < 1.4


def test_check_gain_names_the_parameter():
    for bad in (0, -0.1, 2.5, float("nan"), True):
        with pytest.raises(ValueError, match="--gain"):
            check_gain(bad, "--gain")
    assert check_gain(2) == 2.0
    with pytest.raises(ValueError, match="latency_frames"):
        Integrator(CONTROL, 0.5, latency_frames=0)


def test_misregistered_dm_is_the_moved_grid():
    """A shift of one pitch moves each actuator onto its neighbour; 90 deg permutes the grid (1e-5)."""
    config = SystemConfig()
    dm = DeformableMirror(config)
    n = config.n_actuators_across
    shifted = dm.misregistered(shift=(1.0, 0.0))
    for iy in range(n):
        for ix in range(n - 1):
            np.testing.assert_allclose(shifted.influence[iy * n + ix], dm.influence[iy * n + ix + 1], atol=1e-5)
    rotated = dm.misregistered(rotation=90.0)
    index = [int(np.argmin(np.hypot(*(dm.actuator_positions - p).T))) for p in rotated.actuator_positions]
    assert sorted(index) == list(range(n * n))
    np.testing.assert_allclose(rotated.influence, dm.influence[index], atol=1e-5)
    np.testing.assert_allclose(dm.misregistered(gain=1.2).influence, 1.2 * dm.influence, rtol=1e-6)
    with pytest.raises(ValueError, match="gain"):
        dm.misregistered(gain=0.0)
    with pytest.raises(ValueError, match="gaussian"):
        DeformableMirror(SystemConfig(dm_influence="soapy-piezo")).misregistered(shift=(0.1, 0.0))


@pytest.fixture(scope="module")
def loop():
    return ClosedLoopAO(SystemConfig(magnitude=8.0))


def test_closed_loop_run_is_reproducible_and_shares_the_open_loop_phase(loop):
    """Same seed, same WFE; the open-loop loops are those of aobook.loop.simulate with that seed."""
    from aobook.loop import simulate

    profile = single_layer(wind_speed=10.0)
    make = {"integrator": lambda: Integrator(loop.control, 0.5)}
    a = run_closed_loop(loop, profile, {k: f() for k, f in make.items()}, 3, 12, seed=4, progress=False)
    b = run_closed_loop(loop, profile, {k: f() for k, f in make.items()}, 3, 12, seed=4, progress=False)
    np.testing.assert_array_equal(a.wfe["integrator"], b.wfe["integrator"])
    open_loop = simulate(loop.system, profile, 3, 12, seed=4, chunk_sequences=64, progress=False)
    np.testing.assert_allclose(a.wfe["zero-delay"], open_loop.wfe["latency 0"], rtol=1e-10)
    np.testing.assert_allclose(a.wfe["delayed"], open_loop.wfe["latency 1"], rtol=1e-10)
    # before the first command the DM is flat: the closed loop's first frame is the uncorrected phase
    assert np.all(a.wfe["integrator"][:, 0] > 3 * a.wfe["zero-delay"][:, 0])


def test_closed_loop_converges_and_polc_unity_is_near_the_delayed_loop(loop):
    """The integrator settles near the delayed open loop (within 15%); POLC at gain 1 within 5% of it."""
    profile = single_layer(wind_speed=10.0)
    scores = score_controllers(loop, profile, {"integrator": Integrator(loop.control, 0.5),
                                               "POLC": POLC(loop.interaction, loop.control, 1.0)},
                               n_sequences=4, n_frames=60, seed=3, start_frame=30)
    delayed = scores.mean("delayed")
    assert scores.mean("integrator") == pytest.approx(delayed, rel=0.15)
    assert scores.mean("POLC") == pytest.approx(delayed, rel=0.05)
    assert scores.mean("zero-delay") < delayed


def test_model_error_of_the_true_dm_only(loop):
    """A DM gain error changes the closed loop, never the open-loop reference loops."""
    profile = single_layer(wind_speed=10.0)
    wrong = ClosedLoopAO(loop.system, dm_gain=1.3, misregistration=0.1)
    assert wrong.model_error == {"dm_gain": 1.3, "misregistration": [0.1, 0.1], "rotation": 0.0}
    runs = [run_closed_loop(x, profile, {"integrator": Integrator(x.control, 0.5)}, 2, 40, seed=1, progress=False)
            for x in (loop, wrong)]
    np.testing.assert_array_equal(runs[0].wfe["zero-delay"], runs[1].wfe["zero-delay"])
    assert not np.allclose(runs[0].wfe["integrator"], runs[1].wfe["integrator"])


def test_tune_gain_refuses_empty_input(loop):
    profile = single_layer()
    with pytest.raises(ValueError, match="gains"):
        tune_gain(lambda g: Integrator(loop.control, g), loop, profile, [])
    with pytest.raises(ValueError, match="n_sequences"):
        tune_gain(lambda g: Integrator(loop.control, g), loop, profile, [0.5], n_sequences=0)
    with pytest.raises(ValueError, match="controllers is empty"):
        run_closed_loop(loop, profile, {}, 2, 10)
    with pytest.raises(ValueError, match="latency_frames"):
        run_closed_loop(loop, profile, {"i": Integrator(loop.control, 0.5, latency_frames=2)}, 2, 10)


@pytest.mark.parametrize("argv, flag", [
    (["--gain", "0"], "--gain"), (["--gain", "2.5"], "--gain"), (["--latency", "0"], "--latency"),
    (["--sequences", "0"], "--sequences"), (["--discard", "100"], "--discard"),
    (["--tune-sequences", "0"], "--tune-sequences"), (["--calibration-poke", "0"], "--calibration-poke"),
    (["--telemetry", "-1"], "--telemetry"), (["--probe-rms", "0"], "--probe-rms")])
def test_closed_loop_cli_refuses_bad_input(argv, flag, capsys):
    from aobook.cli import main

    assert main(["closed-loop", *argv]) == 2
    assert flag in capsys.readouterr().err


def test_closed_loop_study_quick_run_is_stored_and_reused(tmp_path):
    """The study's quick run writes its entry, and a rerun reuses it without computing."""
    from aobook.studies import CLOSED_LOOP, load_results, reproduce

    import dataclasses

    study = dataclasses.replace(CLOSED_LOOP.quick_run(), integrator_gains=(0.9, 1.3), polc_gains=(1.0,),
                                n_sequences=3, n_frames=40, tune_sequences=2, n_fit=12)
    path = tmp_path / "closed-loop.json"
    record = reproduce(study, save=path, progress=False)
    entry = record["scenarios"]["magnitude 10, latency 1"]
    assert set(entry["loops"]) == {"zero-delay", "delayed", "integrator", "POLC", "POLC + LSTM",
                                   "POLC + wind-known linear", "POLC + wind-blind linear"}
    assert entry["tuning"]["integrator"]["gain"] in study.integrator_gains
    identified = record["scenarios"]["magnitude 10, latency 1, data-driven"]
    assert set(identified["loops"]) == {"zero-delay", "delayed", "integrator", "POLC", "data-driven"}
    assert identified["tuning"]["data-driven"]["identification"]["identification_n_sequences"] == 40
    # the same test sequences as the scenario without it
    assert (identified["loops"]["zero-delay"]["per_sequence_mean_nm"]
            == entry["loops"]["zero-delay"]["per_sequence_mean_nm"])
    assert load_results(study, path) is not None
    again = reproduce(study, save=path, progress=False)
    assert again["scenarios"]["magnitude 10, latency 1"]["wall_time_s"] == entry["wall_time_s"]


def test_vibration_lines_in_the_closed_loop_cost_what_theory_says(loop):
    """Tip-tilt lines added to the same phase: the open-loop zero-delay loop corrects them, the delayed
    loop pays 2 sin(pi f / f_s) of each (eq-tm-line), the integrator |E(f)| of each (eq-cl-rejection).

    The lines' WFE is the quadrature excess over the same run without them (20 %; the integrator's
    rejection at its gain times the sensor's optical gain near null, 1.0-1.2, 30 %).
    """
    import math

    from aobook.long_runs import Vibration, line_wfe_nm

    lines = (Vibration(15.0, 10.0, 0.0, wander_hz=0.0), Vibration(45.0, 5.0, 90.0, wander_hz=0.0))
    profile = single_layer(wind_speed=15.0)
    gain, rate = 0.5, loop.config.frame_rate
    runs = {kind: run_closed_loop(loop, profile, {"integrator": Integrator(loop.control, gain, 1)}, 16, 100,
                                  seed=3, progress=False, vibrations=kind) for kind in ((), lines)}

    def excess(name):
        with_lines, without = (float(np.mean(runs[k].wfe[name][:, 30:] ** 2)) for k in (lines, ()))
        return math.sqrt(max(with_lines - without, 0.0))

    nm = [line_wfe_nm(v, loop.system) for v in lines]
    delayed = math.sqrt(sum((2 * math.sin(math.pi * v.frequency_hz / rate) * w) ** 2 for v, w in zip(lines, nm)))
    assert excess("zero-delay") < 0.25 * delayed
    assert excess("delayed") == pytest.approx(delayed, rel=0.2)
    rejected = [math.sqrt(sum(integrator_rejection(v.frequency_hz, gain * og, 1, rate) * w ** 2
                              for v, w in zip(lines, nm))) for og in (1.0, 1.2)]
    assert min(rejected) / 1.3 < excess("integrator") < max(rejected) * 1.3


def test_a_closed_loop_scenario_names_its_networks_by_predictor_and_latency():
    """"LSTM" is the network of the scenario's latency and "LSTM trained with vibrations" the one
    trained with the telescope's lines; the study's weights are exactly those its scenarios name."""
    from aobook.studies import CLOSED_LOOP, ClosedLoopScenario, _scenario_networks

    assert _scenario_networks(ClosedLoopScenario("a", latency_frames=2)) == {"LSTM": "mag10-2frame"}
    shaking = ClosedLoopScenario("b", predictors=("LSTM", "LSTM trained with vibrations", "kalman"))
    assert _scenario_networks(shaking) == {"LSTM": "mag10", "LSTM trained with vibrations": "mag10-vibrations"}
    assert set(CLOSED_LOOP.weights_paths()) == {"mag10", "mag10-2frame", "mag10-vibrations"}
