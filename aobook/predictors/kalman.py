"""A modal Kalman predictor: one AR(2) model per Karhunen-Loeve mode of the slopes.

This is the open-loop prediction half of the LQG controllers validated on sky (Le Roux
et al. 2004; Kulcsar et al. 2006; Sivo et al. 2014 on CANARY): a linear state-space
model of the turbulence per mode, identified from telemetry, and the Kalman filter that
estimates the state from noisy measurements and propagates it ``L`` frames ahead.

Model. With ``B`` the ``n_modes`` leading eigenvectors of the slopes' covariance (the
KL modes of the telemetry, orthonormal columns) and ``m`` the slopes' mean, the modal
coefficients are ``y_t = B^T (s_t - m) = a_t + n_t``. Each mode's turbulent part follows

``a_{t+1} = phi_1 a_t + phi_2 a_{t-1} + w_t``,   ``Var w_t = q``,

and its measurement noise ``n_t`` is white with variance ``r = (B^T N B)_ii``, where
``N`` is the slope-noise covariance of the sensor model
(:func:`aobook.wfs.slope_noise_covariance`). The state is ``x_t = (a_t, a_{t-1})``.

Identification (Yule-Walker, corrected for noise). The autocovariances of the measured
coefficients at lags 0, 1, 2 are ``c_0 = g_0 + r``, ``c_1 = g_1``, ``c_2 = g_2`` (white
noise only adds to lag 0), so the turbulence's are known once ``r`` is, and

``[g_0 g_1; g_1 g_0] [phi_1 phi_2]^T = [g_1 g_2]^T``,   ``q = g_0 - phi_1 g_1 - phi_2 g_2``.

Filter. The filter starts from the stationary prior (covariance ``[g_0 g_1; g_1 g_0]``,
mean zero) and runs the exact, time-varying Kalman recursion; the gains are the same for
every sequence of a batch, so they cost nothing per sequence. The prediction is
``a_{t+L|t} = e_1^T A^L x_{t|t}`` and the slopes ``m + B a_{t+L|t}``.

What it cannot do: a frozen-flow translation couples the modes (a shift mixes them), and
one AR(2) per mode sees only each mode's own temporal correlation, so it predicts the
translation only as far as that correlation reaches. It filters noise optimally under
its model; the ``linear-predictors`` comparison shows what the coupling is worth.
"""

from __future__ import annotations

import numpy as np

from aobook.predictors.base import StreamingPredictor

__all__ = ["KalmanPredictor", "ar2_from_autocovariance", "kalman_gains"]


def ar2_from_autocovariance(g0, g1, g2):
    """AR(2) coefficients and driving variance from a stationary process's autocovariances.

    Parameters
    ----------
    g0, g1, g2 : array_like
        Autocovariances at lags 0, 1, 2 (any units squared), one value per mode.

    Returns
    -------
    phi1, phi2, q : numpy.ndarray
        ``a_{t+1} = phi1 a_t + phi2 a_{t-1} + w_t`` with ``Var w = q`` (the units of g).

    Raises
    ------
    ValueError
        If a lag-0 autocovariance is not positive, or the lags are not those of a
        stationary process (``|g1| < g0``).
    """
    g0, g1, g2 = (np.asarray(g, dtype=np.float64) for g in (g0, g1, g2))
    if np.any(g0 <= 0):
        raise ValueError("g0 (the lag-0 autocovariance) must be > 0 for every mode; a mode has none left "
                         "after the noise variance is removed")
    if np.any(np.abs(g1) >= g0):
        raise ValueError("|g1| must be < g0 for every mode (a stationary process)")
    det = g0 * g0 - g1 * g1
    phi1 = (g1 * g0 - g1 * g2) / det
    phi2 = (g0 * g2 - g1 * g1) / det
    q = g0 - phi1 * g1 - phi2 * g2
    return phi1, phi2, q


def _transition(phi1, phi2):
    """The state-transition matrices ``[[phi1, phi2], [1, 0]]``, shape (n_modes, 2, 2)."""
    a = np.zeros((len(phi1), 2, 2))
    a[:, 0, 0], a[:, 0, 1], a[:, 1, 0] = phi1, phi2, 1.0
    return a


