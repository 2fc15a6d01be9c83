"""Shack-Hartmann WFS against analytic tilts and photon statistics."""

import math

import numpy as np
import pytest
import torch

from aobook import wfs as W
from aobook.config import ARCSEC, SystemConfig

CONFIG = SystemConfig()
N = CONFIG.n_pupil
X = (np.arange(N) + 0.5) * CONFIG.pixel_scale - CONFIG.telescope_diameter / 2


def _tilt(alpha_x, alpha_y=0.0):
    """Phase (rad at 500 nm) of a tilt of (alpha_x, alpha_y) arcsec."""
    k = 2 * np.pi * ARCSEC / W.PHASE_WAVELENGTH
    return k * (alpha_x * X[None, :] + alpha_y * X[:, None])


def test_geometry_has_36_active_subapertures():
    sh = W.ShackHartmann(CONFIG)
    assert sh.n_subaps == 36 and sh.n_slopes == 72
    # the central one is obscured, the corners are out
    assert not sh.active[3, 3] and not sh.active[0, 0] and sh.active[0, 3]
    assert np.all(sh.illumination >= 0.5)


def test_flux_is_the_photometric_zero_point():
    sh = W.ShackHartmann(CONFIG)
    flux = sh.spots(np.zeros((1, N, N)))[0].sum(dim=(-2, -1)).numpy()
    # 2e9 photons/s/m^2 * 0.36 m^2 * 10^-4 / 150 Hz = 480 for a full subaperture
    assert flux.max() == pytest.approx(480.0, rel=1e-4)
    assert np.allclose(flux / 480.0, sh.illumination, atol=0.03)


@pytest.mark.parametrize("alpha", [0.3, 0.6, 1.0, -0.8])
def test_tilt_gives_analytic_slope(alpha):
    """Noise-free slopes of a pure tilt are within 5% of the tilt, on both axes."""
    sh = W.ShackHartmann(CONFIG.replace(noise=False))
    sx = sh.measure(_tilt(alpha)[None])[0]
    sy = sh.measure(_tilt(0.0, alpha)[None])[0]
    # cross-talk comes only from the partly illuminated edge subapertures: below 2%
    assert np.allclose(sx[:36], alpha, rtol=0.05) and np.allclose(sx[36:], 0.0, atol=0.02 * abs(alpha))
    assert np.allclose(sy[36:], alpha, rtol=0.05) and np.allclose(sy[:36], 0.0, atol=0.02 * abs(alpha))


def test_pixelation_limits_the_linear_range_below_a_pixel():
    """The diffraction-limited spot (0.21 arcsec) is undersampled by 0.245 arcsec pixels:
    the TCoG over-responds to shifts well below a pixel. This is why the interaction
    matrix is poked with about a pixel of spot motion (SystemConfig.calibration_poke)."""
    sh = W.ShackHartmann(CONFIG.replace(noise=False))
    gain = sh.measure(_tilt(0.05)[None])[0, :36].mean() / 0.05
    assert gain > 1.1


def _noisy_images(config, n_frames, seed=0):
    sh = W.ShackHartmann(config)
    spots = sh.spots(np.zeros((1, N, N))).expand(n_frames, -1, -1, -1).contiguous()
    gen = torch.Generator().manual_seed(seed)
    return sh, spots, sh.detect(spots, gen)


@pytest.mark.parametrize("magnitude, paper_snr", [(10.0, 17.6), (8.0, 52.5)])
def test_snr_from_photon_statistics(magnitude, paper_snr):
    """Mean / std of the detected flux of a full subaperture is the paper's SNR within 5%.

    16,000 noisy images of one fully illuminated subaperture: the sample variance
    scatters by sqrt(2 / 16,000) = 1.1%, so the 5% tolerance is 4.5 standard errors.
    """
    config = CONFIG.replace(magnitude=magnitude)
    sh = W.ShackHartmann(config)
    full = int(np.argmax(sh.illumination))
    spots = sh.spots(np.zeros((1, N, N)))[:, full].expand(16000, -1, -1).contiguous()
    images = sh.detect(spots, torch.Generator().manual_seed(1))
    flux = images.sum(dim=(-2, -1)).double()
    measured = (flux.mean() / flux.std()).item()
    assert measured == pytest.approx(paper_snr, rel=0.05)
    assert W.wfs_snr(config) == pytest.approx(paper_snr, rel=0.05)
    # Poisson + Gaussian: variance = N + n_pix sigma^2
    expected_var = config.photons_per_subap + 256 * config.read_noise**2
    assert flux.var().item() == pytest.approx(expected_var, rel=0.05)


