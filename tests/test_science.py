"""The science camera against diffraction theory: Airy rings, Parseval, Marechal, tilt, halo shape."""

import dataclasses

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import j1

from aobook import science
from aobook.atmosphere import single_layer
from aobook.config import ARCSEC, SystemConfig
from aobook.loop import OpenLoopAO, delayed, simulate, simulate_chunk
from aobook.wfs import pupil_mask

N_PUPIL = 112
WAVELENGTH = 1.65e-6
#: Phase at the science wavelength to phase at 500 nm, the unit psf() takes.
TO_500 = WAVELENGTH / 500e-9


def annular_amplitude(r, eps):
    """Field of the annular pupil's diffraction pattern at r lambda/D, 1 on axis (Hankel transform)."""
    v = np.pi * np.maximum(np.asarray(r, float), 1e-12)
    inner = eps**2 * 2 * j1(eps * v) / (eps * v) if eps > 0 else 0.0
    return (2 * j1(v) / v - inner) / (1 - eps**2)


def first_dark_ring(image):
    """First zero of the PSF along +x (lambda/D): where sqrt(I), signed, crosses zero between two pixels."""
    c = image.image.shape[0] // 2
    r, a = image.offsets[c:], np.sqrt(image.image[c, c:])
    i = int(np.argmin(a[: 2 * image.oversampling]))              # the minimum before 2 lambda/D
    j = i - 1 if a[i - 1] < a[i + 1] else i + 1
    return r[i] + (r[j] - r[i]) * a[i] / (a[i] + a[j])


def screens(filt, n_frames, sigma, seed):
    """Gaussian random phase with amplitude spectrum ``filt``, scaled to RMS ``sigma`` (rad) over the annulus."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(n_frames, N_PUPIL, N_PUPIL)) + 1j * rng.normal(size=(n_frames, N_PUPIL, N_PUPIL))
    phase = np.fft.ifft2(noise * filt).real
    inside = phase[:, pupil_mask(SystemConfig()) > 0.5]
    return phase * sigma / np.sqrt(np.mean((inside - inside.mean(-1, keepdims=True)) ** 2))


def frequencies():
    """Spatial frequencies (cycles per pixel) of the pupil grid: fx, fy, |f| and Kolmogorov's |f|^(-11/6)."""
    fx, fy = np.meshgrid(np.fft.fftfreq(N_PUPIL), np.fft.fftfreq(N_PUPIL))
    f = np.hypot(fx, fy)
    kolmogorov = np.where(f > 0, np.maximum(f, 1e-12) ** (-11 / 6), 0.0)
    return fx, fy, f, kolmogorov


@pytest.mark.parametrize("obscuration", [0.0, 1.2, 2.0])
def test_a_flat_wavefront_gives_strehl_1_and_the_annular_airy_pattern(obscuration):
    config = SystemConfig(central_obscuration=obscuration)
    eps = obscuration / config.telescope_diameter
    image = science.psf(np.zeros((2, N_PUPIL, N_PUPIL)), config, oversampling=8)
    assert science.strehl(image).peak == pytest.approx(1.0, abs=1e-6)
    assert image.pixel_scale_arcsec == pytest.approx(WAVELENGTH / 4.2 / 8 / ARCSEC)    # 0.0101"
    # the azimuthal profile against theory's on the same pixels, to 1e-3 of the peak out to
    # 40 lambda/D (measured 1.6e-4 unobscured, 5e-4 obscured: the 112-pixel pupil's jagged edges)
    theory = dataclasses.replace(image, image=annular_amplitude(np.hypot(*np.meshgrid(image.offsets,
                                                                                      image.offsets)), eps) ** 2)
    measured, expected = science.contrast_profile(image), science.contrast_profile(theory)
    within = measured.radius <= 40
    assert np.max(np.abs(measured.mean - expected.mean)[within]) < 1e-3
    # the first dark ring: 1.220 lambda/D unobscured, inward as eps grows (1.122 at the telescope's
    # eps = 0.286, 1.014 at 0.476), found within 0.01 lambda/D (measured 0.003, 0.006, 0.0005)
    zero = brentq(annular_amplitude, 0.8, 1.5, args=(eps,))
    assert zero == pytest.approx({0.0: 1.2197, 1.2: 1.1224, 2.0: 1.0143}[obscuration], abs=1e-4)
    assert first_dark_ring(image) == pytest.approx(zero, abs=0.01)