def kalman_gains(phi1, phi2, q, r, prior, n_steps):
    """The time-varying Kalman gains of independent AR(2) modes, from a prior covariance.

    Parameters
    ----------
    phi1, phi2, q, r : numpy.ndarray, shape (n_modes,)
        AR(2) coefficients, driving and measurement-noise variances.
    prior : numpy.ndarray, shape (n_modes, 2, 2)
        Covariance of the state before the first measurement.
    n_steps : int
        Measurements to compute gains for.

    Returns
    -------
    gains : numpy.ndarray, shape (n_steps, n_modes, 2)
        ``K_t`` of measurement t.
    predicted : numpy.ndarray, shape (n_steps, n_modes, 2, 2)
        The prior covariance ``P_{t|t-1}`` of each measurement (its ``[0, 0]`` entry is
        the one-step prediction error variance of the mode).
    """
    a = _transition(phi1, phi2)
    p = np.array(prior, dtype=np.float64)
    gains, predicted = np.empty((n_steps, len(q), 2)), np.empty((n_steps, len(q), 2, 2))
    for t in range(n_steps):
        predicted[t] = p
        gain = p[:, :, 0] / (p[:, 0, 0] + r)[:, None]
        gains[t] = gain
        updated = p - gain[:, :, None] * p[:, None, 0, :]
        p = a @ updated @ a.transpose(0, 2, 1)
        p[:, 0, 0] += q
    return gains, predicted


