"""DM fitting, interaction and control matrices, and the latency loops."""

import subprocess
from pathlib import Path

import numpy as np
import pytest

from aobook import atmosphere as at
from aobook import loop as L
from aobook.config import SystemConfig
from aobook.dm import soapy_piezo_influence
from aobook.wfs import ShackHartmann

CONFIG = SystemConfig()
ROOT = Path(__file__).resolve().parent.parent
SOAPY_PYTHON = ROOT / "benchmarks" / ".venv-soapy" / "bin" / "python"


@pytest.fixture(scope="module")
def system():
    return L.OpenLoopAO(CONFIG)


def test_influence_functions(system):
    dm = system.dm
    assert dm.n_actuators == 64 and dm.pitch == pytest.approx(0.6)
    # a unit command is exp(ln(c) (r / pitch)^2): 1 rad at the actuator, c at the next one
    x = (np.arange(CONFIG.n_pupil) + 0.5) * CONFIG.pixel_scale - 2.1
    ax, ay = dm.actuator_positions[27]
    r = np.hypot(x[None, :] - ax, x[:, None] - ay)
    expected = CONFIG.dm_coupling ** ((r / dm.pitch) ** 2)
    assert np.allclose(dm.surface(np.eye(64)[27]), expected, atol=1e-6)


def test_soapys_piezo_dm_geometry():
    config = SystemConfig.paper()
    influence, positions = soapy_piezo_influence(config)
    n, n_act = config.n_pupil, config.n_actuators_across
    # Soapy pads the DM by round(n / n_act) elements a side and spaces n_act + 2 nodes over it
    pitch = (n + 2 * round(n / n_act) - 1) / (n_act + 1) * config.pixel_scale
    xs = positions[:n_act, 0]
    assert np.allclose(np.diff(xs), pitch) and pitch == pytest.approx(0.579, abs=1e-3)
    assert np.allclose(xs, -xs[::-1]) and np.allclose(positions[::n_act, 1], xs)
    grid = influence.reshape(n_act, n_act, n, n)
    # the cut to the pupil is centred: a mirrored actuator has the mirrored function
    assert np.allclose(grid[:, ::-1], grid[:, :, :, ::-1], atol=1e-6)
    assert np.allclose(grid[::-1], grid[:, :, ::-1], atol=1e-6)
    # each function peaks at its actuator (within a pixel), 1 there before its mean is removed
    x = (np.arange(n) + 0.5) * config.pixel_scale - config.telescope_diameter / 2
    for k in (9, 27, 36, 54):
        iy, ix = np.unravel_index(np.argmax(influence[k]), (n, n))
        assert abs(x[ix] - positions[k, 0]) <= config.pixel_scale and abs(x[iy] - positions[k, 1]) <= config.pixel_scale
        assert influence[k].max() == pytest.approx(1.0, abs=0.05)


@pytest.mark.skipif(not SOAPY_PYTHON.exists(), reason="Soapy's virtual environment (benchmarks/.venv-soapy) "
                    "is not installed")
def test_soapys_piezo_dm_is_soapys_own(tmp_path):
    config = SystemConfig.paper()
    out = tmp_path / "soapy-influence.npy"
    cmd = [str(SOAPY_PYTHON), str(ROOT / "benchmarks" / "soapy_loop_worker.py"), "--out", str(tmp_path / "x.json"),
           "--dump-influence", str(out), "--dm-type", "Piezo", "--pokes-nm", "1",
           "--n-actuators", str(config.n_actuators_across ** 2), "--pupil-size", str(config.n_pupil),
           "--diameter", str(config.telescope_diameter), "--obscuration", str(config.central_obscuration),
           "--n-subaps", str(config.n_subaps_across)]
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path, timeout=300)
    influence, _ = soapy_piezo_influence(config)
    assert np.abs(np.load(out) - influence).max() < 1e-5


def test_control_matrix_inverts_the_interaction_matrix(system):
    """A combination of the DM's own controlled modes is reconstructed exactly."""
    u, s, vt = np.linalg.svd(system.interaction, full_matrices=False)
    controlled = vt[s >= CONFIG.svd_conditioning * s[0]]
    assert system.n_modes == len(controlled)
    c0 = controlled.T @ np.random.default_rng(0).normal(size=len(controlled))
    assert np.allclose(system.control @ system.interaction @ c0, c0, atol=1e-12)


