"""A parametric frozen-flow predictor: the wind estimated from telemetry, the slope map shifted by it.

This is the predictor of Poyneer, Macintosh & Veran (2007) and Poyneer, van Dam & Veran
(2009), who estimate the wind of each layer from AO telemetry and predict by translating
the measured wavefront: two parameters (a velocity) instead of a learnt filter.

Model. Under frozen flow the phase moves with the wind ``v`` (m/s),
``phi_{t+1}(r) = phi_t(r - v dt)`` with ``dt = 1 / frame_rate``. A translation commutes
with the gradient and with the average over a subaperture, so both slope maps, x and y,
move the same way: on the subaperture grid (``d`` = subaperture diameter, positions in
units of ``d``)

``s_{t+k}(r) = s_t(r - k delta)``,   ``delta = v dt / d``   (subapertures per frame).

Estimate. The temporal cross-correlation of the slope maps at lag ``k`` frames, on the
integer offsets ``Delta`` of the grid,

``C_k(Delta) = < sum_{r in P(Delta)} [x_t(r) x_{t-k}(r - Delta) + y_t(r) y_{t-k}(r - Delta)] / |P(Delta)| >``,

(``x``, ``y`` the slope maps less their mean over the pupil, i.e. without the global
tip-tilt, which carries no displacement; ``P(Delta)`` the active subapertures ``r`` whose
``r - Delta`` is active too; ``< >`` the average over frames), equals the spatial
autocorrelation ``A(Delta - k delta)`` of the maps, so it peaks near ``Delta = k delta``.

Sub-subaperture refinement. A paraboloid through the peak's neighbours locks onto the
integer offsets (the correlation is not a paraboloid: on these maps it reads 0.33
subaperture as 0.21). Instead the shift ``u = k delta`` is the bilinear translation of
frame ``t - k`` that best predicts frame ``t``, the same interpolation the prediction
uses. With ``u = n + f`` (``n`` integer, ``f`` in [0, 1]^2), the four bilinear weights
``w(f) = ((1-f_x)(1-f_y), f_x(1-f_y), (1-f_x)f_y, f_x f_y)`` on the corners
``n + (0,0), (1,0), (0,1), (1,1)``, the expected squared error of that prediction is,
for stationary maps, up to a constant,

``J(f) = w^T G w - 2 c^T w``,   ``c_j = C_k(n + corner_j)``,   ``G_ij = A(corner_i - corner_j)``,

with ``A`` the lag-0 correlation (measured the same way, at the offsets 0, (1,0), (0,1),
(1,1), (1,-1)). ``J`` is quadratic in ``f_x`` at fixed ``f_y`` and the other way round,
so a few sweeps of exact line minimisation find its minimum in each of the four cells
that touch the integer peak of ``C_k``; the lowest gives ``u``, and

``v = u d frame_rate / k``,   ``wind_direction = atan2(v_y, v_x)``.

In one dimension this is ``f = [C_k(n+1) - C_k(n) + A(0) - A(1)] / [2 (A(0) - A(1))]``,
exact when ``A`` is linear or quadratic over a subaperture; for the slope maps of a
von Karman screen it reads the shift a few per cent low, most at small ``k``.

The measurement noise is white in time, so it adds nothing to ``C_k`` at ``k >= 1``; it
adds its variance to ``A(0)`` only, a ridge on ``G`` that pulls ``f`` slightly towards
the middle of the cell (negligible at magnitude 10: the noisy and the noise-free WFS give
the same winds within 2%).

Why a lag of several frames. The default 7x7 system (0.6 m subapertures, 150 Hz) sees
15 m/s as ``delta = 0.1 m / 0.6 m = 0.17`` subaperture per frame. At ``k = 1`` the peak
sits 0.17 subaperture from the centre of a correlation a few subapertures wide, and the
fit must find that offset from the slight asymmetry of ``C_1``: an error of
``e`` subaperture in the peak is an error ``e d frame_rate / k`` in the wind, 90 e m/s
at ``k = 1``. The error of the peak location hardly depends on ``k`` while the
displacement grows with it, so the relative error falls as ``1 / k``. The lag is bounded
by the grid: at ``k delta`` subapertures the overlap ``P(Delta)`` shrinks (the 7x7 pupil
has 36 active subapertures; a diagonal shift of two leaves 17 pairs, of three 10), and the peak
must stay inside the window of offsets. The default ``lag_frames = 6`` puts 15 m/s at
one subaperture (``6 x 0.17 = 1.0``), where the overlap is still large and the shift is
close to an integer, where the bilinear fit is exact (:meth:`FrozenFlowPredictor.tune`
chooses it on telemetry by prediction error instead, which may prefer a shorter lag).

Streaming. ``C_k`` is an exponentially weighted average with a forgetting time of
``tau`` frames, ``C <- (1 - 1/tau) C + c_t / tau``, one per sequence; the peak is read
again every frame, so the estimate follows a wind that drifts, with a memory of about
``tau`` frames (after a step in the wind the old correlation keeps a weight
``exp(-n / tau)`` after ``n`` frames). ``C_k`` and ``A`` are averaged with the same
weights from the same frames and the minimum of ``J`` does not depend on their common
scale, so no normalisation of the weights is needed at the start. Until
``k + 1`` frames have been read there is no pair and the wind is ``prior_wind``
(zero by default: persistence).

Prediction. The slopes ``L = latency_frames`` ahead are the current map shifted by
``L delta``: ``s_{t+L}(r) = s_t(r - L delta)``, bilinear between the four subapertures
around the source point ``r - L delta``. Where a corner of that cell is not an active
subaperture (outside the pupil or in the central obscuration) its weight goes to
``s_t(r)`` itself: the prediction blends the translation with persistence where the
turbulence that will arrive has not been measured yet.

Limits. One layer: several layers at different winds make several peaks, and this
estimator follows the strongest. Boiling (a correlation that decays with time) lowers
the peak but does not move it. Bilinear interpolation smooths the map a little and the
pupil edge is predicted by persistence, so the prediction error is not zero even with
a perfect wind and no noise. The peak is searched within ``max_shift - 1`` subapertures
of the centre (the fit needs its neighbours), so a wind above
``(max_shift - 1) d frame_rate / k`` is not seen.
"""

