"""The main-venv side of ``benchmarks/soapy_loop.py``: its summary and the worker's command line.

Soapy itself is not installed in the main venv, so the worker is not run here; these
tests check what the driver hands it and what it makes of the WFEs it gets back.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from aobook.atmosphere import four_layer_profile
from aobook.loop import rad_to_nm

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def soapy_loop():
    spec = importlib.util.spec_from_file_location("soapy_loop", ROOT / "benchmarks" / "soapy_loop.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_summary_averages_each_sequence_after_the_cut_off_then_over_sequences(soapy_loop):
    # frames before the cut-off (NaN where the loop has no measurement yet, or large) are ignored
    wfe = np.array([[np.nan, 900.0, 100.0, 110.0],
                    [np.nan, 900.0, 130.0, 150.0]])
    out = soapy_loop.summary(wfe.tolist(), start_frame=2)
    assert out["mean_nm"] == pytest.approx(122.5)
    assert out["sem_nm"] == pytest.approx(np.std([105.0, 140.0], ddof=1) / np.sqrt(2))
    assert out["n_sequences"] == 2


def test_the_worker_gets_the_guide_star_system_and_the_poke_in_nm(soapy_loop, tmp_path):
    study, config, profile = soapy_loop.scenario(10.0)
    assert config.magnitude == 10.0 and profile.wind_speeds == (15.0,)
    poke = soapy_loop.SOAPY_POKES[0]
    cmd = soapy_loop.soapy_command(config, profile, 10.0, poke * rad_to_nm, 3, study.n_frames,
                                   tmp_path / "influence.npy", tmp_path / "out.json", study.seed)
    args = dict(zip(cmd[2::2], cmd[3::2]))
    assert float(args["--pokes-nm"]) == pytest.approx(soapy_loop.SOAPY_DEFAULT_POKE_NM)
    assert float(args["--magnitude"]) == 10.0 and float(args["--r0"]) == study.r0
    assert int(args["--n-actuators"]) == config.n_actuators_across ** 2
    assert int(args["--pupil-size"]) == config.n_pupil
    # the check against Soapy's own loop stays below the iteration whose readout Soapy skips
    assert int(args["--check-frames"]) <= 48


def test_a_multi_layer_profile_is_refused_by_its_layer_count(soapy_loop, tmp_path):
    _, config, _ = soapy_loop.scenario(10.0)
    with pytest.raises(ValueError, match="one layer, got 4"):
        soapy_loop.soapy_command(config, four_layer_profile(), 10.0, 10.0, 3, 100, tmp_path / "i.npy",
                                 tmp_path / "o.json", 1)


def test_the_preset_worker_gets_soapys_piezo_dm_its_threshold_conditioning_and_poke(soapy_loop, tmp_path):
    study, config, profile = soapy_loop.scenario(6.0, "paper")
    assert config.dm_influence == "soapy-piezo" and config.magnitude == 6.0
    cmd = soapy_loop.soapy_command(config, profile, 6.0, config.calibration_poke * rad_to_nm, 3, study.n_frames,
                                   None, tmp_path / "out.json", study.seed)
    args = dict(zip(cmd[2::2], cmd[3::2]))
    assert args["--dm-type"] == "Piezo" and "--influence" not in args
    assert float(args["--threshold"]) == 0.0
    # Soapy's svdConditioning is relative to the largest singular value, as aobook's is: passed as it is
    assert float(args["--svd-conditioning"]) == config.svd_conditioning
    assert float(args["--pokes-nm"]) == pytest.approx(20.0 * 500.0 / (2 * np.pi))
    custom = soapy_loop.soapy_command(config, profile, 6.0, 10.0, 3, study.n_frames, tmp_path / "i.npy",
                                      tmp_path / "out.json", study.seed)
    args = dict(zip(custom[2::2], custom[3::2]))
    assert args["--dm-type"] == "CustomShapes" and args["--influence"] == str(tmp_path / "i.npy")


def test_soapys_piezo_dm_is_refused_for_the_gaussian_dm(soapy_loop, tmp_path):
    _, config, profile = soapy_loop.scenario(10.0)
    with pytest.raises(ValueError, match="Piezo DM is not dm_influence = 'gaussian'"):
        soapy_loop.soapy_command(config, profile, 10.0, 10.0, 3, 100, None, tmp_path / "o.json", 1)


def test_a_part_resumes_on_its_own_definition_and_leaves_the_other_as_stored(soapy_loop):
    pokes = {"definition": {"a": 1}, "runs": {"soapy / x": 1}, "commit": "c", "command": "python x"}
    preset = {"definition": {"b": 2}, "runs": {"aobook / y": 2}}
    record, section = soapy_loop.part_record({**pokes, "preset": preset}, "preset", {"b": 2})
    assert section is record["preset"] and section["runs"] == {"aobook / y": 2}
    assert {k: record[k] for k in pokes} == pokes
    record, section = soapy_loop.part_record({**pokes, "preset": preset}, "preset", {"b": 3})
    assert section == {"definition": {"b": 3}, "runs": {}} and record["runs"] == pokes["runs"]
    record, section = soapy_loop.part_record({**pokes, "preset": preset}, "pokes", {"a": 4})
    assert section is record and record["runs"] == {} and record["preset"] == preset
    record, section = soapy_loop.part_record({}, "pokes", {"a": 1})
    assert record == {"definition": {"a": 1}, "runs": {}}


def test_the_paper_figures_of_the_preset_loops(soapy_loop):
    figures = soapy_loop.paper_figures()
    assert figures == {(6.0, 0): 157.1, (10.0, 0): 243.4, (10.0, 1): 253.9, (6.0, 2): 225.6}