def test_cog_photon_noise_matches_theory():
    """Plain CoG, photon noise only: var(c) = sigma_spot^2 / N (linear propagation)."""
    config = CONFIG.replace(read_noise=0.0, threshold=0.0)
    sh, spots, images = _noisy_images(config, 4000, seed=2)
    full = int(np.argmax(sh.illumination))
    cog = W.thresholded_cog(images[:, full], 0.0)[:, 0].double()
    mean_spot = spots[0, full].double()
    coords = torch.arange(16, dtype=torch.float64) - 7.5
    n_photons = mean_spot.sum()
    spot_var = (mean_spot.sum(dim=0) * coords**2).sum() / n_photons
    assert cog.var().item() == pytest.approx((spot_var / n_photons).item(), rel=0.07)


@pytest.mark.parametrize("threshold, magnitudes, tolerance", [
    (0.0, (6.0, 8.0, 10.0), 0.05),  # plain CoG: exactly 1 / sqrt(N)
    (0.1, (5.0, 6.5, 8.0), 0.05),   # TCoG, bright enough that the threshold stays put
])
def test_slope_noise_falls_as_inverse_sqrt_photons(threshold, magnitudes, tolerance):
    """Photon-limited: std(slope) * sqrt(N) is the same at every magnitude.

    At magnitude 10 (480 photons) the TCoG's threshold, a fraction of the noisy peak,
    starts to move with the noise, and the TCoG noise rises 16% above the 1 / sqrt(N)
    law; the test keeps to the regime where the law applies.
    """
    products = []
    for magnitude in magnitudes:
        config = CONFIG.replace(magnitude=magnitude, read_noise=0.0, threshold=threshold)
        sh, spots, images = _noisy_images(config, 3000, seed=3)
        cog = W.thresholded_cog(images, config.threshold)[..., 0]  # (frames, subaps)
        products.append(cog.std(dim=0).mean().item() * math.sqrt(config.photons_per_subap))
    assert np.ptp(products) / np.mean(products) < tolerance, products


def test_noise_free_mode_and_seeds():
    phase = _tilt(0.4)[None].repeat(3, axis=0)
    clean = W.ShackHartmann(CONFIG.replace(noise=False))
    assert np.array_equal(clean.measure(phase, seed=1), clean.measure(phase, seed=2))
    noisy = W.ShackHartmann(CONFIG)
    a, b, c = noisy.measure(phase, seed=1), noisy.measure(phase, seed=1), noisy.measure(phase, seed=2)
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_ideal_wfs_on_zernike_tilt_and_modes():
    ideal = W.IdealWFS(CONFIG)
    slopes = ideal.measure(_tilt(0.5, -0.2)[None])[0]
    assert np.allclose(slopes[:36], 0.5, rtol=1e-3) and np.allclose(slopes[36:], -0.2, rtol=1e-3)
    # a combination of modes 2-36 is decomposed exactly
    rng = np.random.default_rng(0)
    a = rng.normal(size=35)
    phase = np.tensordot(a, ideal.modes, axes=1)
    assert np.allclose(ideal.coefficients(phase[None])[0], a, atol=1e-8)
    # piston does not leak into the modes that are not orthogonal to it over the annulus
    assert np.allclose(ideal.coefficients(phase[None] + 40.0)[0], a, atol=1e-8)
    assert np.allclose(ideal.measure(phase[None] + 40.0), ideal.measure(phase[None]), atol=1e-4)


def test_ideal_and_real_wfs_agree_on_low_orders():
    """On a smooth low-order phase the real WFS reads the ideal slopes within 5% RMS.

    The amplitude (8 rad per mode) moves the spots by 0.1 to 1 arcsec: beyond the
    pixelation range of this undersampled spot and well inside the 4 arcsec field.
    """
    ideal = W.IdealWFS(CONFIG)
    rng = np.random.default_rng(1)
    phase = np.tensordot(rng.normal(size=9) * 8.0, ideal.modes[:9], axes=1)[None]
    real = W.ShackHartmann(CONFIG.replace(noise=False)).measure(phase)[0]
    expected = ideal.measure(phase)[0]
    assert np.sqrt(np.mean((real - expected) ** 2)) < 0.05 * np.sqrt(np.mean(expected**2))


@pytest.mark.parametrize("shape", [(2, N, N - 1), (N,), (1, 64, 64)])
def test_non_square_or_wrong_pupil_grid_is_refused(shape):
    with pytest.raises(ValueError, match="pupil grid"):
        W.ShackHartmann(CONFIG).measure(np.zeros(shape))


def test_nan_phase_is_refused():
    phase = np.zeros((1, N, N))
    phase[0, 5, 5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        W.ShackHartmann(CONFIG).measure(phase)


def test_noll_indices():
    assert [W.noll_to_nm(j) for j in range(1, 12)] == [
        (0, 0), (1, 1), (1, -1), (2, 0), (2, -2), (2, 2), (3, -1), (3, 1), (3, -3), (3, 3), (4, 0)]
