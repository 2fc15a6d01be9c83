"""Boiling turbulence (frozen flow plus an autoregressive change of each mode) against theory."""

import dataclasses

import numpy as np
import pytest

from test_atmosphere import L0, PIXEL, R0, _structure_function

from aobook import atmosphere as at
from aobook.config import SystemConfig

FRAME_RATE = 150.0  # Hz


@pytest.mark.parametrize("alpha, boiling_time", [(0.7, None), (1.0, 0.05)])
def test_structure_function_after_many_frames(alpha, boiling_time):
    """After 60 frames of boiling the screens are still von Karman, within 5% from 2 px to 32 px.

    50 screens of 128 px moving with the wind, sampled at frames 15, 30, 45 and 60: with
    alpha = 0.7 the samples are independent (0.7^15 = 0.005); with the mode-dependent form
    (alpha = 0.875 per frame at f = 1/L0) the largest scales are not. The tolerance is
    that of the frozen-flow screens (test_atmosphere): 300 frozen screens of 128 px
    measure 0.986 to 1.043 of theory over these separations, the boiling ones 0.97 to
    1.01 (a set of 100 screens scatters by about 1.5% at 2 px; the Nyquist row and column
    that the boiling screens leave out hold 0.02% of D there).
    """
    n, n_screens = 128, 50
    screens = at.BoilingScreens(n_screens, n, PIXEL, R0, L0, np.random.default_rng(3), FRAME_RATE, alpha,
                                boiling_time)
    samples = []
    for t in range(61):
        if t:
            screens.step()
        if t and t % 15 == 0:
            x0 = np.full(n_screens, -0.37 * t)
            samples.append(screens.sample(x0, 0.21 * t + np.zeros(n_screens), n).astype(float))
    separations = np.array([2, 4, 8, 16, 32])
    measured = _structure_function(np.concatenate(samples), separations)
    ratio = measured / at.von_karman_structure_function(separations * PIXEL, R0, L0)
    assert np.all(np.abs(ratio - 1) < 0.05), ratio


def _moving_frame_modes(alpha, boiling_time, n_screens=64, n_frames=30, n=32, pixel=0.15):
    """Fourier modes of full-screen windows, turned back into the frame moving with the wind.

    Returns the modes, shape (n_screens, n_frames, n, n), the screens and the |f| of each mode.
    """
    screens = at.BoilingScreens(n_screens, n, pixel, R0, L0, np.random.default_rng(5), FRAME_RATE, alpha,
                                boiling_time, subharmonics=False)
    k = np.round(np.fft.fftfreq(n) * n)
    modes = np.empty((n_screens, n_frames, n, n), complex)
    for t in range(n_frames):
        if t:
            screens.step()
        x0, y0 = -0.37 * t, 0.21 * t  # pixels: a wind of 0.43 px per frame at 30 deg
        window = screens.sample(np.full(n_screens, x0), np.full(n_screens, y0), n).astype(float)
        # the window is s(x + x0): its FFT is psi(k) exp(2 pi i k.x0 / n)
        modes[:, t] = np.fft.fft2(window) * np.exp(-2j * np.pi * (k[None, :] * x0 + k[:, None] * y0) / n)
    f = np.hypot(k[None, :], k[:, None]) / (n * pixel)
    return modes, screens, f


def _correlation(modes, tau, where):
    """Re <psi_(t+tau) conj psi_t> / <|psi|^2> over screens, frames and the modes ``where``, per screen."""
    a, b = modes[:, tau:][..., where], modes[:, :modes.shape[1] - tau][..., where]
    power = 0.5 * (np.abs(a) ** 2 + np.abs(b) ** 2)
    per_screen = np.sum((a * b.conj()).real, axis=(1, 2)) / np.sum(power, axis=(1, 2))
    return per_screen.mean(), per_screen.std(ddof=1) / np.sqrt(len(per_screen))


def test_mode_correlation_decays_as_alpha_to_the_lag():
    """<psi_(t+tau) psi_t*> / <|psi|^2> = alpha^tau for every mode, within 4 standard errors.

    64 screens of 32 px over 30 frames; the standard error is that of the mean of the
    64 screens' estimates. The modes that a real screen pairs with themselves (f = 0,
    Nyquist) are left out.
    """
    alpha = 0.9
    modes, _, f = _moving_frame_modes(alpha, None)
    where = (f > 0) & (f < 0.5 / 0.15 * 0.99)
    for tau in (1, 2, 5, 10):
        rho, se = _correlation(modes, tau, where)
        assert abs(rho - alpha**tau) < 4 * se, (tau, rho, alpha**tau, se)


def test_mode_dependent_boiling_follows_its_form():
    """With a boiling time the one-frame correlation of each |f| band is alpha(f) of the form, within 4 SE."""
    boiling_time = 0.2  # s: alpha = 0.967 per frame at f = 1/L0, 0.86 at 0.4 and 0.55 at 3 cycles/m
    modes, screens, f = _moving_frame_modes(1.0, boiling_time)
    edges = np.array([0.2, 0.6, 1.2, 2.0, 3.2])  # cycles/m
    for lo, hi in zip(edges[:-1], edges[1:]):
        where = (f >= lo) & (f < hi)
        rho, se = _correlation(modes, 1, where)
        # the power-weighted mean of alpha(f) over the band (the PSD weights every mode)
        weight = at.von_karman_psd(f[where], R0, L0)
        expected = np.sum(weight * at.boiling_coefficient(f[where], FRAME_RATE, L0, 1.0, boiling_time)) / weight.sum()
        assert abs(rho - expected) < 4 * se, (lo, hi, rho, expected, se)


