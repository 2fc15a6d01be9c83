"""The ``paper`` system preset: the default system is untouched, the preset's WFS is as noisy
as the physics says, and ``simulate --system paper`` is one flag away."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from aobook import cli
from aobook.config import ADDED_FIELDS, PAPER_PRESET, SystemConfig, config_hash, system_config
from aobook.dm import DeformableMirror
from aobook.loop import OpenLoopAO
from aobook.wfs import ShackHartmann, pupil_photons, wfs_snr

#: The repository's data folder.
SHIPPED = Path(__file__).resolve().parents[1] / "data"

#: The 19 fields the default system serialised to before the preset existed.
ORIGINAL_FIELDS = {"telescope_diameter", "central_obscuration", "n_subaps_across", "n_pix_subap", "n_det_pix",
                   "subap_fov", "fft_oversampling", "wfs_wavelength", "frame_rate", "magnitude", "zero_point",
                   "read_noise", "noise", "threshold", "min_illumination", "n_actuators_across", "dm_coupling",
                   "svd_conditioning", "calibration_poke"}


def test_the_default_system_is_unchanged_by_the_preset():
    default = SystemConfig()
    SystemConfig.paper(magnitude=6.0)
    assert SystemConfig() == default
    # Table 1's threshold and the 20 rad poke stay; the new fields default to aobook's conventions
    assert (default.threshold, default.calibration_poke, default.svd_conditioning) == (0.1, 20.0, 0.05)
    assert {name: getattr(default, name) for name in ADDED_FIELDS} == ADDED_FIELDS
    # it serialises and hashes as before the new fields existed (training-set caches, stored results)
    assert set(default.to_dict()) == ORIGINAL_FIELDS
    assert config_hash(default) == "0b57bb9f2533e561"
    assert SystemConfig(**default.to_dict()) == default
    # and the physics: Gaussian influence functions, photons per subaperture as DESIGN.md counts them
    dm = DeformableMirror(default)
    x = (np.arange(default.n_pupil) + 0.5) * default.pixel_scale - default.telescope_diameter / 2
    i = 27                                                  # an inner actuator
    ax, ay = dm.actuator_positions[i]
    gaussian = default.dm_coupling ** (((x[None, :] - ax) ** 2 + (x[:, None] - ay) ** 2) / dm.pitch**2)
    assert np.allclose(dm.influence[i], gaussian, atol=1e-6)
    wfs = ShackHartmann(default)
    full = wfs.illumination > 0.999
    assert np.allclose(wfs.photons[full], default.photons_per_subap, rtol=2e-3)


def test_the_preset_is_soapys_system_and_refuses_bad_fields_by_name():
    paper = SystemConfig.paper()
    assert {k: getattr(paper, k) for k in PAPER_PRESET} == PAPER_PRESET
    assert system_config("paper", magnitude=6.0) == SystemConfig.paper(magnitude=6.0)
    assert set(paper.to_dict()) == ORIGINAL_FIELDS | set(ADDED_FIELDS)
    with pytest.raises(ValueError, match="system = 'soapy' is unknown; allowed: 'default', 'paper'"):
        system_config("soapy")
    with pytest.raises(ValueError, match="photometry = 'sky' is not allowed; allowed: 'subaperture', 'soapy'"):
        SystemConfig(photometry="sky")
    with pytest.raises(ValueError, match="dm_influence = 'bimorph'"):
        SystemConfig(dm_influence="bimorph")
    with pytest.raises(ValueError, match="keep_negative_pixels = 1 must be True or False"):
        SystemConfig(keep_negative_pixels=1)
    # Soapy's photometry: the pupil's 16,965 photons at magnitude 10 shared as fill^2 by the active subapertures
    wfs = ShackHartmann(paper)
    assert wfs.photons.sum() == pytest.approx(pupil_photons(paper), rel=1e-6)
    assert pupil_photons(paper) == pytest.approx(16965, rel=1e-3)
    assert wfs.photons.max() == pytest.approx(563, abs=2)
    share = wfs.photons / wfs.illumination**2
    assert np.allclose(share, share[0], rtol=1e-5)
    # the fitted conditioning sits inside a gap of the Piezo DM's singular values: 56 modes
    # anywhere in it, at both magnitudes (the interaction matrix is noise-free)
    for cond in (0.0150, PAPER_PRESET["svd_conditioning"], 0.0188):
        assert OpenLoopAO(SystemConfig.paper(svd_conditioning=cond)).n_modes == 56


def _flat_noise(config, n_frames=200):
    """Slope noise (px, per axis) of the fully illuminated subapertures on a flat wavefront."""
    flat = np.zeros((n_frames, config.n_pupil, config.n_pupil), np.float32)
    noisy = ShackHartmann(config).measure(flat, seed=7)
    clean = ShackHartmann(config.replace(noise=False))
    error = (noisy - clean.measure(flat[:1])) / config.det_pixel_scale
    full = clean.illumination > 0.99
    return float(error[:, np.r_[full, full]].std()), clean


def test_the_presets_wfs_noise_at_magnitude_10_is_the_plain_centroids():
    """Physics check. With threshold 0 every one of the 256 pixels enters the centroid, as
    it enters the SNR formula N / sqrt(N + 256 sigma^2) of DESIGN.md: the slope noise per
    axis of a plain centre of gravity is sqrt(sum x^2 I + sigma^2 sum x^2) / N (photon
    noise, then the read noise of all 256 pixels), with N the subaperture's photons.
    Measured on a flat wavefront over 200 frames (about 1% statistical error): the preset
    meets the formula within 5%, and its noise is 4.6 times the default system's, whose
    threshold of 0.1 keeps only the few bright pixels of the diffraction-limited spot
    (with turbulence the factor is about 2.8: 0.22 px against 0.08 px)."""
    paper, default = SystemConfig.paper(), SystemConfig()
    noise_paper, clean = _flat_noise(paper)
    noise_default, _ = _flat_noise(default)
    image = clean.spots(np.zeros((1, paper.n_pupil, paper.n_pupil), np.float32))[0].numpy()
    k = int(np.argmax(clean.illumination))
    x2 = (clean._coord_x ** 2).reshape(paper.n_det_pix, paper.n_det_pix)
    n_photons = image[k].sum()
    formula = math.sqrt((x2 * image[k]).sum() + paper.read_noise**2 * x2.sum()) / n_photons
    assert noise_paper == pytest.approx(formula, rel=0.05)
    # the read-noise term alone, sigma sqrt(sum x^2) / N, is most of it: the 256 pixels of the SNR formula
    read_term = paper.read_noise * math.sqrt(x2.sum()) / n_photons
    assert 0.9 < read_term / formula < 1.0
    # and the SNR formula bounds it: sum x^2 I <= N (n^2 - 1) / 12, the mean x^2 of the window,
    # so sigma_x <= sqrt((n^2 - 1) / 12) / SNR with SNR = N / sqrt(N + 256 sigma^2)
    n = paper.n_det_pix
    snr = n_photons / math.sqrt(n_photons + n**2 * paper.read_noise**2)
    assert noise_paper <= math.sqrt((n**2 - 1) / 12) / snr
    assert wfs_snr(paper) == pytest.approx(wfs_snr(default))  # the formula's N is photons_per_subap (480)
    assert noise_paper / noise_default == pytest.approx(4.6, rel=0.10)


def test_simulate_takes_the_system_by_name_and_refuses_an_unknown_one(capsys):
    assert cli.main(["simulate", "--system", "paper", "--sequences", "2", "--frames", "14", "--discard", "12"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("aobook simulate: paper system, magnitude 10")
    lines = [line for line in out.splitlines() if line.startswith("mean RMS WFE")]
    assert len(lines) == 3 and all("standard error" in line for line in lines)
    with pytest.raises(SystemExit) as exit_:
        cli.main(["simulate", "--system", "soapy", "--sequences", "2"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--system" in err and "'soapy'" in err and "'paper'" in err and "Traceback" not in err


def test_the_factor_table_resumes_and_names_an_unknown_variant(tmp_path, monkeypatch):
    from aobook import presets

    save = tmp_path / "paper-preset.json"
    record = presets.measure_variants(save, variants=["paper preset"], n_sequences=2, n_frames=31, progress=False)
    entry = record["variants"]["paper preset"]
    assert entry["scenarios"]["magnitude 10"]["n_modes"] == 56
    assert set(entry["scenarios"]["magnitude 6"]["loops"]) == {"zero-delay", "delayed 1 frame", "delayed 2 frames"}
    assert set(record["floor"]["checks"]) == {"magnitude 10 / zero-delay", "magnitude 10 / delayed 1 frame",
                                              "magnitude 6 / zero-delay", "magnitude 6 / delayed 2 frames", "ratio"}
    monkeypatch.setattr(presets, "_measure", lambda *a, **k: pytest.fail("a stored variant was run again"))
    again = presets.measure_variants(save, variants=["paper preset"], n_sequences=2, n_frames=31, progress=False)
    assert again["variants"] == json.loads(save.read_text())["variants"] == record["variants"]
    with pytest.raises(ValueError, match="variant 'preset, gain 0.6' is unknown; allowed: 'default system'"):
        presets.measure_variants(save, variants=["preset, gain 0.6"], n_sequences=2, n_frames=31, progress=False)


def test_a_study_runs_on_the_preset_with_its_own_networks_and_results(tmp_path, monkeypatch):
    from aobook import baselines, studies
    from aobook.predictors import load_predictor, save_predictor

    study = studies.STUDIES["training-regime"]
    assert "system" not in study.to_dict() and study.on("default") == study    # the stored files still match
    paper = study.on("paper")
    assert paper.to_dict()["system"] == "paper" and paper.protocol() != study.protocol()
    assert paper.config(paper.scenarios[0]) == SystemConfig.paper(magnitude=10.0)
    assert paper.weights_paths() == {"mag10": studies.DATA / "weights" / "paper-mag10.pt"}
    assert paper.results_path == studies.DATA / "results" / "paper" / "training-regime.json"
    with pytest.raises(ValueError, match="system = 'soapy' is unknown"):
        study.on("soapy")
    with pytest.raises(ValueError, match="default system only"):
        studies.CLOSED_LOOP.on("paper")
    # a tiny run on the preset: the network named paper-mag10.pt in its data folder, its file under results/paper
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    (tmp_path / "weights").mkdir()
    monkeypatch.setattr(studies, "DATA", tmp_path)
    tiny = dataclasses.replace(paper, n_sequences=2, n_frames=16, n_fit=12, baselines=baselines.REFERENCE_BASELINES)
    with pytest.raises(ValueError, match=r"mag10 \(paper-mag10.pt\).*--system paper"):
        studies.reproduce(tiny, progress=False)
    model, meta = load_predictor(SHIPPED / "weights" / "mag10.pt")
    for name in ("paper-mag10.pt", "mag10.pt"):
        save_predictor(tmp_path / "weights" / name, model, meta)
    record = studies.reproduce(tiny, progress=False)
    assert (tmp_path / "results" / "paper" / "training-regime.json").is_file()
    assert record["study"]["system"] == "paper"
    entry = record["scenarios"]["15 m/s, 0 deg"]
    assert entry["identities"]["mag10"]["weights"]["path"].endswith("paper-mag10.pt")
    default = studies.reproduce(dataclasses.replace(tiny, system="default"), progress=False,
                                save=tmp_path / "default.json")["scenarios"]["15 m/s, 0 deg"]
    zero = {name: e["loops"]["zero-delay"]["mean_nm"] for name, e in (("paper", entry), ("default", default))}
    assert zero["paper"] > 1.3 * zero["default"]     # the preset's noisier centroids and fewer modes


def test_train_simulates_its_slopes_on_the_named_system(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    for argv, threshold in ((["--system", "paper"], 0.0), (["--system", "paper", "--threshold", "0.02"], 0.02)):
        out = tmp_path / f"net-{threshold}.pt"
        assert cli.main(["train", *argv, "--sequences", "4", "--epochs", "1", "--hidden", "4", "3",
                         "--out", str(out)]) == 0
        system = json.loads(out.with_suffix(".json").read_text())["config"]["system"]
        assert system == SystemConfig.paper(threshold=threshold).to_dict()
