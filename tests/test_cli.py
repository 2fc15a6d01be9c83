"""The command line: ``python -m aobook simulate`` prints what the README promises."""

import json
import os
import re
import subprocess
import sys

import pytest


def test_simulate_prints_three_wfe_then_bandwidth_error():
    cmd = [sys.executable, "-m", "aobook", "simulate", "--magnitude", "10", "--wind-speed", "15",
           "--sequences", "50"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "simulating" in run.stderr and "50/50" in run.stderr  # the tqdm bar
    values = [float(v) for v in re.findall(r"([0-9.]+) nm", run.stdout)]
    assert len(values) == 4, run.stdout
    lines = [line for line in run.stdout.splitlines() if " nm" in line]
    assert "latency 0" in lines[0] and "latency 1" in lines[1] and "latency 2" in lines[2]
    assert "bandwidth error" in lines[3]
    wfe0, wfe1, wfe2, bw = values
    assert wfe0 < wfe1 < wfe2
    assert abs(bw - (wfe1**2 - wfe0**2) ** 0.5) < 0.2
    assert 65 < bw < 92


def test_bad_argument_is_a_clear_error():
    run = subprocess.run([sys.executable, "-m", "aobook", "simulate", "--r0", "-1", "--sequences", "1"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert "r0" in run.stderr and "allowed range" in run.stderr and "Traceback" not in run.stderr


def test_evaluate_prints_every_loop_then_the_sigmas(tmp_path):
    out = tmp_path / "eval.json"
    cmd = [sys.executable, "-m", "aobook", "evaluate", "--sequences", "3", "--frames", "40", "--discard", "30",
           "--fit-sequences", "20", "--save", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                         env={**os.environ, "AOBOOK_CACHE": str(tmp_path / "cache")})
    assert run.returncode == 0, run.stderr
    lines = [line for line in run.stdout.splitlines() if line.startswith(("mean RMS WFE", "sigma"))]
    names = ["zero-delay", "delayed", "predictive", "wind-known linear", "wind-blind linear"]
    assert [line.split(", ", 1)[1].split(":")[0] for line in lines[:5]] == names, lines
    assert [line.split(":")[0] for line in lines[5:]] == ["sigma_pred", "sigma_BW", "sigma_pred / sigma_BW"]
    values = [float(re.search(r": ([0-9.]+)", line).group(1)) for line in lines]
    assert values[7] == pytest.approx(values[5] / values[6], abs=2e-3)
    record = json.loads(out.read_text())
    assert set(record["loops"]) == set(names) and record["start_frame"] == 30 and record["n_sequences"] == 3
    assert record["loops"]["delayed"]["sigma_nm"] == pytest.approx(record["sigma_bw_nm"])
    assert record["fits"]["wind-known linear"]["fitting_set"]["wind_speed_range"] == [15.0, 15.0]


def test_reproduce_refuses_an_unknown_scenario_by_its_flag():
    run = subprocess.run([sys.executable, "-m", "aobook", "reproduce", "guide-star-snr", "--scenario", "magnitude 99"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert "--scenario 'magnitude 99' is not a scenario of 'guide-star-snr'" in run.stderr
    assert "'noise-free WFS'" in run.stderr and "Traceback" not in run.stderr


def test_a_reproduce_part_records_the_whole_studys_command():
    from aobook.cli import _without_option
    argv = ["multi-layer", "--scenario", "1 layer", "--sequences", "50", "--scenario=4 layers"]
    assert _without_option(argv, "--scenario") == ["multi-layer", "--sequences", "50"]
    assert _without_option(["multi-layer"], "--scenario") == ["multi-layer"]


def test_a_run_too_large_for_memory_is_refused_before_any_work():
    run = subprocess.run([sys.executable, "-m", "aobook", "simulate", "--frames", "1000000000", "--sequences",
                          "1000000"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    assert re.search(r"n_sequences = 1000000 x n_frames = 1000000000 .* would need [0-9,.]+ GiB", run.stderr)
    assert "Traceback" not in run.stderr and "simulating" not in run.stderr


def test_reproduce_help_lists_every_study_and_its_scenarios():
    from aobook.studies import all_studies

    run = subprocess.run([sys.executable, "-m", "aobook", "reproduce", "--help"], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0
    for name, study in all_studies().items():
        assert f"  {name} (paper section {study.section}" in run.stdout
        assert all(repr(s.name) in run.stdout for s in study.scenarios)


def test_train_takes_the_ranges_of_a_wider_training_set(tmp_path):
    env = {**os.environ, "AOBOOK_CACHE": str(tmp_path / "cache")}
    out = tmp_path / "wide.pt"
    train = subprocess.run([sys.executable, "-m", "aobook", "train", "--sequences", "6", "--epochs", "1",
                            "--hidden", "6", "5", "--wind-speed-range", "5", "25", "--r0-range", "0.08", "0.3",
                            "--magnitude-range", "5", "14", "--boiling-range", "0.95", "1", "--out", str(out)],
                           capture_output=True, text=True, timeout=600, env=env)
    assert train.returncode == 0, train.stderr
    spec = json.loads(out.with_suffix(".json").read_text())["config"]["training_set"]
    assert (spec["wind_speed_range"], spec["r0_range"], spec["magnitude_range"], spec["boiling_range"]) == (
        [5.0, 25.0], [0.08, 0.3], [5.0, 14.0], [0.95, 1.0])
    bad = subprocess.run([sys.executable, "-m", "aobook", "train", "--sequences", "6", "--boiling-range", "0", "1",
                          "--out", str(tmp_path / "bad.pt")], capture_output=True, text=True, timeout=120, env=env)
    assert bad.returncode == 2 and "boiling_range" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "bad.pt").exists()


def test_train_and_compare_regimes_run_at_a_tiny_size(tmp_path):
    env = {**os.environ, "AOBOOK_CACHE": str(tmp_path / "cache")}
    out = tmp_path / "tiny.pt"
    train = subprocess.run([sys.executable, "-m", "aobook", "train", "--sequences", "6", "--epochs", "1",
                            "--hidden", "6", "5", "--out", str(out)], capture_output=True, text=True, timeout=600,
                           env=env)
    assert train.returncode == 0, train.stderr
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["epochs_run"] == 1 and record["command"].startswith("python -m aobook train --sequences 6")
    save = tmp_path / "regimes.json"
    regimes = subprocess.run([sys.executable, "-m", "aobook", "compare-regimes", "--sequences", "6",
                              "--test-sequences", "3", "--epochs", "1", "--hidden", "4", "3", "--save", str(save)],
                             capture_output=True, text=True, timeout=900, env=env)
    assert regimes.returncode == 0, regimes.stderr
    record = json.loads(save.read_text())
    assert len(record["regimes"]) == 5 and all(r["test_mse"] > 0 for r in record["regimes"])


def test_compare_recipes_and_data_efficiency_run_at_a_tiny_size(tmp_path, monkeypatch):
    import dataclasses

    from aobook import cli
    from aobook.config import SystemConfig
    from aobook.datasets import TrainingSetSpec
    from aobook.predictors import LSTMPredictor, save_predictor

    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    save = tmp_path / "recipes.json"
    args = ["compare-recipes", "--recipes", "cpu", "--sequences", "6", "--test-sequences", "4", "--epochs", "1",
            "--hidden", "4", "3", "--loop-sequences", "2", "--fit-sequences", "12", "--save", str(save)]
    assert cli.main(args) == 0
    record = json.loads(save.read_text())
    assert list(record["recipes"]) == ["cpu"] and record["scale"]["loop"]["fit_sequences"] == 12
    assert {row["wind_speed"] for row in record["recipes"]["cpu"]["loop"]} == {15.0}
    weights = tmp_path / "tiny.pt"
    spec = TrainingSetSpec(n_sequences=30, n_frames=30, seed=3)
    save_predictor(weights, LSTMPredictor((6, 5), residual=True, seed=0),
                   {"config": {"system": SystemConfig(magnitude=10.0).to_dict(),
                               "training_set": dataclasses.asdict(spec)}})
    save = tmp_path / "efficiency.json"
    assert cli.main(["data-efficiency", "--sizes", "10", "--weights", str(weights), "--min-samples", "20",
                     "--test-sequences", "4", "--save", str(save)]) == 0
    record = json.loads(save.read_text())
    assert list(record["sizes"]) == ["10"] and record["full_set"]["n_sequences"] == 30
    assert record["command"].startswith("python -m aobook data-efficiency --sizes 10")
