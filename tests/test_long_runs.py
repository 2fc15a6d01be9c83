"""Long runs: the pupil never crosses its own track, the layer moves at the wind, the statistics are von Karman."""

import math

import numpy as np
import pytest
import scipy.ndimage

from aobook.atmosphere import von_karman_structure_function
from aobook.config import SystemConfig
from aobook.long_runs import LongRun, lattice_direction
from aobook.wfs import ShackHartmann

CONFIG = SystemConfig()


def test_the_lattice_direction_clears_the_footprint_or_there_is_none():
    q, p = lattice_direction(2048, 166.4, 20_000)
    norm = math.hypot(q, p)
    assert math.gcd(q, p) == 1 and 2048 / norm >= 166.4 and 2048 * norm - 166.4 > 20_000
    assert lattice_direction(2048, 166.4, 30_000) is None      # 12 passes of 77 m at most


def test_a_minute_at_25_m_s_never_shows_the_pupil_the_same_screen_twice():
    # 1,500 m of travel: brute force over the track, not the geometry's own formula
    run = LongRun(CONFIG, 1, 9000, 25.0, 37.0, seed=2)
    assert run.clearance_px() > 0 and run.n_screen == 4096
    centres = run.centres(0, run.n_frames)[0, ::5] % run.n_screen
    along = run.travel_px[0, ::5]
    gap = np.abs(centres[:, None, :] - centres[None, :, :])
    gap = np.minimum(gap, run.n_screen - gap)                      # distance on the torus
    distance = np.hypot(gap[..., 0], gap[..., 1])
    apart = np.abs(along[:, None] - along[None, :]) > run.footprint_px
    assert distance[apart].min() >= run.footprint_px


def test_a_run_too_long_for_any_screen_is_refused_by_name():
    with pytest.raises(ValueError, match="n_frames = 2000000"):
        LongRun(CONFIG, 1, 2_000_000, 25.0, 0.0)
    with pytest.raises(ValueError, match="wind_speed has shape"):
        LongRun(CONFIG, 2, 100, np.ones(3), 0.0)
    with pytest.raises(ValueError, match="wind_direction turns by up to 45 deg per frame"):
        LongRun(CONFIG, 1, 100, 15.0, np.where(np.arange(100) < 50, 0.0, 45.0)[None])


@pytest.mark.parametrize("direction", [0.0, 30.0, 200.0])
def test_the_layer_moves_along_the_wind_at_its_speed(direction):
    run = LongRun(CONFIG, 1, 40, 15.0, direction, seed=4)
    phase = run.phase(0, 40)[0]
    shift = 10 * 15.0 / CONFIG.frame_rate / CONFIG.pixel_scale                 # pixels in 10 frames
    dx, dy = shift * math.cos(math.radians(direction)), shift * math.sin(math.radians(direction))
    grid = np.arange(CONFIG.n_pupil)
    gy, gx = np.meshgrid(grid, grid, indexing="ij")
    inside = (gx - dx > 3) & (gx - dx < CONFIG.n_pupil - 4) & (gy - dy > 3) & (gy - dy < CONFIG.n_pupil - 4)
    for t in (0, 20):
        moved = scipy.ndimage.map_coordinates(phase[t], [gy - dy, gx - dx], order=3)
        error = np.std((moved - phase[t + 10])[inside]) / np.std(phase[t + 10][inside])
        assert error < 0.02              # frozen flow to the interpolation's accuracy


def test_a_drifting_wind_moves_the_layer_along_the_wind_of_each_frame():
    # 45 deg in 20 s, faster than winds turn: the grid's turn moves the pupil's edge 0.07 px in 5 frames
    direction = np.linspace(0.0, 45.0, 3000)[None]
    run = LongRun(CONFIG, 1, 3000, 12.0, direction, seed=5)
    phase = run.phase(2500, 2510)[0]
    shift = 5 * 12.0 / CONFIG.frame_rate / CONFIG.pixel_scale
    angle = math.radians(direction[0, 2502])
    grid = np.arange(CONFIG.n_pupil)
    gy, gx = np.meshgrid(grid, grid, indexing="ij")
    dx, dy = shift * math.cos(angle), shift * math.sin(angle)
    moved = scipy.ndimage.map_coordinates(phase[0], [gy - dy, gx - dx], order=3)
    inside = (gx - dx > 3) & (gx - dx < CONFIG.n_pupil - 4) & (gy - dy > 3) & (gy - dy < CONFIG.n_pupil - 4)
    assert np.std((moved - phase[5])[inside]) / np.std(phase[5][inside]) < 0.02


def test_the_structure_function_over_a_run_is_von_karman():
    # frames 1 s apart over two 40 s runs: 80 nearly independent pupils of 15 m of travel each
    run = LongRun(CONFIG, 2, 6000, 15.0, 20.0, seed=6)
    frames = np.concatenate([run.phase(t, t + 1) for t in range(0, 6000, 150)], axis=1)
    for r in (4, 16, 48):
        measured = 0.5 * (np.mean((frames[..., :, r:] - frames[..., :, :-r]) ** 2)
                          + np.mean((frames[..., r:, :] - frames[..., :-r, :]) ** 2))
        theory = von_karman_structure_function(r * CONFIG.pixel_scale, 0.16, 25.0)
        assert measured == pytest.approx(theory, rel=0.12)


def test_the_same_seed_gives_the_same_run():
    a, b = (LongRun(CONFIG, 2, 60, 15.0, 0.0, seed=9) for _ in range(2))
    wfs = ShackHartmann(CONFIG)
    np.testing.assert_array_equal(a.measure(wfs), b.measure(wfs))
    assert not np.array_equal(a.phase(0, 3), LongRun(CONFIG, 2, 60, 15.0, 0.0, seed=10).phase(0, 3))


def test_a_vibration_line_tilts_the_phase_by_its_angle_at_its_frequency():
    from aobook.long_runs import Vibration
    from aobook.wfs import IdealWFS

    line = Vibration(15.0, 10.0, direction_deg=30.0, wander_hz=0.3)
    still, shaking = (LongRun(CONFIG, 1, 600, 15.0, 0.0, seed=7, vibrations=v) for v in ((), (line,)))
    ideal = IdealWFS(CONFIG)
    difference = ideal.measure(shaking.phase(0, 600)) - ideal.measure(still.phase(0, 600))   # arcsec
    n = difference.shape[-1] // 2
    tilt = np.stack([difference[0, :, :n].mean(axis=1), difference[0, :, n:].mean(axis=1)], axis=-1)
    expected = shaking.vibration_angles[0] / (np.pi / 180 / 3600)
    np.testing.assert_allclose(tilt, expected, atol=0.01 * np.abs(expected).max())
    assert np.sqrt(np.mean(np.sum(expected ** 2, axis=-1))) == pytest.approx(0.010, rel=0.1)   # 10 mas RMS
    spectrum = np.abs(np.fft.rfft(tilt[:, 0])) ** 2
    assert np.fft.rfftfreq(600, 1 / CONFIG.frame_rate)[np.argmax(spectrum)] == pytest.approx(15.0, abs=1.0)
    with pytest.raises(ValueError, match="frequency_hz = 80"):
        LongRun(CONFIG, 1, 60, 15.0, 0.0, vibrations=(Vibration(80.0, 5.0),))