class KalmanPredictor(StreamingPredictor):
    """Kalman prediction of ``s_{t+L}`` with one AR(2) model per KL mode of the slopes.

    Build one with :meth:`fit`. The gains of the first ``n_transient`` frames of a
    sequence are those of the exact recursion from the stationary prior; later frames use
    the last of them, by then at the steady state to rounding.

    Parameters
    ----------
    modes : numpy.ndarray, shape (n_slopes, n_modes)
        Orthonormal columns: the KL modes the model runs on.
    mean : numpy.ndarray, shape (n_slopes,)
        Mean slopes (arcsec).
    phi1, phi2, q, r : numpy.ndarray, shape (n_modes,)
        Each mode's AR(2) coefficients, driving variance and noise variance (arcsec^2).
    latency_frames : int
        Prediction horizon L in frames.
    n_transient : int
        Frames of time-varying gains before the steady state.
    metadata : dict, optional
        How it was identified.
    """

    def __init__(self, modes, mean, phi1, phi2, q, r, latency_frames=1, n_transient=200, metadata=None):
        self.latency_frames = int(latency_frames)
        if self.latency_frames < 1:
            raise ValueError(f"latency_frames = {latency_frames!r} must be an integer >= 1")
        self.modes = np.asarray(modes, dtype=np.float64)
        self.n_slopes, self.n_modes = self.modes.shape
        self.mean = np.asarray(mean, dtype=np.float64)
        self.phi1, self.phi2, self.q, self.r = (np.asarray(v, dtype=np.float64) for v in (phi1, phi2, q, r))
        if np.any(self.r < 0) or np.any(self.q <= 0):
            raise ValueError("q must be > 0 and r >= 0 for every mode (variances)")
        a = _transition(self.phi1, self.phi2)
        g0 = self.q * (1 - self.phi2) / ((1 + self.phi2) * ((1 - self.phi2) ** 2 - self.phi1 ** 2))
        if np.any(~np.isfinite(g0)) or np.any(g0 <= 0):
            raise ValueError("phi1, phi2 give a mode that is not stationary (its AR(2) roots on or outside "
                             "the unit circle)")
        g1 = self.phi1 * g0 / (1 - self.phi2)
        prior = np.stack([np.stack([g0, g1], -1), np.stack([g1, g0], -1)], -2)
        self._gains, predicted = kalman_gains(self.phi1, self.phi2, self.q, self.r, prior, int(n_transient))
        self.steady_prediction_variance = predicted[-1, :, 0, 0]
        horizon = np.linalg.matrix_power(a, self.latency_frames)[:, 0, :]     # e_1^T A^L, (n_modes, 2)
        self._a, self._horizon = a, horizon
        self.metadata = dict(metadata or {})
        self.reset(1)

    @classmethod
    def fit(cls, slopes, noise_covariance, latency_frames=1, n_modes=None, n_transient=200, remove_mean=True,
            modes=None, max_root=0.999):
        """Identify the modes and each mode's AR(2) model from telemetry.

        Parameters
        ----------
        slopes : array, shape (n_sequences, n_frames, n_slopes)
            Measured slopes (arcsec), at least 3 frames per sequence.
        noise_covariance : array, shape (n_slopes, n_slopes)
            The slope-noise covariance of the sensor model (arcsec^2;
            :func:`aobook.wfs.slope_noise_covariance`).
        latency_frames : int
            Horizon L.
        n_modes : int, optional
            KL modes kept (default: all ``n_slopes``). A mode whose autocovariance is
            not left positive by the noise correction is predicted as its mean (zero).
        n_transient : int
            Frames of time-varying gains.
        remove_mean : bool
            Estimate the slopes' mean and model the modes about it (default). False
            takes the mean as zero, as it is for turbulence: a fit on a few seconds of
            telemetry needs it, since the mean over so short a time is mostly the slowest
            modes' own turbulence.
        modes : array, shape (n_slopes, k), optional
            A fixed modal basis (orthonormal columns), e.g. the KL modes of simulated
            slopes, instead of the eigenvectors of ``slopes``' own covariance. On a few
            seconds of telemetry the smallest sample eigenvalues fall far below the
            modes' true variance (there are barely more frames than slopes), and a mode
            measured below its noise is predicted as zero.
        max_root : float
            Largest modulus of a mode's AR(2) roots, below 1. An estimate outside it (a
            slow mode on little telemetry can look non-stationary) has both roots scaled
            onto it and its driving variance set so that its variance stays the one
            measured: the nearest stationary model, which predicts the mode as nearly
            persistent instead of not at all.

        Returns
        -------
        KalmanPredictor
        """
        slopes = np.asarray(slopes, dtype=np.float64)
        if slopes.ndim != 3 or slopes.shape[0] < 1 or slopes.shape[1] < 3:
            raise ValueError(f"slopes have shape {slopes.shape}; expected (n_sequences >= 1, n_frames >= 3, "
                             f"n_slopes)")
        n_slopes = slopes.shape[-1]
        noise_covariance = np.asarray(noise_covariance, dtype=np.float64)
        if noise_covariance.shape != (n_slopes, n_slopes):
            raise ValueError(f"noise_covariance has shape {noise_covariance.shape}; expected "
                             f"({n_slopes}, {n_slopes})")
        if not 0.0 < max_root < 1.0:
            raise ValueError(f"max_root = {max_root!r} must be in (0, 1)")
        mean = slopes.mean(axis=(0, 1)) if remove_mean else np.zeros(n_slopes)
        centred = slopes - mean
        if modes is None:
            n_modes = n_slopes if n_modes is None else int(n_modes)
            if not 1 <= n_modes <= n_slopes:
                raise ValueError(f"n_modes = {n_modes!r} must be in [1, {n_slopes}]")
            flat = centred.reshape(-1, n_slopes)
            values, vectors = np.linalg.eigh(flat.T @ flat / len(flat))
            modes = vectors[:, np.argsort(values)[::-1][:n_modes]]
            basis = "KL modes of the telemetry"
        else:
            modes = np.asarray(modes, dtype=np.float64)
            if modes.ndim != 2 or modes.shape[0] != n_slopes or not np.allclose(modes.T @ modes, np.eye(modes.shape[1]),
                                                                                 atol=1e-8):
                raise ValueError(f"modes must have orthonormal columns of length {n_slopes}; got shape "
                                 f"{modes.shape}")
            n_modes = modes.shape[1]
            basis = "a fixed basis"
        y = centred @ modes                                        # (n_seq, n_frames, n_modes)
        c = [np.mean(y[:, lag:] * y[:, :y.shape[1] - lag], axis=(0, 1)) for lag in range(3)]
        r = np.einsum("sm,st,tm->m", modes, noise_covariance, modes)
        g0 = c[0] - r
        usable = g0 > 0
        phi1, phi2, q = np.zeros(n_modes), np.zeros(n_modes), np.ones(n_modes)
        if usable.any():
            g = g0[usable]
            rho1 = np.clip(c[1][usable] / g, -max_root, max_root)
            rho2 = np.clip(c[2][usable] / g, -1.0, 1.0)
            phi1[usable], phi2[usable], _ = ar2_from_autocovariance(g, rho1 * g, rho2 * g)
        # the nearest stationary model: both roots of z^2 - phi1 z - phi2 scaled onto max_root
        roots = np.abs(np.stack([np.roots([1.0, -a, -b]) for a, b in zip(phi1, phi2)]))
        largest = roots.max(axis=1)
        projected = usable & (largest > max_root)
        scale = np.where(projected, max_root / np.maximum(largest, 1e-300), 1.0)
        phi1, phi2 = phi1 * scale, phi2 * scale ** 2
        # the driving variance that gives each mode the variance it was measured with
        q[usable] = (g0 * (1 + phi2) * ((1 - phi2) ** 2 - phi1 ** 2) / (1 - phi2))[usable]
        # a mode without turbulence above its noise is predicted as zero: no dynamics, a
        # negligible driving variance against its noise, so its gain is zero to rounding
        q[~usable] = 1e-12 * np.maximum(r[~usable], 1e-30)
        metadata = {"kind": "modal Kalman, AR(2) per mode", "basis": basis, "n_modes": n_modes,
                    "latency_frames": latency_frames, "n_sequences": int(slopes.shape[0]),
                    "n_frames": int(slopes.shape[1]), "remove_mean": remove_mean, "max_root": max_root,
                    "n_modes_without_turbulence": int(np.sum(~usable)), "n_modes_projected": int(np.sum(projected))}
        return cls(modes, mean, phi1, phi2, q, r, latency_frames=latency_frames, n_transient=n_transient,
                   metadata=metadata)

    def reset(self, batch_size=1):
        """Zero the state (the stationary prior's mean) for ``batch_size`` new sequences."""
        self._start_batch(batch_size)
        self._state = np.zeros((self.batch_size, self.n_modes, 2))
        self._t = 0

    def step(self, slopes):
        """Update with frame t and predict frame ``t + latency_frames`` (arcsec)."""
        frame, squeeze = self._frame(slopes, dtype=np.float64)
        y = (frame - self.mean) @ self.modes                       # (batch, n_modes)
        gain = self._gains[min(self._t, len(self._gains) - 1)]     # (n_modes, 2)
        innovation = y - self._state[:, :, 0]
        updated = self._state + gain[None] * innovation[:, :, None]
        predicted = np.einsum("mk,bmk->bm", self._horizon, updated)
        self._state = np.einsum("mjk,bmk->bmj", self._a, updated)  # the prior of frame t + 1
        self._t += 1
        out = predicted @ self.modes.T + self.mean
        return out[0] if squeeze else out

    def get_state(self):
        """A copy of the state estimates and the frame counter."""
        return {"state": self._state.copy(), "t": self._t}

    def set_state(self, state):
        """Restore a state from :meth:`get_state`."""
        if state["state"].shape != self._state.shape:
            raise ValueError(f"state has shape {state['state'].shape}; expected {self._state.shape}")
        self._state, self._t = state["state"].copy(), int(state["t"])

    def flop_per_frame(self):
        """FLOP of one step, 2 per multiply-accumulate.

        The projection on the modes and back (``2 x 2 n_slopes n_modes``), the mean
        removed and restored (``2 n_slopes``), and per mode the innovation (1), the update
        (4), the prediction (4) and the propagation to the next frame (8).
        """
        return 4 * self.n_slopes * self.n_modes + 2 * self.n_slopes + 17 * self.n_modes
