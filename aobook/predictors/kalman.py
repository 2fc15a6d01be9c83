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

Vibration lines (``n_lines``). A telescope's vibrations put narrow lines into a few
modes' spectra. With ``n_lines > 0`` the fit looks for them in each mode's temporal
spectrum (:func:`find_lines`) and gives each line found its own resonant AR(2) state,
``v_{t+1} = 2 rho cos(2 pi f) v_t - rho^2 v_{t-1} + u_t``, beside the turbulence's: the
mode is then measured as ``y_t = a_t + sum_j v_{j,t} + n_t`` (the LQG vibration filter
of Petit et al. 2008 and Meimon et al. 2010). Each line's autocovariance is removed from
the measured one before the turbulence's AR(2) is identified.

What it cannot do: a frozen-flow translation couples the modes (a shift mixes them), and
one AR(2) per mode sees only each mode's own temporal correlation, so it predicts the
translation only as far as that correlation reaches. It filters noise optimally under
its model; the ``linear-predictors`` comparison shows what the coupling is worth.
"""

from __future__ import annotations

import numpy as np

from aobook.predictors.base import StreamingPredictor

__all__ = ["KalmanPredictor", "ar2_autocovariance", "ar2_from_autocovariance", "find_lines", "kalman_gains"]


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


def ar2_autocovariance(phi1, phi2, q):
    """Autocovariances at lags 0, 1, 2 of stationary AR(2) processes (the inverse of
    :func:`ar2_from_autocovariance`).

    Parameters
    ----------
    phi1, phi2, q : array_like
        ``a_{t+1} = phi1 a_t + phi2 a_{t-1} + w_t``, ``Var w = q`` (any units squared).

    Returns
    -------
    g0, g1, g2 : numpy.ndarray
        In the units of ``q``; infinite or negative where the process is not stationary.
    """
    phi1, phi2, q = (np.asarray(v, dtype=np.float64) for v in (phi1, phi2, q))
    with np.errstate(divide="ignore", invalid="ignore"):
        g0 = q * (1 - phi2) / ((1 + phi2) * ((1 - phi2) ** 2 - phi1 ** 2))
        g1 = phi1 * g0 / (1 - phi2)
    return g0, g1, phi1 * g1 + phi2 * g0


def find_lines(y, n_lines, contrast=4.0, false_alarm=1e-3, segment=128, half_width=2, min_bin=3):
    """Narrow spectral lines in each mode's temporal spectrum: frequency, variance, damping.

    Each mode's power spectrum is the Welch estimate (Hann segments of ``segment``
    frames, half overlapping, averaged over the sequences). Its continuum is the running
    median over ``4 half_width + 1`` bins, which a line a few bins wide does not move, and
    the spectrum's largest ratio to it is a line if it is above both ``contrast`` and the
    ratio that a line-free spectrum exceeds somewhere with probability ``false_alarm``
    (the estimate of each bin is a mean over ``K`` segments, Gamma-distributed about the
    true spectrum with shape ``K``, taken as the segments averaged times 0.9 for their
    overlap; its median is the continuum): short telemetry needs a stronger line. Its variance is
    the excess over the continuum summed over the ``2 half_width + 1`` bins about it, its
    frequency the excess's centroid and its pole radius ``exp(-2 B)`` from its
    equivalent bandwidth ``B`` (sum over peak, cycles per frame: a resonant AR(2) of
    radius rho has ``B = -ln(rho) / 2``), less the Hann window's own 1.5 bins and at
    least a quarter bin. The line's bins are set to the continuum and the search repeats,
    up to ``n_lines`` times per mode.

    Parameters
    ----------
    y : numpy.ndarray, shape (n_sequences, n_frames, n_modes)
        Modal coefficients, zero mean (any units).
    n_lines : int
        Most lines per mode.
    contrast : float
        Least ratio of a bin's power to the continuum's that is a line.
    false_alarm : float
        Probability that a mode without a line is given one.
    segment : int
        Frames per Welch segment (at most ``n_frames``).
    half_width : int
        Bins on each side of a line's peak that belong to it.
    min_bin : int
        Lowest bin searched (the continuum's median is biased where the spectrum turns).

    Returns
    -------
    list of list of dict
        Per mode, its lines: ``frequency`` (cycles per frame), ``variance`` (units of
        ``y`` squared), ``radius`` and ``contrast``.
    """
    import scipy.ndimage
    import scipy.signal
    import scipy.stats

    if isinstance(n_lines, bool) or not isinstance(n_lines, (int, np.integer)) or n_lines < 0:
        raise ValueError(f"n_lines = {n_lines!r} must be an integer >= 0")
    if not contrast > 1.0:
        raise ValueError(f"contrast = {contrast!r} must be > 1")
    if not 0.0 < false_alarm < 1.0:
        raise ValueError(f"false_alarm = {false_alarm!r} must be in (0, 1)")
    n_frames = y.shape[1]
    segment = min(int(segment), n_frames)
    if segment < 8 * half_width + 2:
        raise ValueError(f"{n_frames} frames are too few to look for lines (segment = {segment} frames, "
                         f"at least {8 * half_width + 2})")
    freq, power = scipy.signal.welch(y, nperseg=segment, noverlap=segment // 2, axis=1, detrend=False)
    power = power.mean(axis=0)                       # (n_bins, n_modes), one-sided, integrates to the variance
    df = freq[1] - freq[0]
    searched = len(freq) - half_width - min_bin
    shape = 0.9 * y.shape[0] * (1 + (n_frames - segment) // (segment // 2))      # segments averaged per bin
    chance = scipy.stats.gamma(shape, scale=1.0 / shape)
    threshold = max(contrast, float(chance.isf(false_alarm / max(searched, 1)) / chance.median()))
    found = [[] for _ in range(y.shape[2])]
    for m in range(y.shape[2]):
        spectrum = power[:, m].copy()
        continuum = scipy.ndimage.median_filter(spectrum, size=4 * half_width + 1, mode="nearest")
        for _ in range(n_lines):
            ratio = spectrum[min_bin:-half_width] / np.maximum(continuum[min_bin:-half_width], 1e-300)
            if not len(ratio) or ratio.max() <= threshold:
                break
            k = min_bin + int(np.argmax(ratio))
            band = slice(k - half_width, k + half_width + 1)
            excess = np.clip(spectrum[band] - continuum[band], 0.0, None)
            variance = float(excess.sum() * df)
            frequency = float(np.sum(excess * freq[band]) / excess.sum())
            # the Hann window's own equivalent bandwidth (1.5 bins) removed, at least a quarter bin left
            bandwidth = max(float(excess.sum() / excess.max() * df) - 1.5 * df, 0.25 * df)
            found[m].append({"frequency": frequency, "variance": variance, "radius": float(np.exp(-2 * bandwidth)),
                             "contrast": float(ratio.max())})
            spectrum[band] = continuum[band]
    return found


def _transition(phi1, phi2):
    """Block-diagonal state transitions, one ``[[phi1, phi2], [1, 0]]`` block per component.

    ``phi1, phi2`` of shape (n_modes,) or (n_modes, n_components); the result has shape
    (n_modes, 2 n_components, 2 n_components), the state ``(x^0_t, x^0_{t-1}, x^1_t, ...)``.
    """
    phi1, phi2 = (np.atleast_2d(np.asarray(v, dtype=np.float64).T).T for v in (phi1, phi2))
    n_modes, n_components = phi1.shape
    a = np.zeros((n_modes, 2 * n_components, 2 * n_components))
    for c in range(n_components):
        a[:, 2 * c, 2 * c], a[:, 2 * c, 2 * c + 1], a[:, 2 * c + 1, 2 * c] = phi1[:, c], phi2[:, c], 1.0
    return a


def kalman_gains(phi1, phi2, q, r, prior, n_steps):
    """The time-varying Kalman gains of independent modes, each a sum of AR(2) components.

    Each mode is measured as the sum of its components' current values plus white noise:
    ``y_t = h^T x_t + n_t`` with ``h = (1, 0, 1, 0, ...)`` (:func:`_transition`'s state).

    Parameters
    ----------
    phi1, phi2, q : numpy.ndarray, shape (n_modes,) or (n_modes, n_components)
        Each component's AR(2) coefficients and driving variance.
    r : numpy.ndarray, shape (n_modes,)
        Measurement-noise variances.
    prior : numpy.ndarray, shape (n_modes, 2 n_components, 2 n_components)
        Covariance of the state before the first measurement.
    n_steps : int
        Measurements to compute gains for.

    Returns
    -------
    gains : numpy.ndarray, shape (n_steps, n_modes, 2 n_components)
        ``K_t`` of measurement t.
    predicted : numpy.ndarray, shape (n_steps, n_modes, 2 n_components, 2 n_components)
        The prior covariance ``P_{t|t-1}`` of each measurement (its ``[0, 0]`` entry is
        the turbulence's one-step prediction error variance).
    """
    a = _transition(phi1, phi2)
    q = np.atleast_2d(np.asarray(q, dtype=np.float64).T).T
    n_modes, d = a.shape[0], a.shape[1]
    p = np.array(prior, dtype=np.float64)
    gains, predicted = np.empty((n_steps, n_modes, d)), np.empty((n_steps, n_modes, d, d))
    for t in range(n_steps):
        predicted[t] = p
        ph = p[:, :, 0::2].sum(axis=-1)                  # P h
        gain = ph / (ph[:, 0::2].sum(axis=-1) + r)[:, None]
        gains[t] = gain
        updated = p - gain[:, :, None] * p[:, None, 0::2, :].sum(axis=2)
        p = a @ updated @ a.transpose(0, 2, 1)
        for c in range(q.shape[1]):
            p[:, 2 * c, 2 * c] += q[:, c]
    return gains, predicted


class KalmanPredictor(StreamingPredictor):
    """Kalman prediction of ``s_{t+L}`` with one AR(2) model per KL mode of the slopes, and its lines.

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
    lines : tuple of numpy.ndarray, optional
        ``(phi1, phi2, q)`` of the vibration lines, each of shape (n_modes, n_lines): a
        resonant AR(2) component per line beside each mode's turbulence, measured with it
        (``q = 0`` where a mode has fewer lines: that component stays zero).
    """

    def __init__(self, modes, mean, phi1, phi2, q, r, latency_frames=1, n_transient=200, metadata=None,
                 lines=None):
        self.latency_frames = int(latency_frames)
        if self.latency_frames < 1:
            raise ValueError(f"latency_frames = {latency_frames!r} must be an integer >= 1")
        self.modes = np.asarray(modes, dtype=np.float64)
        self.n_slopes, self.n_modes = self.modes.shape
        self.mean = np.asarray(mean, dtype=np.float64)
        self.phi1, self.phi2, self.q, self.r = (np.asarray(v, dtype=np.float64) for v in (phi1, phi2, q, r))
        if np.any(self.r < 0) or np.any(self.q <= 0):
            raise ValueError("q must be > 0 and r >= 0 for every mode (variances)")
        if lines is None:
            lines = (np.zeros((self.n_modes, 0)),) * 3
        self.lines = tuple(np.asarray(v, dtype=np.float64).reshape(self.n_modes, -1) for v in lines)
        if len(self.lines) != 3 or len({v.shape for v in self.lines}) != 1:
            raise ValueError("lines must be (phi1, phi2, q), arrays of one shape (n_modes, n_lines)")
        if np.any(self.lines[2] < 0):
            raise ValueError("the lines' driving variances q must be >= 0")
        phi1, phi2, q = (np.concatenate([own[:, None], line], axis=1)
                         for own, line in zip((self.phi1, self.phi2, self.q), self.lines))
        # stationary: both roots of z^2 - phi1 z - phi2 inside the unit circle
        if np.any((np.abs(phi2) >= 1) | (phi1 + phi2 >= 1) | (phi2 - phi1 >= 1)):
            raise ValueError("phi1, phi2 give a mode or a line that is not stationary (its AR(2) roots on or "
                             "outside the unit circle)")
        a = _transition(phi1, phi2)
        g0, g1, _ = ar2_autocovariance(phi1, phi2, q)
        d = a.shape[1]
        prior = np.zeros((self.n_modes, d, d))
        prior[:, 0::2, 0::2] = prior[:, 1::2, 1::2] = g0[:, :, None] * np.eye(d // 2)
        prior[:, 0::2, 1::2] = prior[:, 1::2, 0::2] = g1[:, :, None] * np.eye(d // 2)
        self._gains, predicted = kalman_gains(phi1, phi2, q, self.r, prior, int(n_transient))
        self.steady_prediction_variance = predicted[-1][:, 0::2, 0::2].sum(axis=(1, 2))     # h^T P h
        horizon = np.linalg.matrix_power(a, self.latency_frames)[:, 0::2, :].sum(axis=1)  # h^T A^L, (n_modes, d)
        self._a, self._horizon = a, horizon
        self.metadata = dict(metadata or {})
        self.reset(1)

    @property
    def n_lines(self):
        """Line components per mode (0 without lines)."""
        return self.lines[0].shape[1]

    @classmethod
    def fit(cls, slopes, noise_covariance, latency_frames=1, n_modes=None, n_transient=200, remove_mean=True,
            modes=None, max_root=0.999, n_lines=0, line_contrast=4.0):
        """Identify the modes, each mode's AR(2) model and its vibration lines from telemetry.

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
        n_lines : int
            Most vibration lines looked for in each mode's spectrum (:func:`find_lines`),
            each modelled by its own resonant AR(2) component (default 0: none).
        line_contrast : float
            Least ratio of a spectral bin to the continuum that is a line
            (:func:`find_lines`, whose chance threshold also applies).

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
        found = find_lines(y, n_lines, line_contrast) if n_lines else [[] for _ in range(n_modes)]
        lines = np.zeros((3, n_modes, n_lines))
        for m, mode_lines in enumerate(found):
            for j, line in enumerate(mode_lines):
                a1, a2 = 2 * line["radius"] * np.cos(2 * np.pi * line["frequency"]), -line["radius"] ** 2
                lines[:, m, j] = a1, a2, line["variance"] * (1 + a2) * ((1 - a2) ** 2 - a1 ** 2) / (1 - a2)
                for lag, g in enumerate(ar2_autocovariance(*lines[:, m, j])):
                    c[lag][m] -= g                                 # the turbulence's autocovariance is the rest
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
        if n_lines:
            metadata.update(n_lines=n_lines, line_contrast=line_contrast,
                            lines=[{"mode": m, **line} for m, mode_lines in enumerate(found) for line in mode_lines])
        return cls(modes, mean, phi1, phi2, q, r, latency_frames=latency_frames, n_transient=n_transient,
                   metadata=metadata, lines=tuple(lines))

    def reset(self, batch_size=1):
        """Zero the state (the stationary prior's mean) for ``batch_size`` new sequences."""
        self._start_batch(batch_size)
        self._state = np.zeros((self.batch_size, self.n_modes, self._a.shape[1]))
        self._t = 0

    def step(self, slopes):
        """Update with frame t and predict frame ``t + latency_frames`` (arcsec)."""
        frame, squeeze = self._frame(slopes, dtype=np.float64)
        y = (frame - self.mean) @ self.modes                       # (batch, n_modes)
        gain = self._gains[min(self._t, len(self._gains) - 1)]     # (n_modes, 2 n_components)
        innovation = y - self._state[:, :, 0::2].sum(axis=-1)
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
        removed and restored (``2 n_slopes``), and per mode and component (the turbulence
        and each line slot) the innovation (1), the update (4), the prediction (4) and the
        propagation to the next frame (8).
        """
        return 4 * self.n_slopes * self.n_modes + 2 * self.n_slopes + 17 * self.n_modes * (1 + self.n_lines)