from __future__ import annotations

import numpy as np

from aobook.predictors.base import StreamingPredictor

__all__ = ["FrozenFlowPredictor", "subaperture_positions"]

#: Corners of a bilinear cell, (x, y) offsets from its lower-left subaperture.
_CORNERS = np.array([[0, 0], [1, 0], [0, 1], [1, 1]])

#: The 3 x 3 neighbourhood of a correlation peak, (x, y) offsets.
_NEIGHBOURS = np.array([[i, j] for j in (-1, 0, 1) for i in (-1, 0, 1)])

#: Lower-left corners of the four cells that touch a correlation peak, relative to it.
_CELL_ORIGINS = np.array([[-1, -1], [0, -1], [-1, 0], [0, 0]])

#: Offsets of the lag-0 correlation that the bilinear fit needs (the others follow by symmetry).
_LAG0_OFFSETS = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [1, -1]])

#: Sweeps of coordinate descent of the bilinear fit (converged to 1e-3 subaperture in 4).
_SWEEPS = 4


def subaperture_positions(config):
    """Grid positions (x, y) of the active subapertures of a system, in slope order.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The system.

    Returns
    -------
    numpy.ndarray of int, shape (n_subaps, 2)
        Column (x) and row (y) of each active subaperture on the ``n_subaps_across``
        grid, in the order of the x (and y) slopes of :class:`aobook.wfs.ShackHartmann`.
    """
    from aobook.wfs import subaperture_illumination     # here: the predictors import no simulator module

    active = subaperture_illumination(config) >= config.min_illumination
    index = np.flatnonzero(active.ravel())
    s = config.n_subaps_across
    return np.stack([index % s, index // s], axis=1)


def _line_minimum(g, c, w0, dw):
    """The x in [0, 1] that minimises ``J(w0 + x dw)``, ``J(w) = w^T G w - 2 c^T w``, batched over leading axes."""
    gdw = np.einsum("...ij,...j->...i", g, dw)
    alpha = np.sum(dw * gdw, -1)                                        # dw^T G dw
    beta = 2.0 * np.sum(dw * (np.einsum("...ij,...j->...i", g, w0) - c), -1)   # 2 dw^T (G w0 - c)
    inside = np.clip(-beta / (2.0 * np.where(alpha > 0, alpha, 1.0)), 0.0, 1.0)
    return np.where(alpha > 0, inside, (alpha + beta < 0).astype(float))


class FrozenFlowPredictor(StreamingPredictor):
    """Frozen-flow prediction: the wind from the lag-k cross-correlation of the slope maps, the map shifted by it.

    Build one from a system with :meth:`from_config`, or choose the lag and the forgetting
    time on telemetry with :meth:`tune`. Each sequence of a batch has its own
    correlation and wind estimate (:attr:`wind`).

    Parameters
    ----------
    positions : array_like of int, shape (n_subaps, 2)
        Grid column (x) and row (y) of each active subaperture, in slope order (the
        slopes are the ``n_subaps`` x slopes then the y slopes);
        :func:`subaperture_positions` gives them for a system.
    subap_diameter : float
        Subaperture diameter ``d`` in m (grid pitch).
    frame_rate : float
        Frame rate in Hz.
    latency_frames : int
        Prediction horizon L in frames.
    lag_frames : int
        Lag ``k`` of the cross-correlation, in frames (>= 1).
    forgetting_frames : float
        Forgetting time ``tau`` of the running correlation, in frames (>= 1).
    max_shift : int
        Half-width of the window of offsets, in subapertures (>= 1); winds up to
        ``(max_shift - 1) d frame_rate / lag_frames`` are found.
    prior_wind : (float, float)
        Wind speed (m/s) and direction (deg) used before the first estimate of a
        sequence (zero: persistence).
    metadata : dict, optional
        How the constants were chosen.

    Attributes
    ----------
    n_subaps : int
    n_slopes : int
        ``2 * n_subaps``.
    batch_size : int
        Sequences in the current batch (set by :meth:`reset`).
    """

    def __init__(self, positions, subap_diameter, frame_rate, latency_frames=1, lag_frames=6,
                 forgetting_frames=50.0, max_shift=3, prior_wind=(0.0, 0.0), metadata=None):
        positions = np.asarray(positions)
        if positions.ndim != 2 or positions.shape[1] != 2 or len(positions) < 1:
            raise ValueError(f"positions have shape {positions.shape}; expected (n_subaps >= 1, 2)")
        if not np.array_equal(positions, np.round(positions)) or positions.min() < 0:
            raise ValueError("positions must be non-negative integer grid coordinates (x, y)")
        positions = positions.astype(int)
        if len(np.unique(positions, axis=0)) != len(positions):
            raise ValueError("positions hold a subaperture twice")
        for name, value, low in (("latency_frames", latency_frames, 1), ("lag_frames", lag_frames, 1),
                                 ("max_shift", max_shift, 1)):
            if isinstance(value, bool) or int(value) != value or value < low:
                raise ValueError(f"{name} = {value!r} must be an integer >= {low}")
        if not forgetting_frames >= 1.0:
            raise ValueError(f"forgetting_frames = {forgetting_frames!r} must be >= 1 (frames)")
        if not (subap_diameter > 0 and frame_rate > 0):
            raise ValueError(f"subap_diameter = {subap_diameter!r} m and frame_rate = {frame_rate!r} Hz must be > 0")
        self.positions = positions
        self.n_subaps = len(positions)
        self.n_slopes = 2 * self.n_subaps
        self.subap_diameter, self.frame_rate = float(subap_diameter), float(frame_rate)
        self.latency_frames, self.lag_frames, self.max_shift = int(latency_frames), int(lag_frames), int(max_shift)
        self.forgetting_frames = float(forgetting_frames)
        speed, direction = (float(w) for w in prior_wind)
        self.prior_wind = (speed, direction)
        self._prior_velocity = speed * np.array([np.cos(np.deg2rad(direction)), np.sin(np.deg2rad(direction))])
        self.metadata = {"kind": "frozen flow, wind from the lag-k slope cross-correlation",
                         "latency_frames": self.latency_frames, "lag_frames": self.lag_frames,
                         "forgetting_frames": self.forgetting_frames, "max_shift": self.max_shift,
                         "subap_diameter": self.subap_diameter, "frame_rate": self.frame_rate,
                         "prior_wind": list(self.prior_wind), "n_subaps": self.n_subaps, **(metadata or {})}
        self._build_tables()
        self.reset(1)

    def _build_tables(self):
        """Look-up tables of the geometry: the grid's subaperture index and the pairs of every offset."""
        n = self.n_subaps
        width, height = self.positions.max(axis=0) + 1
        # index of the subaperture at grid cell (y + 1, x + 1); n (a zero slot) where none, with a border
        self._grid = np.full((height + 2, width + 2), n)
        self._grid[self.positions[:, 1] + 1, self.positions[:, 0] + 1] = np.arange(n)
        m = self.max_shift
        self.offsets = np.array([[i, j] for j in range(-m, m + 1) for i in range(-m, m + 1)])
        source = self.positions[None, :, :] - self.offsets[:, None, :]          # r - Delta, (n_off, n, 2)
        self._pairs = self._lookup(source)                                      # (n_off, n), n = no pair
        self._n_pairs = (self._pairs < n).sum(axis=1)
        # a peak candidate needs its 3 x 3 neighbours inside the window, each with pairs
        index = {tuple(o): i for i, o in enumerate(self.offsets)}
        inner = [i for i, o in enumerate(self.offsets) if np.all(np.abs(o) <= m - 1)
                 and all(self._n_pairs[index[tuple(o + u)]] > 0 for u in _NEIGHBOURS)]
        if not inner:
            raise ValueError("the geometry has no offset whose 3 x 3 neighbours all pair subapertures: "
                             "it needs at least 2 x 2 adjacent subapertures and max_shift >= 1")
        self._candidates = np.array(inner, dtype=int)
        # the offsets at the corners of the four cells around each candidate, (n_candidates, 4 cells, 4 corners)
        self._cell_corners = np.array([[[index[tuple(self.offsets[i] + origin + corner)] for corner in _CORNERS]
                                        for origin in _CELL_ORIGINS] for i in inner])
        # G_cc' = A(c - c') of the corners of a cell, from the lag-0 correlation at _LAG0_OFFSETS (A(-u) = A(u))
        lag0 = {tuple(u): j for j, u in enumerate(_LAG0_OFFSETS)}
        canonical = [[tuple(d) if tuple(d) in lag0 else tuple(-d) for d in a - _CORNERS] for a in _CORNERS]
        self._gram_index = np.array([[lag0[d] for d in row] for row in canonical])
        self._lag0 = np.array([index[tuple(u)] for u in _LAG0_OFFSETS])

    def _lookup(self, cells):
        """Subaperture index of integer grid cells (..., 2) as (x, y); ``n_subaps`` where there is none."""
        height, width = self._grid.shape
        x = np.clip(cells[..., 0] + 1, 0, width - 1)
        y = np.clip(cells[..., 1] + 1, 0, height - 1)
        return self._grid[y, x]

    @classmethod
    def from_config(cls, config, **kwargs):
        """A predictor on the active subapertures of a system.

        Parameters
        ----------
        config : aobook.config.SystemConfig
            Gives the grid (:func:`subaperture_positions`), ``subap_diameter`` (m) and
            ``frame_rate`` (Hz).
        **kwargs
            The other constructor arguments (``latency_frames``, ``lag_frames``, ...).
        """
        return cls(subaperture_positions(config), config.subap_diameter, config.frame_rate, **kwargs)

    @classmethod
    def tune(cls, slopes, config, latency_frames=1, lags=(2, 4, 6, 8), forgetting=(20.0, 50.0, 100.0),
             first_frame=None, **kwargs):
        """Choose the lag and the forgetting time by prediction error on telemetry, as an operator would.

        Every pair runs over ``slopes`` and is scored by the MSE of its predictions
        against the measured slopes ``latency_frames`` later, from ``first_frame`` on. The
        measurement noise of the target is independent of a prediction made before it,
        so it adds the same variance to every candidate and leaves the ranking that of
        the error against the true slopes.

        Parameters
        ----------
        slopes : array, shape (n_sequences, n_frames, n_slopes)
            Telemetry in arcsec, apart from any test set.
        config : aobook.config.SystemConfig
            The system (:meth:`from_config`).
        latency_frames : int
            Horizon L.
        lags : sequence of int
            Candidate lags ``k`` (frames).
        forgetting : sequence of float
            Candidate forgetting times ``tau`` (frames).
        first_frame : int, optional
            First predicted frame scored (default: ``max(lags) + latency_frames + 1``,
            so that every candidate has had a pair).
        **kwargs
            Other constructor arguments, fixed (``max_shift``, ``prior_wind``).

        Returns
        -------
        FrozenFlowPredictor
            Its ``metadata["selection"]`` lists every candidate's MSE (arcsec^2).
        """
        slopes = np.asarray(slopes, dtype=np.float64)
        first = max(lags) + latency_frames + 1 if first_frame is None else int(first_frame)
        if slopes.ndim != 3 or slopes.shape[1] <= first:
            raise ValueError(f"slopes have shape {slopes.shape}; expected (n_sequences, n_frames > {first}, "
                             f"n_slopes)")
        table = []
        for k in lags:
            for tau in forgetting:
                model = cls.from_config(config, latency_frames=latency_frames, lag_frames=k,
                                        forgetting_frames=tau, **kwargs)
                model.reset(len(slopes))
                predicted = np.stack([model.step(slopes[:, t]) for t in range(slopes.shape[1] - latency_frames)],
                                     axis=1)
                error = predicted[:, first - latency_frames:] - slopes[:, first:]
                table.append({"lag_frames": int(k), "forgetting_frames": float(tau), "mse": float(np.mean(error ** 2))})
        best = min(table, key=lambda row: row["mse"])
        return cls.from_config(config, latency_frames=latency_frames, lag_frames=best["lag_frames"],
                               forgetting_frames=best["forgetting_frames"],
                               metadata={"selection": table, "tuning_sequences": int(slopes.shape[0]),
                                         "tuning_frames": int(slopes.shape[1]), "first_scored_frame": first},
                               **kwargs)

    @property
    def wind(self):
        """Current wind estimate of every sequence, (batch_size, 2) velocity (v_x, v_y) in m/s."""
        return self._velocity.copy()

    @property
    def wind_speed(self):
        """Current wind speed of every sequence, (batch_size,) in m/s."""
        return np.hypot(self._velocity[:, 0], self._velocity[:, 1])

    @property
    def wind_direction(self):
        """Current wind direction of every sequence, (batch_size,) in deg in [0, 360)."""
        return np.rad2deg(np.arctan2(self._velocity[:, 1], self._velocity[:, 0])) % 360.0

    def reset(self, batch_size=1):
        """Restart the correlation and the wind (``prior_wind``) for ``batch_size`` new sequences."""
        b = self._start_batch(batch_size)
        self._correlation = np.zeros((b, len(self.offsets)))
        self._autocorrelation = np.zeros((b, len(_LAG0_OFFSETS)))
        self._past = np.zeros((self.lag_frames, b, self.n_slopes))    # ring buffer of the last k frames
        self._velocity = np.tile(self._prior_velocity, (b, 1))
        self._t = 0

    def _estimate(self):
        """Each sequence's wind (m/s): the bilinear shift of frame t - k that best predicts frame t.

        Around the integer peak of ``C_k``, each of the four cells minimises
        ``J(f) = w(f)^T G w(f) - 2 c^T w(f)`` over the fractions ``f`` in [0, 1]^2 by
        coordinate descent (``J`` is quadratic in ``f_x`` at fixed ``f_y`` and the other way
        round); the cell with the lowest ``J`` gives the shift.
        """
        rows = np.arange(self.batch_size)
        best = np.argmax(self._correlation[:, self._candidates], axis=1)
        c = self._correlation[rows[:, None, None], self._cell_corners[best]]            # (b, 4 cells, 4)
        g = self._autocorrelation[:, self._gram_index][:, None]                          # (b, 1, 4, 4)
        fx = np.full(c.shape[:2], 0.5)
        fy = np.full(c.shape[:2], 0.5)
        for _ in range(_SWEEPS):
            # w = w0 + f dw along f_x (f_y fixed), then along f_y (f_x fixed); corners 00, 10, 01, 11
            w0 = np.stack([1 - fy, 0 * fy, fy, 0 * fy], -1)
            fx = _line_minimum(g, c, w0, np.stack([fy - 1, 1 - fy, -fy, fy], -1))
            w0 = np.stack([1 - fx, fx, 0 * fx, 0 * fx], -1)
            fy = _line_minimum(g, c, w0, np.stack([fx - 1, -fx, 1 - fx, fx], -1))
        w = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], -1)
        cost = np.einsum("bci,bcij,bcj->bc", w, np.broadcast_to(g, w.shape + (4,)), w) - 2 * np.sum(c * w, -1)
        cell = np.argmin(cost, axis=1)
        shift = (self.offsets[self._candidates[best]] + _CELL_ORIGINS[cell]
                 + np.stack([fx[rows, cell], fy[rows, cell]], -1))               # subapertures in lag_frames frames
        return shift * self.subap_diameter * self.frame_rate / self.lag_frames

    def _shift(self, frame, displacement):
        """The slope maps moved by ``displacement`` (batch, 2) subapertures: bilinear, persistence at the edge."""
        n = self.n_subaps
        source = self.positions[None] - displacement[:, None, :]        # r - L delta, (b, n, 2)
        cell = np.floor(source)
        fx, fy = (source - cell)[..., 0], (source - cell)[..., 1]
        weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], -1)   # (b, n, 4)
        corners = self._lookup(cell.astype(int)[:, :, None, :] + _CORNERS)                   # (b, n, 4)
        weights = np.where(corners < n, weights, 0.0)
        rows = np.arange(self.batch_size)[:, None, None]
        out = np.empty_like(frame)
        for axis in (0, 1):                                            # the x slopes, then the y slopes
            maps = np.concatenate([frame[:, axis * n:(axis + 1) * n], np.zeros((self.batch_size, 1))], axis=1)
            own = maps[:, :n]
            out[:, axis * n:(axis + 1) * n] = (np.sum(weights * maps[rows, corners], axis=-1)
                                               + (1.0 - weights.sum(axis=-1)) * own)
        return out

    def _padded(self, frame):
        """The x and the y map less their mean over the pupil, each followed by a zero slot: (batch, 2 n_subaps + 2)."""
        n, zero = self.n_subaps, np.zeros((self.batch_size, 1))
        x, y = frame[:, :n], frame[:, n:]
        return np.concatenate([x - x.mean(1, keepdims=True), zero, y - y.mean(1, keepdims=True), zero], axis=1)

    def _correlate(self, now, then, offsets):
        """``sum_r [x_t(r) x'(r - Delta) + y_t(r) y'(r - Delta)] / |P(Delta)|`` at the given offsets (indices)."""
        n, pairs = self.n_subaps, self._pairs[offsets]
        products = now[:, None, :n] * then[:, pairs] + now[:, None, n + 1:-1] * then[:, pairs + n + 1]
        return products.sum(-1) / np.maximum(self._n_pairs[offsets], 1)

    def step(self, slopes):
        """Read frame t, update the wind, and predict frame ``t + latency_frames`` (arcsec)."""
        frame, squeeze = self._frame(slopes, dtype=np.float64)
        k = self.lag_frames
        if self._t >= k:
            now, then = self._padded(frame), self._padded(self._past[self._t % k])      # frames t and t - k
            c = self._correlate(now, then, slice(None))                                 # C_k at every offset
            a = self._correlate(now, now, self._lag0)                                   # A at lag 0, same weights
            self._correlation += (c - self._correlation) / self.forgetting_frames
            self._autocorrelation += (a - self._autocorrelation) / self.forgetting_frames
            self._velocity = self._estimate()
        self._past[self._t % k] = frame
        self._t += 1
        displacement = self._velocity * self.latency_frames / (self.frame_rate * self.subap_diameter)
        out = self._shift(frame, displacement)
        return out[0] if squeeze else out

    def get_state(self):
        """A copy of the correlations, the last ``lag_frames`` frames, the wind and the frame counter."""
        return {"correlation": self._correlation.copy(), "autocorrelation": self._autocorrelation.copy(),
                "past": self._past.copy(), "velocity": self._velocity.copy(), "t": self._t}

    def set_state(self, state):
        """Restore a state from :meth:`get_state` (same batch size)."""
        if state["correlation"].shape != self._correlation.shape:
            raise ValueError(f"state has correlation shape {state['correlation'].shape}; expected "
                             f"{self._correlation.shape}")
        self._correlation, self._autocorrelation = state["correlation"].copy(), state["autocorrelation"].copy()
        self._past, self._velocity, self._t = state["past"].copy(), state["velocity"].copy(), int(state["t"])

    def flop_per_frame(self):
        """FLOP of one step of one sequence, 2 per multiply-accumulate.

        The tip-tilt removal of frames t and t - k (``2 x 4 n_subaps``); ``C_k`` and ``A``,
        2 multiply-accumulates per pair of subapertures (``4 |P|`` per offset) and a
        division and a running average per offset (4); the peak search (1 per
        candidate); the bilinear fit, per cell (4) and sweep (``_SWEEPS``) two line
        minimisations of about 100 (``G w0`` and ``G dw``, 32 each, the dot products, the
        line's minimum), then its cost (60) per cell and the velocity (12); the
        displacement (4); and per subaperture the source cell and fractions (6), the four
        bilinear weights and their mask (12), and per map (x, y) the four corners, the
        persistence weight and term (14).
        """
        lag0_pairs = int(self._n_pairs[self._lag0].sum())
        correlation = 8 * self.n_subaps + 4 * (int(self._n_pairs.sum()) + lag0_pairs) + 4 * (len(self.offsets)
                                                                                             + len(self._lag0))
        estimate = len(self._candidates) + 4 * (_SWEEPS * 2 * 100 + 60) + 12
        shift = 4 + self.n_subaps * (6 + 12 + 2 * 14)
        return correlation + estimate + shift