def test_the_flux_is_the_inverse_fill_fraction_by_parseval_whatever_the_phase():
    # sum |FFT_n(A e^{i phi})|^2 = n^2 sum A^2: over the diffraction peak (sum A)^2 the image's
    # flux in (lambda/D)^2 is n_pupil^2 / n_in = D^2 / pupil area, and no phase changes it
    config = SystemConfig()
    fill = (pupil_mask(config) > 0.5).mean()
    flat = science.psf(np.zeros((1, N_PUPIL, N_PUPIL)), config)
    rough = science.psf(np.random.default_rng(0).normal(0, 2.0, (3, N_PUPIL, N_PUPIL)), config, chunk_frames=2)
    for image in (flat, rough):
        assert image.image.sum() * image.pixel_scale**2 * fill == pytest.approx(1.0, abs=1e-6)
    # equivalently: the diffraction-limited central pixel holds fill / oversampling^2 of the light
    assert flat.image.max() / flat.image.sum() == pytest.approx(fill / flat.oversampling**2, rel=1e-6)


@pytest.mark.parametrize("sigma", [0.2, 0.5])
def test_white_gaussian_phase_gives_the_marechal_strehl(sigma):
    # for a Gaussian phase, <|mean_pupil e^{i phi}|^2> = exp(-sigma^2) + (1 - exp(-sigma^2)) / n_in
    # (bias 2e-5 for 9,856 pixels); the 32-frame mean scatters by sqrt(2 S (1 - S) / n_in / 32)
    # < 1.1e-3 about it: a tolerance of 5e-3 is over 4 standard deviations
    phase = np.random.default_rng(1).normal(0.0, sigma, (32, N_PUPIL, N_PUPIL)) * TO_500
    image = science.psf(phase, SystemConfig())
    ratio = science.strehl(image)
    assert image.wfe_nm == pytest.approx(sigma * WAVELENGTH * 1e9 / (2 * np.pi), rel=5e-3)  # 52.5, 131.3 nm
    assert ratio.peak == pytest.approx(np.exp(-sigma**2), abs=5e-3)
    assert ratio.peak == pytest.approx(ratio.marechal, abs=5e-3)


def test_kolmogorov_phase_gives_the_marechal_strehl_within_two_per_cent():
    # spatially correlated: Marechal is then an approximation (the per-frame variance scatters,
    # so exp(-<sigma>^2) > exp(-<sigma^2>)); measured 0.853 from the peak against 0.859
    *_, kolmogorov = frequencies()
    image = science.psf(screens(kolmogorov, 64, 0.4, seed=2) * TO_500, SystemConfig())
    ratio = science.strehl(image)
    assert ratio.peak == pytest.approx(ratio.marechal, rel=0.02)
    assert ratio.peak == pytest.approx(np.exp(-0.4**2), rel=0.02)


def test_a_tip_moves_the_image_by_its_angle_without_blurring_it():
    config = SystemConfig()
    x = (np.arange(N_PUPIL) + 0.5) * config.pixel_scale - config.telescope_diameter / 2
    for tilt in [(3.25, -1.5), (2.6, -1.3)]:                        # lambda/D along x and y
        # a tilt of t lambda/D is a phase 2 pi t x / D at the science wavelength
        phase = 2 * np.pi * (tilt[0] * x[None, :] + tilt[1] * x[:, None]) / config.telescope_diameter
        image = science.psf(phase[None] * TO_500, config)
        iy, ix = np.unravel_index(np.argmax(image.image), image.image.shape)
        assert abs(image.offsets[ix] - tilt[0]) <= image.pixel_scale / 2      # the nearest pixel
        assert abs(image.offsets[iy] - tilt[1]) <= image.pixel_scale / 2
    # on the grid of pixels, the moved peak is the diffraction-limited one: Marechal, blind to the
    # difference between moving and blurring, says 1e-15
    tip = np.broadcast_to(2 * np.pi * 3.25 * x / config.telescope_diameter, (1, N_PUPIL, N_PUPIL))
    on_grid = science.psf(tip * TO_500, config)
    ratio = science.strehl(on_grid)
    assert ratio.peak == pytest.approx(1.0, abs=1e-9) and ratio.marechal < 1e-10


