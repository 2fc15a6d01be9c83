"""The telemetry study: every loop scored on the same frames, fits never on them, a stored scenario reused."""

import dataclasses

import numpy as np
import pytest

from aobook import telemetry
from aobook.telemetry import TELEMETRY, TelemetryScenario, reproduce_telemetry


def _tiny(**changes):
    """Two 4 s runs scored from 2 s, at magnitude 10 and 15 m/s, with one candidate per tuning."""
    tiny = dict(scenarios=(TelemetryScenario("15 m/s, magnitude 10"),), n_runs=2, tune_runs=1, duration_s=4.0,
                score_from_s=2.0, fit_seconds=(1.0, 2.0), n_fit=12, histories=(1, 2), ridges=(1e-2, 1.0),
                sliding={"window_s": (1.0,), "refit_s": (0.5,), "histories": (2,), "ridges": (1e-2,)},
                rls={"n_history": 1, "forgetting": (0.999,), "ridges": (1e3,)},
                frozen_flow={"lags": (2,), "forgetting": (50.0,)})
    return dataclasses.replace(TELEMETRY, **{**tiny, **changes})


def test_every_loop_is_scored_on_the_second_half_and_a_stored_scenario_is_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    study = _tiny()
    record = reproduce_telemetry(study, save=tmp_path / "t.json", progress=False)
    entry = record["scenarios"]["15 m/s, magnitude 10"]
    assert list(entry["loops"]) == list(study.loops())
    assert entry["start_frame"] == 300 and entry["n_frames"] == 600
    for name, loop in entry["loops"].items():
        assert np.isfinite(loop["mean_nm"]) and len(loop["per_run_mean_nm"]) == 2, name
        assert len(loop["binned_nm"]) == 20
    # the filters fitted on the first T seconds apply nothing before the scored frames
    assert entry["fits"]["telemetry LMMSE 1 s"]["fit_frames"] == 150
    assert entry["loops"]["telemetry LMMSE 1 s"]["binned_nm"][0] is None
    # the delayed loop is worse than zero delay, the wind-known filter better than the delayed loop
    loops = entry["loops"]
    assert loops["delayed"]["mean_nm"] > loops["zero-delay"]["mean_nm"] > loops["wind-known linear"]["mean_nm"] - 10
    assert entry["screen"]["clearance_px"] > 0

    def fail(*args, **kwargs):
        raise AssertionError("a stored scenario was computed again")
    monkeypatch.setattr(telemetry, "_entry", fail)
    assert reproduce_telemetry(study, save=tmp_path / "t.json", progress=False) == record


def test_a_study_whose_fits_would_see_the_scored_frames_is_refused_by_name():
    with pytest.raises(ValueError, match="fit_seconds"):
        _tiny(fit_seconds=(1.0, 3.0))
    with pytest.raises(ValueError, match="n_runs = 1"):
        _tiny(n_runs=1)
    with pytest.raises(ValueError, match="score_from_s"):
        _tiny(score_from_s=5.0)
    with pytest.raises(ValueError, match="change"):
        TelemetryScenario("x", change="sudden")
    with pytest.raises(ValueError, match="default system only"):
        TELEMETRY.on("paper")


def test_a_drift_and_a_step_follow_their_schedules():
    speed, direction = TelemetryScenario("d", wind_speed=(10.0, 15.0), wind_direction=(0.0, 30.0)).winds(5)
    np.testing.assert_allclose(speed, [10, 11.25, 12.5, 13.75, 15])
    speed, direction = TelemetryScenario("s", wind_speed=(10.0, 15.0), change="step").winds(4)
    np.testing.assert_array_equal(speed, [10, 10, 15, 15])
    np.testing.assert_array_equal(direction, [0, 0, 0, 0])
    assert TelemetryScenario("c").constant and not TelemetryScenario("s", wind_speed=(10.0, 15.0)).constant


def test_a_scenario_with_kalman_lines_adds_them_tuned_on_the_tuning_run(tmp_path, monkeypatch):
    """The vibration lines' Kalman filters join the plain ones, each T with the contrast the
    tuning run chose among the scenario's, and the lines each test run's fit found."""
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    shaking = TelemetryScenario("vibrations", vibrations=telemetry.TELESCOPE_VIBRATIONS,
                                kalman_lines={"n_lines": 1, "contrasts": (4.0, 30.0)})
    study = _tiny(scenarios=(shaking,))
    entry = reproduce_telemetry(study, save=tmp_path / "t.json", progress=False)["scenarios"]["vibrations"]
    for seconds in study.fit_seconds:
        name = f"Kalman + lines {seconds:g} s"
        assert np.isfinite(entry["loops"][name]["mean_nm"]), name
        assert [row["line_contrast"] for row in entry["selection"][name]] == [4.0, 30.0]
        assert entry["fits"][name]["line_contrast"] in (4.0, 30.0) and len(entry["fits"][name]["lines"]) == 2
    assert entry["definition"]["kalman_lines"] == {"n_lines": 1, "contrasts": [4.0, 30.0]}
    assert "kalman_lines" not in TelemetryScenario("still").definition()
    with pytest.raises(ValueError, match="kalman_lines"):
        TelemetryScenario("bad", kalman_lines={"n_lines": 0, "contrasts": (4.0,)})


def test_a_scenario_runs_its_own_networks_beside_the_studys(tmp_path, monkeypatch):
    """A network named by one scenario only is run and recorded there, and its weights are part of that
    scenario's identity, not of the others'."""
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    own = TelemetryScenario("own network", networks=("mag10",))
    study = _tiny(scenarios=(own, TelemetryScenario("15 m/s, magnitude 10")), networks=())
    record = reproduce_telemetry(study, save=tmp_path / "t.json", progress=False, scenarios=["own network"])
    entry = record["scenarios"]["own network"]
    assert "mag10" in entry["loops"] and set(entry["identities"]) == {"mag10"}
    assert study.weights_paths() == {} and set(study.weights_paths(own)) == {"mag10"}
    assert own.definition()["networks"] == ["mag10"] and "networks" not in study.scenarios[1].definition()