def test_dm_shape_is_reproduced_through_the_wfs(system):
    """Through the real (noise-free) WFS a DM shape comes back within 7% RMS."""
    u, s, vt = np.linalg.svd(system.interaction, full_matrices=False)
    c0 = vt[s >= CONFIG.svd_conditioning * s[0]].T @ np.random.default_rng(0).normal(size=system.n_modes)
    c0 *= 30.0 / np.abs(system.dm.surface(c0)).max()  # 30 rad peak: spots move ~0.7 arcsec
    phase = system.dm.surface(c0)[None]
    slopes = ShackHartmann(CONFIG.replace(noise=False)).measure(phase)
    residual = system.residual(phase, slopes)[0][system.mask]
    assert np.sqrt(np.mean(residual**2)) < 0.07 * np.std(phase[0][system.mask])


def test_fitting_error_on_screens(system):
    """Least-squares DM fit of r0 = 0.16 m screens: sigma^2 = kappa (d / r0)^(5/3).

    kappa = 0.28 is the value usually quoted for continuous face-sheet DMs (piston-only
    segments give about 1.03); a least-squares fit with Gaussian influence functions and
    a 25 m outer scale give less. Ours is 0.18.
    """
    phase = at.phase_frames(at.single_layer(), CONFIG, 40, 1, seed=3)[:, 0]
    fit = phase - system.dm.surface(system.dm.fit(phase, system.mask))
    values = fit[:, system.mask]
    values = values - values.mean(axis=-1, keepdims=True)
    kappa = np.mean(values**2) / (CONFIG.subap_diameter / 0.16) ** (5 / 3)
    assert 0.12 < kappa < 0.30, kappa


def test_wfe_gram_form_equals_direct_residual(system):
    phase = at.phase_frames(at.single_layer(), CONFIG, 2, 3, seed=1)
    slopes = system.wfs.measure(phase, seed=0)
    direct = np.sqrt(np.mean(system.residual(phase, slopes)[..., system.mask] ** 2, axis=-1)) * L.rad_to_nm
    assert np.allclose(system.wfe(phase, slopes), direct, rtol=1e-5)


def test_delay():
    s = np.arange(12, dtype=float).reshape(1, 4, 3)
    d = L.delayed(s, 1)
    assert np.all(np.isnan(d[0, 0])) and np.array_equal(d[0, 1:], s[0, :3])
    assert np.array_equal(L.delayed(s, 0), s)
    with pytest.raises(ValueError, match="latency_frames"):
        L.delayed(s, -1)


def test_latency_ordering_and_bandwidth_error(system):
    """Magnitude 10, 15 m/s, r0 = 0.16 m: WFE_0 < WFE_1 < WFE_2 and sigma_BW in 65-92 nm.

    The paper gives sigma_BW = 78.3 +- 4.4 nm. An externally supplied 'predictor' that
    returns the current slopes reproduces the zero-delay loop exactly.
    """
    result = L.simulate(system, at.single_layer(wind_speed=15.0), 24, 40, seed=7,
                        progress=False, predictors={"oracle": lambda s: s})
    wfe = [L.mean_wfe(result.wfe[f"latency {k}"], 2) for k in (0, 1, 2)]
    assert wfe[0] < wfe[1] < wfe[2], wfe
    bw = L.bandwidth_error(result.wfe["latency 1"], result.wfe["latency 0"], 2)
    assert 65.0 < bw < 92.0, bw
    assert np.allclose(result.wfe["oracle"], result.wfe["latency 0"])


def test_simulation_is_reproducible(system):
    a = L.simulate(system, at.single_layer(), 3, 5, seed=1, progress=False, chunk_sequences=2)
    b = L.simulate(system, at.single_layer(), 3, 5, seed=1, progress=False, chunk_sequences=2)
    assert np.array_equal(a.slopes, b.slopes)
    assert np.array_equal(a.wfe["latency 1"], b.wfe["latency 1"], equal_nan=True)


def test_per_sequence_winds(system):
    """Faster wind, larger bandwidth error: per-sequence winds reach each sequence."""
    speeds = np.array([5.0, 5.0, 25.0, 25.0])
    r = L.simulate(L.OpenLoopAO(CONFIG.replace(noise=False)), at.single_layer(), 4, 20, seed=2,
                   progress=False, wind_speed=speeds, chunk_sequences=2)
    gap = r.wfe["latency 1"][:, 2:].mean(axis=1) ** 2 - r.wfe["latency 0"][:, 2:].mean(axis=1) ** 2
    assert gap[2:].min() > 4 * gap[:2].max()