def test_plane_waves_boil_with_their_own_alpha():
    """The low-frequency plane waves follow the same recursion: <c_(t+1) c_t*> / <|c|^2> = alpha within 4 SE."""
    alpha, n_screens, n_frames = 0.9, 100, 20
    screens = at.BoilingScreens(n_screens, 32, 0.15, R0, L0, np.random.default_rng(8), FRAME_RATE, alpha)
    coeffs = np.empty((n_frames,) + screens.sh_coeffs.shape, complex)
    for t in range(n_frames):
        if t:
            screens.step()
        coeffs[t] = screens.sh_coeffs
    a, b = coeffs[1:], coeffs[:-1]
    per_screen = np.sum((a * b.conj()).real, axis=(0, 2)) / np.sum(0.5 * (np.abs(a) ** 2 + np.abs(b) ** 2),
                                                                    axis=(0, 2))
    rho, se = per_screen.mean(), per_screen.std(ddof=1) / np.sqrt(n_screens)
    assert abs(rho - alpha) < 4 * se, (rho, se)
    # and they keep their variance: <|c|^2> / amp^2 = 2 (a complex Gaussian of unit parts)
    ratio = np.mean(np.abs(coeffs[-1]) ** 2, axis=0) / screens._sh_amp ** 2
    assert np.mean(ratio) == pytest.approx(2.0, rel=0.05)


def test_alpha_one_is_frozen_flow():
    """alpha = 1: the layer is translated rigidly, and matches the spline-sampled frozen screen of the same seed."""
    config = SystemConfig()
    # 5.625 m/s at 150 Hz is one 3.75 cm pixel per frame: each frame is the last one moved by a pixel
    profile = at.single_layer(wind_speed=5.625, wind_direction=0.0)
    phase = at.phase_frames(dataclasses.replace(profile, boiling=1.0), config, 2, 6, seed=1)
    assert np.max(np.abs(phase[:, 1:, :, 1:] - phase[:, :-1, :, :-1])) < 1e-5 * np.abs(phase).max()
    # a sub-pixel wind: the same draws as the frozen-flow path, shifted exactly in Fourier space
    # instead of by the quintic spline; they differ by 0.14% rms (the spline's error and the
    # Nyquist row and column the boiling screen leaves out)
    profile = at.single_layer(wind_speed=15.0, wind_direction=30.0)
    frozen = at.phase_frames(profile, config, 3, 10, seed=7)
    boiling = at.phase_frames(dataclasses.replace(profile, boiling=1.0), config, 3, 10, seed=7)
    assert np.std(boiling - frozen) < 0.005 * np.std(frozen)


def test_same_seed_same_data():
    config = SystemConfig()
    profile = dataclasses.replace(at.four_layer_profile(), boiling=0.97, boiling_time=(0.5, 0.5, 1.0, 1.0))
    first = at.phase_frames(profile, config, 2, 4, seed=11)
    assert np.array_equal(first, at.phase_frames(profile, config, 2, 4, seed=11))
    assert not np.array_equal(first, at.phase_frames(profile, config, 2, 4, seed=12))
    # the first frame is the same frozen screen whatever the boiling rate
    other = at.phase_frames(dataclasses.replace(profile, boiling=0.9), config, 2, 4, seed=11)
    assert np.array_equal(first[:, 0], other[:, 0]) and not np.array_equal(first[:, 1], other[:, 1])


@pytest.mark.parametrize("field, value, name", [
    ("boiling", 0.0, "boiling"), ("boiling", 1.2, "boiling"), ("boiling", -0.5, "boiling"),
    ("boiling", np.nan, "boiling"), ("boiling_time", -1.0, "boiling_time"), ("boiling_time", 0.0, "boiling_time"),
    ("boiling", (0.9, 0.9), "boiling")])
def test_bad_boiling_is_refused(field, value, name):
    with pytest.raises(ValueError, match=name):
        at.LayerProfile(**{field: value})


def test_bad_coefficient_is_refused():
    with pytest.raises(ValueError, match="alpha"):
        at.boiling_coefficient(1.0, FRAME_RATE, L0, alpha=0.0)
    with pytest.raises(ValueError, match="boiling_time"):
        at.boiling_coefficient(1.0, FRAME_RATE, L0, boiling_time=-0.1)


def test_frozen_profile_has_no_boiling():
    profile = at.single_layer()
    assert profile.boiling is None and profile.boiling_time is None and not profile.boils
    assert at.LayerProfile(fractions=(0.5, 0.5), wind_speeds=(5, 10), wind_directions=(0, 0), altitudes=(0, 1),
                           boiling=0.99).boiling == (0.99, 0.99)


def test_scenario_takes_the_boiling_rate():
    from aobook.studies import STUDIES, Scenario

    scenario = Scenario("boiling", profile="four-layer", boiling=0.97)
    assert scenario.layer_profile(0.157).boiling == (0.97,) * 4
    assert scenario.definition()["boiling"] == 0.97
    # a scenario that does not boil is recorded as before the field existed
    for study in STUDIES.values():
        for frozen in study.scenarios:
            assert "boiling" not in frozen.definition() and not frozen.layer_profile(study.r0).boils


def test_cli_simulate_takes_boiling():
    from aobook.cli import _build_parser

    assert _build_parser().parse_args(["simulate", "--boiling", "0.98"]).boiling == 0.98
    assert _build_parser().parse_args(["simulate"]).boiling is None
