"""Tests of the studies as data and of the resumable reproduce run, at a tiny scale."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from aobook import baselines, cli, plotting, studies
from aobook.atmosphere import LayerProfile, single_layer
from aobook.config import SystemConfig
from aobook.evaluation import check_protocol
from aobook.loop import OpenLoopAO, simulate
from aobook.predictors import LinearPredictor, load_predictor, save_predictor


def test_every_study_builds_its_atmospheres_winds_and_quick_run():
    for name, study in studies.STUDIES.items():
        assert study.name == name
        check_protocol(study.n_sequences, study.n_frames, study.start_frame, study.latency_frames)
        for scenario in study.scenarios:
            assert isinstance(scenario.layer_profile(study.r0), LayerProfile)
        json.dumps(study.to_dict())
        quick = study.quick_run()
        assert 0 < quick.n_sequences < study.n_sequences
        assert {s.name for s in quick.scenarios} <= {s.name for s in study.scenarios}
        check_protocol(quick.n_sequences, quick.n_frames, quick.start_frame, quick.latency_frames)
        assert quick.protocol() != study.protocol()
    multi = studies.STUDIES["multi-layer"]
    profiles = {s.name: s.layer_profile(multi.r0) for s in multi.scenarios}
    assert profiles["35 layers"].n_layers == 35 and profiles["4 layers"].n_layers == 4
    assert set(profiles["35 layers, one direction"].wind_directions) == {0.0}
    assert profiles["1 layer"].wind_speeds == (9.21,)
    assert profiles["35 layers"].effective_wind_speed() == pytest.approx(9.21, abs=0.05)   # the paper's V_5/3
    speed, direction = studies.STUDIES["varying-wind"].scenarios[0].winds(40, 100)
    assert direction is None and speed.shape == (40, 100) and np.all(speed == speed[0])
    assert np.all(speed[0, :20] == speed[0, 0]) and len(set(speed[0, 20:30])) == 1 and speed[0, 30] != speed[0, 29]
    assert np.all((speed >= 10.0) & (speed <= 15.0))
    snr = studies.STUDIES["guide-star-snr"]
    configs = [snr.config(s) for s in snr.scenarios]
    assert [c.magnitude for c in configs[:-1]] == [float(m) for m in range(5, 15)]
    assert all(c.noise for c in configs[:-1])
    assert configs[-1].noise is False and configs[-1].magnitude == snr.magnitude
    assert snr.config(studies.Scenario("x")) == SystemConfig(magnitude=6.0)


def test_the_conditions_study_moves_one_training_condition_at_a_time():
    study = studies.all_studies()["conditions"]
    profiles = {s.name: s.layer_profile(study.r0) for s in study.scenarios}
    frozen = profiles["frozen flow"]
    assert (frozen.r0, frozen.L0, frozen.wind_speeds, frozen.boils) == (0.16, 25.0, (15.0,), False)
    assert profiles["r0 0.08 m"].r0 == 0.08 and profiles["r0 0.08 m"].L0 == 25.0
    assert profiles["L0 100 m"].L0 == 100.0 and profiles["L0 100 m"].r0 == 0.16
    assert profiles["wind 25 m/s"].wind_speeds == (25.0,)
    assert profiles["boiling 0.95"].boiling == (0.95,) and profiles["boiling 0.95"].boiling_time is None
    assert profiles["boiling time 1 s"].boiling_time == (1.0,) and profiles["boiling time 1 s"].boiling is None
    # every other field is the training atmosphere's
    for name, profile in profiles.items():
        changed = {field for field in ("r0", "L0", "wind_speeds", "boiling", "boiling_time")
                   if getattr(profile, field) != getattr(frozen, field)}
        assert len(changed) == (0 if name == "frozen flow" else 1), (name, changed)
    # the grid: every pair of wind and r0, the rest the training atmosphere's
    grid = studies.all_studies()["conditions-grid"]
    cells = {(p.wind_speeds[0], p.r0): p for p in (s.layer_profile(grid.r0) for s in grid.scenarios)}
    assert set(cells) == {(v, r0) for v in studies.GRID_WINDS for r0 in studies.GRID_R0} and len(grid.scenarios) == 25
    assert all(p.n_layers == 1 and p.L0 == 25.0 and not p.boils for p in cells.values())
    assert grid.networks() == ("mag10", *studies.GENERALISTS) and grid.quick_run().n_sequences < grid.n_sequences
    # the fields added to Scenario are recorded only where set: older entries still match
    assert set(studies.Scenario("x").definition()).isdisjoint({"boiling", "boiling_time", "r0", "L0"})
    assert studies.Scenario("x", r0=0.1, L0=50.0).definition()["r0"] == 0.1


def test_scenarios_run_in_parts_merge_into_one_file(tmp_path, monkeypatch):
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    snr = studies.STUDIES["guide-star-snr"]
    study = dataclasses.replace(snr, predictors=("mag10",), generalists=(), n_sequences=3, n_frames=36, n_fit=20,
                                baselines=baselines.REFERENCE_BASELINES,
                                scenarios=(snr.scenarios[-1], snr.scenarios[8]))
    save = tmp_path / "snr.json"
    first = studies.reproduce(study, save=save, progress=False, scenarios=["magnitude 13"])
    assert set(first["scenarios"]) == {"magnitude 13"} and studies.load_results(study, save) is None
    record = studies.reproduce(study, save=save, progress=False, scenarios=["noise-free WFS"])
    assert set(record["scenarios"]) == {"magnitude 13", "noise-free WFS"}
    assert studies.load_results(study, save) == json.loads(save.read_text())
    errors = {name: r["slope_error_mas"] for name, r in record["scenarios"].items()}
    assert set(errors["magnitude 13"]) == {"measured", "ideal"}
    assert set(errors["magnitude 13"]["ideal"]) == {"zero-delay", "delayed", "mag10", *baselines.REFERENCE_BASELINES}
    ideal_zero = {name: e["ideal"]["zero-delay"]["mean_mas"] for name, e in errors.items()}
    assert ideal_zero["noise-free WFS"] < ideal_zero["magnitude 13"]       # the same phase, and noise on top
    with pytest.raises(ValueError, match="'magnitude 99'.*'noise-free WFS', 'magnitude 13'"):
        studies.reproduce(study, save=save, progress=False, scenarios=["magnitude 99"])
    # a loop added later gets its slope errors beside the stored loops'
    registry = baselines.BASELINES.copy()
    registry.register(baselines.Baseline("persistence", "the last measurement", _persistence))
    monkeypatch.setattr(baselines, "BASELINES", registry)
    grown = dataclasses.replace(study, baselines=(*study.baselines, "persistence"))
    after = studies.reproduce(grown, save=save, progress=False)["scenarios"]["magnitude 13"]["slope_error_mas"]
    assert set(after["ideal"]) == {*errors["magnitude 13"]["ideal"], "persistence"}
    assert after["ideal"]["mag10"] == errors["magnitude 13"]["ideal"]["mag10"]
    assert after["measured"]["persistence"]["mean_mas"] == pytest.approx(after["measured"]["delayed"]["mean_mas"])


def test_reproduce_writes_resumes_and_matches(tmp_path, monkeypatch):
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    study = dataclasses.replace(studies.STUDIES["varying-wind"], n_sequences=3, n_frames=40, n_fit=20,
                                start_frame=25, baselines=baselines.REFERENCE_BASELINES)
    save = tmp_path / "varying-wind.json"
    record = studies.reproduce(study, save=save, progress=False)
    assert set(record["scenarios"]) == {"speed switching", "direction switching"}
    result = record["scenarios"]["direction switching"]
    assert set(result["loops"]) == {"zero-delay", "delayed", "mag10", *studies.GENERALISTS, "wind-known linear",
                                    "wind-blind linear"}
    assert result["identities"]["generalist"]["weights"]["path"] == "data/weights/generalist.pt"
    assert result["identities"]["generalist-relative"]["weights"]["path"] == "data/weights/generalist-relative.pt"
    assert len(result["wind_direction_per_frame"]) == 40 and result["wind_speed_per_frame"] is None
    assert len(result["loops"]["mag10"]["per_frame_mean_nm"]) == 40
    assert result["identities"]["mag10"]["weights"]["path"] == "data/weights/mag10.pt"
    assert len(result["loops"]["mag10"]["per_sequence_mean_nm"]) == 3
    assert studies.load_results(study, save) == json.loads(save.read_text())
    assert studies.load_results(dataclasses.replace(study, seed=1), save) is None    # another definition
    # resuming skips what is written: a record with one scenario gets only the other one run
    partial = json.loads(save.read_text())
    kept = partial["scenarios"].pop("speed switching")
    partial["scenarios"]["direction switching"]["marker"] = True
    save.write_text(json.dumps(partial))
    again = studies.reproduce(study, save=save, progress=False)
    assert again["scenarios"]["direction switching"]["marker"] is True
    assert again["scenarios"]["speed switching"]["loops"]["mag10"]["mean_nm"] == pytest.approx(
        kept["loops"]["mag10"]["mean_nm"])


def test_generalists_join_the_default_systems_studies_without_changing_their_protocol():
    study = studies.STUDIES["two-frame-latency"]
    assert study.networks() == ("mag10-2frame", "mag10 x2", "generalist x2", "generalist-relative x2")
    assert study.loops()[:4] == study.networks() and study.loops()[4:] == study.baselines
    assert study.weights_paths()["generalist x2"] == studies.DATA / "weights" / "generalist.pt"
    assert study.weights_paths()["generalist-relative x2"] == studies.DATA / "weights" / "generalist-relative.pt"
    without = dataclasses.replace(study, generalists=())
    assert "generalists" not in without.to_dict()
    assert study.to_dict()["generalists"] == ["generalist x2", "generalist-relative x2"]
    assert study.protocol() == without.protocol()      # the stored loops of the study's own networks still hold
    paper = study.on("paper")                           # trained on the default system only
    assert paper.generalists == () and set(paper.weights_paths()) == {"mag10-2frame", "mag10 x2"}
    networks, identities = studies.network_predictors(study, names=["generalist x2"])
    assert set(networks) == set(identities) == {"generalist x2"} and identities["generalist x2"]["n_steps"] == 2
    assert networks["generalist x2"].latency_frames == 2
    with pytest.raises(ValueError, match="'mag10' is not a network of study 'two-frame-latency'"):
        studies.network_predictors(study, names=["mag10"])


def test_missing_weights_and_bad_protocols_are_refused(tmp_path):
    unshipped = dataclasses.replace(studies.STUDIES["two-frame-latency"], predictors=("no-such-weights", "mag10 x2"))
    with pytest.raises(ValueError, match=r"no-such-weights \(no-such-weights.pt\)"):
        studies.reproduce(unshipped, save=tmp_path / "x.json", progress=False)
    with pytest.raises(ValueError, match="start_frame = 100"):
        studies.reproduce(dataclasses.replace(studies.STUDIES["varying-wind"], start_frame=100),
                          save=tmp_path / "x.json", progress=False)
    assert not (tmp_path / "x.json").exists()


def test_every_baseline_of_a_study_is_fitted_and_scored(tmp_path, monkeypatch):
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    study = dataclasses.replace(studies.STUDIES["training-regime"], n_sequences=3, n_frames=30, n_fit=16)
    scenario = study.scenarios[0]
    data = baselines.FittingData(study.config(scenario), study, scenario, study.latency_frames)
    fitted = baselines.BASELINES.fit(study.baselines, data)
    assert list(fitted) == list(study.baselines) == list(baselines.BASELINES)
    # what each fit sees: only the wind-known filter's sees the test's atmosphere
    assert baselines.BASELINES.not_knowing_atmosphere() == ("wind-blind linear", "wind-blind EOF", "adaptive",
                                                            "wind bank", "frozen flow")
    assert fitted["wind-blind EOF"].metadata["n_modes"] in (50, 100, 200, 400)
    assert fitted["adaptive"].metadata["prior"]["n_history"] == 2 and len(fitted["wind bank"].members) == 24
    assert fitted["wind-known linear"].metadata["fitting_set"]["seed"] == study.seed + 7001     # never the test's
    assert fitted["kalman"].metadata["fitting_set"]["seed"] == study.seed + 7001
    assert fitted["kalman"].metadata["noise_set"]["seed"] == study.seed + 7002
    assert fitted["frozen flow"].metadata["lag_frames"] in (2, 4, 6, 8)
    assert len(fitted["frozen flow"].metadata["selection"]) == 12
    record = studies.reproduce(study, save=tmp_path / "all.json", progress=False)
    entry = record["scenarios"]["15 m/s, 0 deg"]
    assert set(entry["loops"]) == {"zero-delay", "delayed", "mag10", *studies.GENERALISTS, *baselines.BASELINES}
    assert entry["identities"]["wind-blind EOF"]["constants"] == {"n_modes": [50, 100, 200, 400]}
    json.dumps(record)
    with pytest.raises(ValueError, match="'oracle' unknown"):
        dataclasses.replace(study, baselines=("oracle",))


def _persistence(data):
    """The toy baseline: apply the last measurement, which is the delayed loop."""
    n = 72
    return LinearPredictor(np.vstack([np.eye(n), np.zeros((1, n))]), 1, latency_frames=data.latency_frames,
                           metadata={"fitting_set": None})


def _record_scored_loops(monkeypatch):
    """A list that gets the sorted loop names of every ``score_predictors`` call of ``reproduce``."""
    scored = []
    score = studies.score_predictors

    def spy(system, profile, loops, *args, **kwargs):
        scored.append(sorted(loops))
        return score(system, profile, loops, *args, **kwargs)
    monkeypatch.setattr(studies, "score_predictors", spy)
    return scored


def test_a_new_baseline_is_one_registry_entry_and_only_its_loop_is_computed(tmp_path, monkeypatch, capsys):
    """Registered in a copy of the registry, it appears in the scores, the styles and the CLI; nothing is refitted."""
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    study = dataclasses.replace(studies.STUDIES["training-regime"], n_sequences=3, n_frames=24, n_fit=12,
                                baselines=("wind-blind linear",))
    save = tmp_path / "training-regime.json"
    before = studies.reproduce(study, save=save, progress=False)["scenarios"]["15 m/s, 0 deg"]
    registry = baselines.BASELINES.copy()
    registry.register(baselines.Baseline("persistence", "the last measurement, applied one frame late",
                                         _persistence, style={"color": "#123456", "linestyle": ":",
                                                              "label": "persistence"}))
    monkeypatch.setattr(baselines, "BASELINES", registry)
    grown = dataclasses.replace(study, baselines=("wind-blind linear", "persistence"))
    assert studies.load_results(grown, save) is None                   # its loop is missing
    scored = _record_scored_loops(monkeypatch)
    monkeypatch.setattr(studies, "STUDIES", {study.name: grown})
    assert cli.main(["reproduce", study.name, "--save", str(save)]) == 0
    assert scored == [["persistence"]]                                  # neither mag10 nor the linear filter again
    assert "persistence" in capsys.readouterr().out
    after = json.loads(save.read_text())["scenarios"]["15 m/s, 0 deg"]
    for name in ("zero-delay", "delayed", "mag10", "wind-blind linear"):
        assert after["loops"][name] == before["loops"][name]
    # persistence applies s_t at frame t + 1: it is the delayed loop, sequence by sequence
    assert after["loops"]["persistence"]["mean_nm"] == pytest.approx(after["loops"]["delayed"]["mean_nm"], rel=1e-6)
    d, _ = after["paired"]["persistence - mag10"]
    assert d == pytest.approx(-after["paired"]["mag10 - persistence"][0])
    assert d == pytest.approx(after["paired"]["delayed - mag10"][0], abs=1e-3)
    assert studies.load_results(grown, save) is not None and studies.load_results(study, save) is not None
    assert plotting.loop_style("persistence") == {"color": "#123456", "linestyle": ":", "label": "persistence"}


def test_loops_stored_without_per_sequence_means_are_rerun_beside_an_added_loop(tmp_path, monkeypatch):
    """Files written before per-sequence means were recorded: an added loop could not be paired with them."""
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    study = dataclasses.replace(studies.STUDIES["training-regime"], n_sequences=3, n_frames=24, n_fit=12,
                                generalists=(), baselines=("wind-blind linear",))
    save = tmp_path / "training-regime.json"
    before = studies.reproduce(study, save=save, progress=False)["scenarios"]["15 m/s, 0 deg"]
    old = json.loads(save.read_text())
    for loop in old["scenarios"]["15 m/s, 0 deg"]["loops"].values():
        loop.pop("per_sequence_mean_nm")
    save.write_text(json.dumps(old))
    scored = _record_scored_loops(monkeypatch)
    grown = dataclasses.replace(study, generalists=("generalist",))
    after = studies.reproduce(grown, save=save, progress=False)["scenarios"]["15 m/s, 0 deg"]
    assert scored == [["generalist", "mag10", "wind-blind linear"]]
    assert all("per_sequence_mean_nm" in loop for loop in after["loops"].values())
    assert after["loops"]["mag10"]["mean_nm"] == pytest.approx(before["loops"]["mag10"]["mean_nm"], rel=1e-9)
    assert {"generalist - mag10", "generalist - wind-blind linear", "mag10 - generalist"} <= set(after["paired"])
    # with every loop's per-sequence means stored, a further loop is computed alone
    scored.clear()
    studies.reproduce(dataclasses.replace(grown, generalists=("generalist", "mag8")), save=save, progress=False)
    assert scored == [["mag8"]]


def test_stored_loops_go_stale_when_their_weights_or_constants_change(tmp_path, monkeypatch):
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    data = tmp_path / "data"
    (data / "weights").mkdir(parents=True)
    for suffix in (".pt", ".json"):
        shutil.copy(studies.DATA / "weights" / f"mag10{suffix}", data / "weights" / f"mag10{suffix}")
    monkeypatch.setattr(studies, "DATA", data)
    study = dataclasses.replace(studies.STUDIES["training-regime"], n_sequences=3, n_frames=24, n_fit=12,
                                generalists=(), baselines=("wind-blind EOF",))
    save = tmp_path / "r.json"
    first = studies.reproduce(study, save=save, progress=False)["scenarios"]["15 m/s, 0 deg"]
    assert studies.load_results(study, save) is not None
    model, meta = load_predictor(data / "weights" / "mag10.pt")
    with torch.no_grad():
        model.fc.bias += 1e-3
    save_predictor(data / "weights" / "mag10.pt", model, {"config": meta["config"]})
    assert studies.load_results(study, save) is None                  # other weights
    second = studies.reproduce(study, save=save, progress=False)["scenarios"]["15 m/s, 0 deg"]
    assert second["loops"]["wind-blind EOF"] == first["loops"]["wind-blind EOF"]       # kept
    assert second["loops"]["mag10"]["mean_nm"] != first["loops"]["mag10"]["mean_nm"]   # recomputed
    assert "wind-blind EOF - mag10" in second["paired"]               # paired from the stored per-sequence means
    registry = baselines.BASELINES.copy()
    registry._entries["wind-blind EOF"] = dataclasses.replace(registry["wind-blind EOF"],
                                                               constants={"n_modes": (50, 100)})
    monkeypatch.setattr(baselines, "BASELINES", registry)
    assert studies.load_results(study, save) is None                  # other constants


def test_results_do_not_depend_on_the_thread_count(monkeypatch):
    system = OpenLoopAO(SystemConfig(magnitude=10.0))
    runs = []
    for threads in (1, 2):
        monkeypatch.setattr(torch, "get_num_threads", lambda threads=threads: threads)
        runs.append(simulate(system, single_layer(), 5, 12, seed=3, latencies=(0, 1), progress=False))
    np.testing.assert_array_equal(runs[0].slopes, runs[1].slopes)
    np.testing.assert_array_equal(runs[0].wfe["latency 1"][:, 1:], runs[1].wfe["latency 1"][:, 1:])


def test_a_chapter_loads_matching_results_or_runs_the_studys_quick_run(tmp_path, monkeypatch):
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    study = dataclasses.replace(studies.STUDIES["training-regime"], seed=5,
                                quick={"n_fit": 12, "baselines": ("wind-blind linear",)})
    record, source = studies.book_results(study, quick=True)          # no stored file has this protocol
    assert source.startswith("computed here, 8 sequences of 32 frames")
    assert list(record["scenarios"]) == ["15 m/s, 0 deg"] and record["scenarios"]["15 m/s, 0 deg"]["n_sequences"] == 8
    monkeypatch.setattr(studies, "load_results", lambda s: {"stored": s.name})
    assert studies.book_results(study, quick=True) == ({"stored": "training-regime"},
                                                       "loaded from data/results/training-regime.json")
    assert studies.book_results(study, quick=True, stored=False)[1].startswith("computed here")
