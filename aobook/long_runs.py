"""Long continuous runs: minutes of one layer's frozen flow that never sees the same screen twice.

A telescope's telemetry is one unbroken run, not sequences of 100 frames. Sixty seconds at
150 Hz and 15 m/s carry the turbulence 900 m past the pupil, far more than any square
screen that fits in memory, and a periodic screen that the pupil crosses twice along the
same line hands a predictor fitted on the first minute the very phase it is later tested
on. :class:`LongRun` avoids both.

Geometry. The layer is a :class:`~aobook.atmosphere.PeriodicScreens` screen of side ``n``
pixels. In the screen's frame the pupil travels along the lattice direction ``(q, p)``
(coprime integers): on the torus that line closes only after ``n |(q, p)|`` pixels, and its
passes lie ``n / |(q, p)|`` pixels apart. The pupil's footprint, the disc around its
square grid, is ``F = n_pupil sqrt(2)`` pixels across (plus the interpolation taps), so
no screen pixel is seen twice if ``n / |(q, p)| >= F`` and the run is shorter than
``n |(q, p)| - F``: :meth:`LongRun.clearance_px` is the margin, and a run without one is
refused. The wind's own direction is then put in by rotating the pupil's grid in the
screen: the phase at pupil point ``x`` (pixels from its centre) at frame t is

``phi(x, t) = S(R(beta_t) x + c_0 - s_t u)``,   ``beta_t = theta_path - theta_t``,

with ``u`` the unit vector of ``(q, p)``, ``theta_path`` its angle, ``s_t`` the distance
travelled (the running sum of ``v / f`` in pixels) and ``theta_t`` the wind direction. The
layer then moves along ``R(-beta_t) u = (cos theta_t, sin theta_t)`` at speed ``v_t``, as
frozen flow at the given wind. A wind whose direction drifts turns the grid with it, by
``d theta`` per frame: the pupil's edge moves ``(D / 2) d theta`` against ``v / f`` of
translation (about 1e-3 of it for 20 deg a minute), which leaves the flow frozen to that
accuracy; a turn faster than :data:`MAX_TURN_FRACTION` of the motion per frame is refused.
A step in the wind's speed is exact; a step in its direction cannot be had this way (nor on
any periodic screen shorter than the travel, where a track that turns crosses its earlier
passes).

Telescopes shake: :class:`Vibration` lines add a tip-tilt that oscillates at a frequency
wandering slowly about its centre (an Ornstein-Uhlenbeck process), as reported on CANARY
and SPHERE, to every frame of a run.

Each frame's phase is sampled as an axis-aligned window about the pupil's centre
(:meth:`~aobook.atmosphere.PeriodicScreens.sample`) and interpolated on the rotated grid
by a cubic spline, chunk by chunk, so that a run's phase never has to be held whole: the
slopes are measured in one pass (:meth:`LongRun.measure`) and the loops scored on the
phase made again from the same seed (:meth:`LongRun.score`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.ndimage
import torch
from tqdm import tqdm

from aobook.atmosphere import PeriodicScreens
from aobook.config import ARCSEC, check_positive

__all__ = ["LongRun", "Vibration", "lattice_direction", "line_wfe_nm", "tilt_phase", "vibration_angles"]

#: Screen sides tried, smallest first (pixels): 2048 is 77 m at the book's pupil sampling.
SCREEN_SIDES = (2048, 4096, 8192)

#: Pixels added to the footprint for the interpolation taps (quintic screen spline, cubic rotation).
TAP_MARGIN = 8

#: Frames of phase made at once per run.
CHUNK_FRAMES = 200

#: The largest turn of the wind per frame a run accepts, as the distance the pupil's edge
#: turns over the layer's own motion in that frame.
MAX_TURN_FRACTION = 0.05


#: Wavelength of the phase (m): the screens are in rad at 500 nm.
PHASE_WAVELENGTH = 500e-9


@dataclass(frozen=True)
class Vibration:
    """A tip-tilt vibration line of the telescope.

    The angle on sky along ``direction_deg`` is ``sqrt(2) rms_mas sin(2 pi int f dt + phi_0)``,
    its frequency ``f`` an Ornstein-Uhlenbeck process about ``frequency_hz`` with standard
    deviation ``wander_hz`` and correlation time ``wander_time_s``; ``phi_0`` is random.

    Parameters
    ----------
    frequency_hz : float
        Centre frequency (Hz), below the Nyquist frequency of the loop.
    rms_mas : float
        RMS angle on sky (mas).
    direction_deg : float
        Axis of the oscillation on sky (deg from x).
    wander_hz, wander_time_s : float
        Standard deviation (Hz) and correlation time (s) of the frequency's wander.
    """

    frequency_hz: float
    rms_mas: float
    direction_deg: float = 0.0
    wander_hz: float = 0.5
    wander_time_s: float = 2.0

    def angles(self, n_runs, n_frames, frame_rate, rng):
        """Angle on sky along x and y of every frame (rad, (n_runs, n_frames, 2))."""
        if not 0 < self.frequency_hz < frame_rate / 2:
            raise ValueError(f"frequency_hz = {self.frequency_hz!r} must be in (0, {frame_rate / 2:g}) Hz, "
                             f"below the Nyquist frequency at {frame_rate:g} Hz")
        check_positive("rms_mas", self.rms_mas, "mas")
        dt = 1.0 / frame_rate
        decay = math.exp(-dt / self.wander_time_s)
        wander = np.empty((n_runs, n_frames))
        wander[:, 0] = self.wander_hz * rng.standard_normal(n_runs)
        kicks = self.wander_hz * math.sqrt(1 - decay ** 2) * rng.standard_normal((n_runs, n_frames))
        for t in range(1, n_frames):
            wander[:, t] = decay * wander[:, t - 1] + kicks[:, t]
        frequency = np.maximum(self.frequency_hz + wander, 0.0)
        phase = rng.uniform(0, 2 * np.pi, (n_runs, 1)) + 2 * np.pi * np.cumsum(frequency, axis=1) * dt
        angle = math.sqrt(2) * self.rms_mas * 1e-3 * ARCSEC * np.sin(phase)
        axis = np.array([math.cos(math.radians(self.direction_deg)), math.sin(math.radians(self.direction_deg))])
        return angle[..., None] * axis


def vibration_angles(vibrations, n_runs, n_frames, frame_rate, rng):
    """Tip-tilt on sky of every frame from vibration lines (rad, (n_runs, n_frames, 2)); zero without any.

    Parameters
    ----------
    vibrations : sequence of Vibration
    n_runs, n_frames : int
    frame_rate : float
        Hz.
    rng : numpy.random.Generator
        Draws every line's phase and frequency wander, line after line.
    """
    return sum((line.angles(n_runs, n_frames, frame_rate, rng) for line in vibrations),
               np.zeros((n_runs, n_frames, 2)))


def tilt_phase(angles, config):
    """The phase of tip-tilt angles on sky over the pupil grid.

    A tilt theta is the optical path ``theta . x`` across the pupil.

    Parameters
    ----------
    angles : numpy.ndarray, shape (..., 2)
        Angle on sky along x and y (rad).
    config : aobook.config.SystemConfig
        The pupil grid (axis -2 is y, axis -1 is x).

    Returns
    -------
    numpy.ndarray, shape (..., n_pupil, n_pupil), float32
        Phase in rad at 500 nm.
    """
    metres = (np.arange(config.n_pupil) - (config.n_pupil - 1) / 2) * config.pixel_scale
    tilt = np.asarray(angles, dtype=float) * (2 * np.pi / PHASE_WAVELENGTH)
    return (tilt[..., 0, None, None] * metres[None, :] + tilt[..., 1, None, None] * metres[:, None]).astype(np.float32)


def line_wfe_nm(line, system):
    """RMS WFE (nm) of a vibration line's RMS tilt, uncorrected, as the system scores a residual.

    Parameters
    ----------
    line : Vibration
    system : aobook.loop.OpenLoopAO
        Its :meth:`~aobook.loop.OpenLoopAO.wfe` (pupil and piston removal) scores the tilt.
    """
    axis = np.array([math.cos(math.radians(line.direction_deg)), math.sin(math.radians(line.direction_deg))])
    plane = tilt_phase(axis * line.rms_mas * 1e-3 * ARCSEC, system.config)
    return float(system.wfe(plane[None, None], np.zeros((1, 1, system.wfs.n_slopes)))[0, 0])


def lattice_direction(n_screen, footprint_px, length_px):
    """The shortest coprime lattice direction whose line on the torus clears the footprint for the run.

    Parameters
    ----------
    n_screen : int
        Side of the periodic screen (pixels).
    footprint_px : float
        Diameter of what one frame reads from the screen (pixels).
    length_px : float
        Distance the run travels (pixels).

    Returns
    -------
    (q, p) : tuple of int, or None
        With ``n / |(q, p)| >= footprint_px`` and ``n |(q, p)| - footprint_px > length_px``;
        None when no direction does both.
    """
    best = None
    limit = int(n_screen / footprint_px)
    for q in range(0, limit + 1):
        for p in range(0, limit + 1):
            norm = math.hypot(q, p)
            if norm == 0 or math.gcd(q, p) != 1 or n_screen / norm < footprint_px:
                continue
            if n_screen * norm - footprint_px > length_px and (best is None or norm < math.hypot(*best)):
                best = (q, p)
    return best


class LongRun:
    """One frozen-flow layer over long continuous runs, batched over independent runs.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The system: pupil grid (``n_pupil``, ``pixel_scale``), ``frame_rate`` and WFS.
    n_runs : int
        Independent runs (each its own screen).
    n_frames : int
        Frames per run.
    wind_speed, wind_direction : array_like
        m/s and deg; a scalar, one value per run ``(n_runs,)``, or per run and frame
        ``(n_runs, n_frames)``, or one schedule for every run ``(1, n_frames)``. The
        value at frame t moves the layer from t to t + 1.
    r0, L0 : float
        Fried parameter (m at 500 nm) and outer scale (m).
    seed : int
        Seed of the screens, their starting points, the WFS noise and the vibrations.
    vibrations : sequence of Vibration
        Tip-tilt lines added to every frame (none by default).

    Attributes
    ----------
    n_screen : int
        Side of the screens (pixels), the smallest of :data:`SCREEN_SIDES` that holds the run.
    direction : (int, int)
        The lattice direction ``(q, p)`` the pupil travels along in the screen.
    travel_px : numpy.ndarray, shape (n_runs, n_frames)
        ``s_t``, the distance travelled before frame t (pixels).
    """

    def __init__(self, config, n_runs, n_frames, wind_speed, wind_direction, r0=0.16, L0=25.0, seed=0,
                 vibrations=()):
        for name, value in (("n_runs", n_runs), ("n_frames", n_frames)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} = {value!r} must be an integer >= 1")
        check_positive("r0", r0, "m")
        check_positive("L0", L0, "m")
        self.config, self.n_runs, self.n_frames = config, int(n_runs), int(n_frames)
        self.r0, self.L0, self.seed = float(r0), float(L0), int(seed)
        self.wind_speed = self._per_frame(wind_speed, "wind_speed")
        self.wind_direction = self._per_frame(wind_direction, "wind_direction")
        if np.any(self.wind_speed < 0) or not np.all(np.isfinite(self.wind_speed)):
            raise ValueError("wind_speed must be finite and >= 0 m/s")
        step = self.wind_speed / config.frame_rate / config.pixel_scale
        if step.max() > config.n_pix_subap:
            raise ValueError(f"wind_speed up to {self.wind_speed.max():.3g} m/s moves the screen more than one "
                             f"subaperture per frame at {config.frame_rate:g} Hz")
        self.travel_px = np.concatenate([np.zeros((self.n_runs, 1)), np.cumsum(step, axis=1)[:, :-1]], axis=1)
        # a turn of the wind turns the pupil's grid on the screen: frozen flow only while the grid's edge
        # moves much less than the layer does from one frame to the next
        turn = np.abs((np.diff(self.wind_direction, axis=1) + 180.0) % 360.0 - 180.0)
        edge = np.deg2rad(turn) * config.n_pupil / 2
        if turn.size and np.any(edge > MAX_TURN_FRACTION * np.maximum(step[:, 1:], 1e-9) + 1e-12):
            raise ValueError(f"wind_direction turns by up to {turn.max():.3g} deg per frame: the pupil's grid would "
                             f"turn its edge by more than {MAX_TURN_FRACTION:.0%} of the layer's motion per frame; "
                             "a long run follows turns slower than that (a step in direction is not frozen flow "
                             "on a periodic screen without the pupil crossing its own track)")
        n_pupil = config.n_pupil
        self.window = int(math.ceil(n_pupil * math.sqrt(2))) + 4          # holds the rotated grid and its taps
        self.footprint_px = n_pupil * math.sqrt(2) + TAP_MARGIN
        length = float(self.travel_px[:, -1].max())
        for side in SCREEN_SIDES:
            direction = lattice_direction(side, self.footprint_px, length)
            if direction is not None:
                break
        else:
            raise ValueError(f"n_frames = {n_frames} at up to {self.wind_speed.max():.3g} m/s travels "
                             f"{length * config.pixel_scale:,.0f} m, more than a {SCREEN_SIDES[-1]}-pixel screen "
                             f"holds without the pupil crossing its own track; run fewer frames")
        self.n_screen, self.direction = side, direction
        norm = math.hypot(*direction)
        self.unit = np.array(direction, dtype=float) / norm
        self.path_angle = math.degrees(math.atan2(direction[1], direction[0]))
        rng = np.random.default_rng(self.seed)
        self._screen_seed = int(rng.integers(2**62))
        self._noise_seed = int(rng.integers(2**62))
        self.start = rng.uniform(0, side, size=(self.n_runs, 2))
        self._screens = None
        self.vibrations = tuple(vibrations)
        vibration_rng = np.random.default_rng(int(rng.integers(2**62)))
        #: Tip-tilt of the vibrations on sky, (n_runs, n_frames, 2) in rad; zero without them.
        self.vibration_angles = vibration_angles(self.vibrations, self.n_runs, self.n_frames, config.frame_rate,
                                                 vibration_rng)

    def _per_frame(self, value, name):
        value = np.asarray(value, dtype=float)
        shapes = {(), (self.n_runs,), (1, self.n_frames), (self.n_runs, self.n_frames)}
        if value.shape not in shapes:
            raise ValueError(f"{name} has shape {value.shape}; expected a scalar, ({self.n_runs},), "
                             f"(1, {self.n_frames}) or ({self.n_runs}, {self.n_frames})")
        if value.ndim == 1:
            value = value[:, None]
        out = np.broadcast_to(value, (self.n_runs, self.n_frames)).astype(float)
        if not np.all(np.isfinite(out)):
            raise ValueError(f"{name} must be finite")
        return out

    @property
    def duration_s(self):
        """Length of each run in seconds."""
        return self.n_frames / self.config.frame_rate

    def clearance_px(self):
        """How far (pixels) the nearest other pass of the track stays from the footprint, >= 0.

        The smaller of the passes' spacing less the footprint and the track left before
        it closes on itself.
        """
        n, norm = self.n_screen, math.hypot(*self.direction)
        return min(n / norm - self.footprint_px,
                   n * norm - self.footprint_px - float(self.travel_px[:, -1].max()))

    def centres(self, start, stop):
        """Screen position of the pupil's centre (pixels, (n_runs, stop - start, 2)), unwrapped."""
        s = self.travel_px[:, start:stop, None]
        return self.start[:, None, :] - s * self.unit[None, None, :]

    @property
    def screens(self):
        """The runs' screens, made when first needed."""
        if self._screens is None:
            self._screens = PeriodicScreens(self.n_runs, self.n_screen, self.config.pixel_scale, self.r0, self.L0,
                                            np.random.default_rng(self._screen_seed))
        return self._screens

    def phase(self, start, stop):
        """Phase over the pupil grid of frames ``start`` to ``stop`` of every run.

        Returns
        -------
        numpy.ndarray, shape (n_runs, stop - start, n_pupil, n_pupil), float32
            Phase in rad at 500 nm; axis 2 is y, axis 3 is x.
        """
        if not 0 <= start < stop <= self.n_frames:
            raise ValueError(f"frames {start} to {stop} outside 0 to {self.n_frames}")
        m, n_pupil = self.window, self.config.n_pupil
        centre = self.centres(start, stop).reshape(-1, 2)
        half = (m - 1) / 2
        index = np.repeat(np.arange(self.n_runs), stop - start)
        windows = self.screens.sample(index, centre[:, 0] - half, centre[:, 1] - half, m)
        grid = np.arange(n_pupil) - (n_pupil - 1) / 2
        gy, gx = np.meshgrid(grid, grid, indexing="ij")
        beta = np.deg2rad(self.path_angle - self.wind_direction[:, start:stop].ravel())
        out = np.empty((len(windows), n_pupil, n_pupil), np.float32)
        for k, (window, angle) in enumerate(zip(windows, beta)):
            cos, sin = math.cos(angle), math.sin(angle)
            coords = np.stack([sin * gx + cos * gy + half, cos * gx - sin * gy + half])
            out[k] = scipy.ndimage.map_coordinates(window, coords, order=3, mode="nearest")
        out = out.reshape(self.n_runs, stop - start, n_pupil, n_pupil)
        if self.vibrations:
            out += tilt_phase(self.vibration_angles[:, start:stop], self.config)
        return out

    def _chunks(self):
        return [(lo, min(lo + CHUNK_FRAMES, self.n_frames)) for lo in range(0, self.n_frames, CHUNK_FRAMES)]

    def measure(self, wfs, progress=False):
        """The measured slopes of every frame of every run (arcsec, (n_runs, n_frames, n_slopes)).

        Parameters
        ----------
        wfs : aobook.wfs.ShackHartmann
            The sensor (its configuration must be this run's).
        progress : bool
            Show a bar over the frames.
        """
        generator = torch.Generator(device=wfs.device).manual_seed(self._noise_seed)
        slopes = np.empty((self.n_runs, self.n_frames, wfs.n_slopes), np.float32)
        for lo, hi in tqdm(self._chunks(), desc="long run", unit="chunk", disable=not progress):
            slopes[:, lo:hi] = wfs.measure(self.phase(lo, hi), generator=generator)
        return slopes

    def score(self, system, applied, progress=False):
        """RMS WFE (nm) of each loop on every frame, from the phase made again chunk by chunk.

        Parameters
        ----------
        system : aobook.loop.OpenLoopAO
            The system (DM and control matrix).
        applied : dict of str to array, shape (n_runs, n_frames, n_slopes)
            The slopes each loop applies at each frame (arcsec); NaN gives NaN.
        progress : bool
            Show a bar over the frames.

        Returns
        -------
        dict of str to numpy.ndarray, shape (n_runs, n_frames)
        """
        for name, value in applied.items():
            if np.shape(value)[:2] != (self.n_runs, self.n_frames):
                raise ValueError(f"applied[{name!r}] has shape {np.shape(value)}; expected "
                                 f"({self.n_runs}, {self.n_frames}, n_slopes)")
        out = {name: np.empty((self.n_runs, self.n_frames)) for name in applied}
        for lo, hi in tqdm(self._chunks(), desc="scoring", unit="chunk", disable=not progress):
            wfe = system.wfe(self.phase(lo, hi), {name: value[:, lo:hi] for name, value in applied.items()})
            for name, value in wfe.items():
                out[name][:, lo:hi] = value
        return out