def test_a_bandwidth_error_spreads_the_halo_along_the_wind():
    # the residual of a frozen flow delayed by s = 3 pixels along 30 deg, phi(r) - phi(r - s u): its
    # spectrum is Kolmogorov's times 4 sin^2(pi s f.u), nothing across the wind; 0.5 rad, 32 frames
    config = SystemConfig()
    fx, fy, f, kolmogorov = frequencies()
    u = np.cos(np.pi / 6), np.sin(np.pi / 6)
    sheared = screens(2 * np.abs(np.sin(np.pi * 3 * (fx * u[0] + fy * u[1]))) * kolmogorov, 32, 0.5, seed=3)
    isotropic = screens(f * kolmogorov, 32, 0.5, seed=3)           # the same power, in every direction
    diffraction = science.psf(np.zeros((1, N_PUPIL, N_PUPIL)), config).image

    def along_over_across(image, direction, light_removed=False):
        if light_removed:                                          # the halo alone, beyond S x the Airy pattern
            image = dataclasses.replace(image, image=image.image - science.strehl(image).peak * diffraction)
        profile = science.contrast_profile(image, direction=direction)
        halo = (profile.radius >= 3) & (profile.radius <= 25)
        return np.mean(profile.along[halo]) / np.mean(profile.across[halo])

    wind = science.psf(sheared * TO_500, config)
    # in the image, 2.8 times brighter along the wind from 3 to 25 lambda/D (the Airy rings are the
    # same in every direction); the halo alone 8.3 times; across the wind 0.35; the mirror direction,
    # -30 deg, where s f.u is half its size, is not the wind's (0.57: the angle turns from +x to +y)
    assert along_over_across(wind, 30.0) > 2.0
    assert along_over_across(wind, 30.0, light_removed=True) > 5.0
    assert along_over_across(wind, 120.0) < 0.5
    assert along_over_across(wind, -30.0) < 1.0
    # the isotropic control: along and across agree within 10% (measured 1.6%)
    assert along_over_across(science.psf(isotropic * TO_500, config), 30.0) == pytest.approx(1.0, abs=0.1)


@pytest.fixture(scope="module")
def system():
    """The default system, built once (interaction and control matrices)."""
    return OpenLoopAO(SystemConfig())


def test_the_loop_residual_gives_the_loops_own_wfe_and_a_strehl_near_marechal(system):
    phase, slopes = simulate_chunk(system.wfs, single_layer(), 2, 8, np.random.SeedSequence(0))
    for latency in (0, 1):
        applied = delayed(slopes, latency)[:, latency:]            # the frames the loop has corrected
        image = science.psf(system.residual(phase[:, latency:], applied), system)
        wfe = system.wfe(phase[:, latency:], applied).mean()
        assert image.wfe_nm == pytest.approx(wfe, rel=1e-6)         # the loop's unit and pupil: rad at 500 nm
        # about 170 nm: Marechal within 2% of the image's Strehl (measured 0.1% and 0.3%)
        assert science.strehl(image).peak == pytest.approx(science.strehl(image).marechal, rel=0.02)


def test_loop_psfs_image_the_loops_of_simulate_on_the_same_phase(system):
    # 3 sequences in chunks of 2, 10 frames from frame 2: each exposure's WFE is simulate's mean WFE
    # of the same loop over the same frames, and the delayed loop's image is the dimmer
    run = dict(n_sequences=3, n_frames=10, seed=4, latencies=(0, 2), chunk_sequences=2)
    images = science.loop_psfs(system, single_layer(), start_frame=2, **run)
    wfe = simulate(system, single_layer(), progress=False, **run).wfe
    for name in ("latency 0", "latency 2"):
        assert images[name].n_frames == 3 * 8
        assert images[name].wfe_nm == pytest.approx(wfe[name][:, 2:].mean(), rel=1e-6)
    assert science.strehl(images["latency 2"]).peak < science.strehl(images["latency 0"]).peak
    with pytest.raises(ValueError, match="start_frame"):
        science.loop_psfs(system, single_layer(), start_frame=10, **run)


def test_bad_input_is_refused_naming_the_parameter():
    config = SystemConfig()
    flat = np.zeros((1, N_PUPIL, N_PUPIL))
    with pytest.raises(ValueError, match="residual_phase"):
        science.psf(np.zeros((0, N_PUPIL, N_PUPIL)), config)
    with pytest.raises(ValueError, match="residual_phase"):
        science.psf(np.zeros((1, 64, 64)), config)
    with pytest.raises(ValueError, match="residual_phase"):
        science.psf(np.full((1, N_PUPIL, N_PUPIL), np.nan), config)
    for wavelength in (0.0, -1.65e-6, np.nan):
        with pytest.raises(ValueError, match="wavelength"):
            science.psf(flat, config, wavelength=wavelength)
    with pytest.raises(ValueError, match="oversampling"):
        science.psf(flat, config, oversampling=1)
    with pytest.raises(ValueError, match="chunk_frames"):
        science.psf(flat, config, chunk_frames=0)
    with pytest.raises(ValueError, match="config_or_pupil"):
        science.psf(flat, np.zeros((N_PUPIL, N_PUPIL)))
    image = science.psf(flat, config)
    with pytest.raises(ValueError, match="half_width"):
        science.contrast_profile(image, direction=0.0, half_width=60.0)
    with pytest.raises(ValueError, match="bin_width"):
        science.contrast_profile(image, bin_width=0.0)
    with pytest.raises(ValueError, match="image"):
        science.strehl(image.image)
    # a bare pupil array has no diameter, so no scale in arcsec, unless one is given
    assert science.psf(flat, pupil_mask(config)).pixel_scale_arcsec is None
    assert science.psf(flat, pupil_mask(config), diameter=4.2).pixel_scale_arcsec == pytest.approx(
        image.pixel_scale_arcsec)
