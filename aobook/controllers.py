"""Closed-loop controllers: the integrator a telescope runs, and pseudo-open-loop control.

In closed loop the WFS measures the residual phase, the atmosphere minus the DM shape
applied during the frame. A controller reads the residual slopes ``s_t`` of frame t and
returns the DM command ``u_t`` that the loop applies from frame ``t + L`` on, L =
``latency_frames`` >= 1 (:func:`aobook.closed_loop.score_controllers`). The command
applied during frame t is therefore ``a_t = u_{t-L}`` (zero before the first one).

- :class:`Integrator`: ``u_t = (1 - leak) u_{t-1} + g M s_t``, with M the control
  matrix and g the loop gain.
- :class:`POLC`, pseudo-open-loop control (Ellerbroek & Vogel 2003): the slopes an
  open-loop sensor would have measured are rebuilt from the residual slopes and the
  command the WFS saw, ``s_pol,t = s_t + D a_t`` with D the interaction matrix, and
  ``u_t = (1 - g) u_{t-1} + g M s_pol,t``. With a predictor, ``M`` acts on the
  predictor's estimate of ``s_pol,{t+L}`` instead, so that the command, applied L frames
  later, matches the phase of the frame it corrects. With ``g = 1`` and no predictor,
  POLC is the open-loop delayed loop on pseudo-open-loop slopes.

- :class:`DataDrivenController`, predictive control identified from the closed loop's own
  telemetry, with no model of the DM: the DM's response as the sensor sees it, from the
  residual's regression on a small random probe added to the commands while the
  telemetry is taken (``probe_rms`` of :func:`aobook.closed_loop.run_closed_loop`), and a
  ridge LMMSE filter on the pseudo-open-loop modes rebuilt with that response; its
  command nulls the predicted residual. It needs the control matrix M only to read the
  slopes in the controlled modes, as the integrator does, and never the interaction
  matrix D (Hinnen et al. 2007; Fowler et al. 2023 on why a DM model limits POLC on sky).

All obey one protocol, :class:`StreamingController`, the controller counterpart of
:class:`aobook.predictors.StreamingPredictor` (``reset``, ``step``, ``get_state``,
``set_state``, ``flop_per_frame``, ``latency_frames``, ``metadata``);
:func:`controller_classes` finds every implementation, so that a conformance test runs
each one through the same checks.
"""

from __future__ import annotations

import abc

import numpy as np

from aobook.predictors.base import StreamingPredictor, checked_batch_size, concrete_subclasses

__all__ = ["POLC", "DataDrivenController", "Integrator", "StreamingController", "check_gain",
           "controlled_modes", "controller_classes"]


def check_gain(gain, name="gain"):
    """Refuse a loop gain outside (0, 2], naming the parameter; return it as a float."""
    if isinstance(gain, bool) or not isinstance(gain, (int, float, np.floating, np.integer)) \
            or not 0.0 < float(gain) <= 2.0:
        raise ValueError(f"{name} = {gain!r} must be in (0, 2]: a loop gain of 0 never corrects, and above 2 "
                         f"even a loop without delay diverges")
    return float(gain)


def _check_latency(latency_frames):
    if isinstance(latency_frames, bool) or not isinstance(latency_frames, (int, np.integer)) \
            or latency_frames < 1:
        raise ValueError(f"latency_frames = {latency_frames!r} must be an integer >= 1: a closed loop "
                         f"cannot apply a command during the frame it is measured in")
    return int(latency_frames)


class StreamingController(abc.ABC):
    """A frame-by-frame controller: ``step(s_t) -> u_t``, the command applied from frame ``t + L``.

    Subclasses set ``latency_frames``, ``n_slopes``, ``n_actuators`` and ``metadata`` in
    their constructor and implement the abstract methods below.

    Attributes
    ----------
    latency_frames : int
        L >= 1: frames from a measurement to the first frame its command is applied.
    n_slopes : int
        Slopes per frame.
    n_actuators : int
        Commands per frame.
    batch_size : int
        Sequences in the current batch, set by :meth:`reset`.
    metadata : dict
        How the controller was made, JSON-serialisable.
    """

    latency_frames: int
    n_slopes: int
    n_actuators: int
    batch_size: int
    metadata: dict

    @abc.abstractmethod
    def reset(self, batch_size=1):
        """Zero the state (a flat DM) for a new batch of ``batch_size`` sequences."""

    @abc.abstractmethod
    def step(self, slopes):
        """Read the residual slopes of frame t of every sequence and return the command ``u_t``.

        Parameters
        ----------
        slopes : numpy.ndarray, shape (batch_size, n_slopes)
            Residual slopes of frame t, in arcsec.

        Returns
        -------
        numpy.ndarray, shape (batch_size, n_actuators)
            The command applied from frame ``t + latency_frames`` on, a fresh array.
        """

    @abc.abstractmethod
    def get_state(self):
        """A copy of everything :meth:`step` changes, for :meth:`set_state`."""

    @abc.abstractmethod
    def set_state(self, state):
        """Restore a state returned by :meth:`get_state` (same batch size)."""

    @abc.abstractmethod
    def flop_per_frame(self):
        """FLOP of one step of one sequence, 2 per multiply-accumulate."""

    def _start_batch(self, batch_size):
        self.batch_size = checked_batch_size(batch_size)
        return self.batch_size

    def _frame(self, slopes):
        slopes = np.asarray(slopes, dtype=float)
        if slopes.shape != (self.batch_size, self.n_slopes):
            raise ValueError(f"slopes have shape {slopes.shape}; expected ({self.batch_size}, {self.n_slopes}) "
                             f"after reset({self.batch_size})")
        return slopes


def controller_classes():
    """Every concrete :class:`StreamingController` subclass defined so far, by qualified name."""
    return concrete_subclasses(StreamingController)


class Integrator(StreamingController):
    """The leaky integrator ``u_t = (1 - leak) u_{t-1} + g M s_t``.

    Parameters
    ----------
    control : numpy.ndarray, shape (n_actuators, n_slopes)
        The control matrix M (commands per arcsec).
    gain : float
        Loop gain g in (0, 2].
    latency_frames : int
        L >= 1.
    leak : float
        In [0, 1): the fraction of the command forgotten per frame (0: a pure integrator).
    """

    def __init__(self, control, gain, latency_frames=1, leak=0.0):
        self.control = np.asarray(control, dtype=float)
        self.gain = check_gain(gain)
        self.latency_frames = _check_latency(latency_frames)
        if not 0.0 <= float(leak) < 1.0:
            raise ValueError(f"leak = {leak!r} must be in [0, 1)")
        self.leak = float(leak)
        self.n_actuators, self.n_slopes = self.control.shape
        self.metadata = {"controller": "integrator", "gain": self.gain, "leak": self.leak,
                         "latency_frames": self.latency_frames}
        self.reset(1)

    def reset(self, batch_size=1):
        """A flat DM for every sequence."""
        self._u = np.zeros((self._start_batch(batch_size), self.n_actuators))

    def step(self, slopes):
        """``u_t = (1 - leak) u_{t-1} + g M s_t``."""
        self._u = (1.0 - self.leak) * self._u + self.gain * (self._frame(slopes) @ self.control.T)
        return self._u.copy()

    def get_state(self):
        """A copy of the command."""
        return self._u.copy()

    def set_state(self, state):
        """Restore a command returned by :meth:`get_state`."""
        self._u = np.array(state, dtype=float)

    def flop_per_frame(self):
        """M s, and the gain and leak: ``2 n_act n_slopes + 3 n_act``."""
        return 2 * self.n_actuators * self.n_slopes + 3 * self.n_actuators


class POLC(StreamingController):
    """Pseudo-open-loop control, with or without a slope predictor.

    ``s_pol,t = s_t + D a_t``, where ``a_t = u_{t-L}`` is the command applied during frame
    t (the controller keeps its last L commands); then ``u_t = (1 - g) u_{t-1} + g M x_t``
    with ``x_t = s_pol,t``, or with a predictor ``x_t = P(s_pol,1..t)``, its estimate of
    ``s_pol,{t+L}``.

    Parameters
    ----------
    interaction : numpy.ndarray, shape (n_slopes, n_actuators)
        The controller's model D of the DM as the WFS sees it (arcsec per unit command).
    control : numpy.ndarray, shape (n_actuators, n_slopes)
        The control matrix M.
    gain : float
        g in (0, 2]; 1 applies each reconstruction as it is.
    latency_frames : int
        L >= 1.
    predictor : aobook.predictors.StreamingPredictor, optional
        Predicts ``latency_frames`` ahead on the pseudo-open-loop slopes.
    """

    def __init__(self, interaction, control, gain=1.0, latency_frames=1, predictor=None):
        self.interaction = np.asarray(interaction, dtype=float)
        self.control = np.asarray(control, dtype=float)
        if self.interaction.shape != self.control.T.shape:
            raise ValueError(f"interaction has shape {self.interaction.shape} and control {self.control.shape}; "
                             f"expected (n_slopes, n_actuators) and (n_actuators, n_slopes)")
        self.gain = check_gain(gain)
        self.latency_frames = _check_latency(latency_frames)
        self.n_actuators, self.n_slopes = self.control.shape
        if predictor is not None:
            if not isinstance(predictor, StreamingPredictor):
                raise ValueError(f"predictor = {predictor!r} must be a StreamingPredictor")
            if predictor.latency_frames != self.latency_frames or predictor.n_slopes != self.n_slopes:
                raise ValueError(f"the predictor predicts {predictor.latency_frames} frames ahead on "
                                 f"{predictor.n_slopes} slopes; this loop needs latency_frames = "
                                 f"{self.latency_frames} and {self.n_slopes} slopes")
        self.predictor = predictor
        self.metadata = {"controller": "POLC", "gain": self.gain, "latency_frames": self.latency_frames,
                         "predictor": None if predictor is None else dict(predictor.metadata)}
        self.reset(1)

    def reset(self, batch_size=1):
        """A flat DM for every sequence, and the predictor reset."""
        b = self._start_batch(batch_size)
        self._u = np.zeros((b, self.n_actuators))
        self._applied = np.zeros((self.latency_frames, b, self.n_actuators))   # u_{t-L} .. u_{t-1}
        if self.predictor is not None:
            self.predictor.reset(b)

    def pseudo_open_loop(self, slopes):
        """``s_t + D a_t`` for the command ``a_t`` applied during the frame (arcsec); changes nothing."""
        return self._frame(slopes) + self._applied[0] @ self.interaction.T

    def step(self, slopes):
        """Rebuild ``s_pol,t``, predict it L frames ahead if there is a predictor, and filter."""
        pol = self.pseudo_open_loop(slopes)
        target = pol if self.predictor is None else np.asarray(self.predictor.step(pol), dtype=float)
        self._u = (1.0 - self.gain) * self._u + self.gain * (target @ self.control.T)
        self._applied = np.concatenate([self._applied[1:], self._u[None]], axis=0)
        return self._u.copy()

    def get_state(self):
        """Copies of the command, the commands still in flight and the predictor's state."""
        return {"u": self._u.copy(), "applied": self._applied.copy(),
                "predictor": None if self.predictor is None else self.predictor.get_state()}

    def set_state(self, state):
        """Restore a state returned by :meth:`get_state`."""
        self._u = np.array(state["u"], dtype=float)
        self._applied = np.array(state["applied"], dtype=float)
        if self.predictor is not None:
            self.predictor.set_state(state["predictor"])

    def flop_per_frame(self):
        """D a and M x (``4 n_act n_slopes``), the slope sum and the filter, and the predictor's."""
        own = 4 * self.n_actuators * self.n_slopes + self.n_slopes + 3 * self.n_actuators
        return own + (0 if self.predictor is None else int(self.predictor.flop_per_frame()))


def controlled_modes(control):
    """Orthonormal basis (n_actuators, k) of the commands the control matrix M can give.

    ``k`` is the rank of M (its singular values above 1e-8 of the largest): the modes the
    loop controls; the other actuator patterns are invisible to the WFS.
    """
    u, sigma, _ = np.linalg.svd(np.asarray(control, dtype=float), full_matrices=False)
    return u[:, sigma > 1e-8 * sigma[0]]


class DataDrivenController(StreamingController):
    """Predictive control identified from the closed loop's own telemetry, with no model of the DM.

    In the controlled modes (:func:`controlled_modes`, basis B) the residual of frame t as
    the loop reads it is ``y_t = B^T M s_t`` and a command is ``c = B^T u``. Two things
    are identified from telemetry taken with a white probe in the commands
    (:meth:`fit`):

    1. G, the response of the residual to the command applied (about ``-I`` for a loop
       whose DM and sensor are as calibrated; it holds the true DM and the sensor's
       optical gain at its working point): the least-squares coefficient of the probe
       ``d_t`` in the command, ``y_{t+L} = G d_t + (history)``. The probe is independent
       of everything before it, so its coefficient is not biased by the noise of the
       history (the coefficient of the whole command would be: the command is a function
       of noisy residuals);
    2. with it, the pseudo-open-loop modes ``p_t = y_t - G a_t`` (``a_t`` the command
       applied during frame t) and a ridge LMMSE filter ``p_{t+L} = [p_t, ..., p_{t-n+1}] W``
       fitted on them.

    The command nulls the predicted residual, ``c*_t = -(G^T G + rho)^-1 G^T p_{t+L|t}``,
    applied as ``c_t = (1 - g) c_{t-1} + g c*_t``. POLC with a predictor does the same
    with G = -M D from the calibration and a filter fitted on open-loop slopes.

    Parameters
    ----------
    control : numpy.ndarray, shape (n_actuators, n_slopes)
        The control matrix M (it reads the slopes in the controlled modes).
    response : numpy.ndarray, shape (k, k)
        G, as a row-vector map: ``y_{t+L} = ... + c_t @ response``.
    weights : numpy.ndarray, shape (n k, k)
        W: ``p_{t+L|t} = [p_t, ..., p_{t-n+1}] @ weights``.
    latency_frames : int
        L >= 1.
    gain : float
        g in (0, 2].
    command_ridge : float
        rho, relative to the mean of ``diag(G^T G)``.
    metadata : dict, optional
        How the model was identified (:meth:`fit`).
    """

    def __init__(self, control, response, weights, latency_frames=1, gain=1.0, command_ridge=1e-3, metadata=None):
        self.control = np.asarray(control, dtype=float)
        self.basis = controlled_modes(self.control)
        self.n_actuators, self.n_slopes = self.control.shape
        k = self.n_modes = self.basis.shape[1]
        self.response = np.asarray(response, dtype=float)
        self.weights = np.asarray(weights, dtype=float)
        if self.response.shape != (k, k) or self.weights.ndim != 2 or self.weights.shape[1] != k \
                or self.weights.shape[0] % k:
            raise ValueError(f"response {self.response.shape} and weights {self.weights.shape} must be (k, k) and "
                             f"(n k, k) for the k = {k} controlled modes of the control matrix")
        self.n_history = self.weights.shape[0] // k
        self.gain = check_gain(gain)
        self.latency_frames = _check_latency(latency_frames)
        self.command_ridge = float(command_ridge)
        normal = self.response @ self.response.T
        rho = self.command_ridge * np.trace(normal) / k
        self._inverse = -self.response.T @ np.linalg.inv(normal + rho * np.eye(k))    # p_{t+L} -> c*
        self._read = self.basis.T @ self.control                                      # y_t = s_t @ read.T
        #: How the model was identified (:meth:`fit`, :func:`aobook.closed_loop.identify`).
        self.identification = dict(metadata or {})
        self.reset(1)

    def with_gain(self, gain):
        """The same identified model at another loop gain."""
        return DataDrivenController(self.control, self.response, self.weights, self.latency_frames, gain,
                                    self.command_ridge, self.identification)

    @property
    def metadata(self):
        """The controller's settings and :attr:`identification`."""
        return {"controller": "data-driven", "gain": self.gain, "n_history": self.n_history,
                "latency_frames": self.latency_frames, "command_ridge": self.command_ridge, **self.identification}

    @staticmethod
    def lagged(series, n_lags, offset, first_frame, n_targets):
        """``series[:, t + offset - lag]`` for lag 0..n_lags-1 and t from ``first_frame``, zeros before frame 0.

        Parameters
        ----------
        series : numpy.ndarray, shape (n_sequences, n_frames, k)
        n_lags, offset, first_frame, n_targets : int

        Returns
        -------
        numpy.ndarray, shape (n_sequences * n_targets, n_lags * k)
        """
        n_seq, _, k = series.shape
        pad = n_lags
        padded = np.concatenate([np.zeros((n_seq, pad, k)), series], axis=1)
        now = np.arange(first_frame, first_frame + n_targets) + pad + offset
        return np.concatenate([padded[:, now - lag] for lag in range(n_lags)], axis=-1).reshape(-1, n_lags * k)

    @classmethod
    def fit(cls, control, residual_slopes, applied, probe, latency_frames=1, n_history=4, ridge=1e-3,
            command_ridge=1e-3, gain=1.0, first_frame=None, block_sequences=64):
        """Identify G and the pseudo-open-loop filter from closed-loop telemetry; the controller.

        Parameters
        ----------
        control : numpy.ndarray, shape (n_actuators, n_slopes)
        residual_slopes : numpy.ndarray, shape (n_sequences, n_frames, n_slopes)
            The residual slopes the loop measured (arcsec), taken with a probe in the
            commands (``probe_rms`` of :func:`aobook.closed_loop.run_closed_loop`).
        applied : numpy.ndarray, shape (n_sequences, n_frames, n_actuators)
            The command the DM held during each frame, probe included.
        probe : numpy.ndarray, shape (n_sequences, n_frames, n_actuators)
            The probe in it.
        latency_frames, gain, command_ridge
            As for the constructor.
        n_history : int
            n, the pseudo-open-loop frames the filter reads (and the residual and command
            frames beside which G is fitted).
        ridge : float
            Ridge of both fits on their history columns, relative to each column's mean
            square; the probe's coefficient, G, is not shrunk.
        first_frame : int, optional
            The first frame t of a row; by default ``n_history - 1``, the first whose
            residuals were all measured (the loop's start from a flat DM has no residual
            before frame 0 to explain it).
        block_sequences : int
            Sequences whose rows are formed at once.

        Returns
        -------
        DataDrivenController
            ``metadata`` gives the rows and ``dm_response``, the mean of ``-diag(G)``
            (1 for a loop whose DM and sensor are as calibrated).
        """
        control = np.asarray(control, dtype=float)
        basis = controlled_modes(control)
        k = basis.shape[1]
        residual_slopes, applied, probe = np.asarray(residual_slopes), np.asarray(applied), np.asarray(probe)
        if residual_slopes.ndim != 3 or residual_slopes.shape[:2] != applied.shape[:2] or applied.shape != probe.shape:
            raise ValueError(f"residual_slopes {residual_slopes.shape}, applied {applied.shape} and probe "
                             f"{probe.shape} must be (n_sequences, n_frames, ...) of the same run")
        first_frame = n_history - 1 if first_frame is None else int(first_frame)
        n_targets = residual_slopes.shape[1] - latency_frames - first_frame
        if n_targets < 1:
            raise ValueError(f"telemetry of {residual_slopes.shape[1]} frames has no target {latency_frames} "
                             f"frames ahead of frame first_frame = {first_frame}")
        read = basis.T @ control

        def modal(lo):
            block = slice(lo, lo + block_sequences)
            y = np.asarray(residual_slopes[block], dtype=np.float64) @ read.T
            return (y, np.asarray(applied[block], dtype=np.float64) @ basis,
                    np.asarray(probe[block], dtype=np.float64) @ basis)

        def solve(gram, cross, shrunk):
            penalty = np.zeros(len(gram))
            penalty[:shrunk] = ridge * np.diag(gram)[:shrunk]
            return np.linalg.solve(gram + np.diag(penalty), cross)

        n_rows = residual_slopes.shape[0] * n_targets
        n_feat = (2 * n_history + latency_frames) * k
        if n_rows < n_feat:
            raise ValueError(f"{n_rows} telemetry rows for {n_feat} regressors: give more sequences or frames")
        # 1. G: y_{t+L} on the residuals y_t..y_{t-n+1}, the commands applied during frames
        #    t+L-1..t-n+1 (which the pseudo-open-loop modes of those frames need), and the
        #    probe d_t in the command applied at t+L
        gram, cross = np.zeros((n_feat, n_feat)), np.zeros((n_feat, k))
        for lo in range(0, residual_slopes.shape[0], block_sequences):
            y, c, d = modal(lo)
            rows = np.concatenate([cls.lagged(y, n_history, 0, first_frame, n_targets),
                                   cls.lagged(c, n_history + latency_frames - 1, latency_frames - 1, first_frame,
                                              n_targets),
                                   cls.lagged(d, 1, latency_frames, first_frame, n_targets)], axis=-1)
            target = cls.lagged(y, 1, latency_frames, first_frame, n_targets)
            gram += rows.T @ rows
            cross += rows.T @ target
        response = solve(gram, cross, n_feat - k)[-k:]
        # 2. the filter on the pseudo-open-loop modes p_t = y_t - G a_t
        gram, cross = np.zeros((n_history * k,) * 2), np.zeros((n_history * k, k))
        for lo in range(0, residual_slopes.shape[0], block_sequences):
            y, c, _ = modal(lo)
            pol = y - c @ response
            rows = cls.lagged(pol, n_history, 0, first_frame, n_targets)
            target = cls.lagged(pol, 1, latency_frames, first_frame, n_targets)
            gram += rows.T @ rows
            cross += rows.T @ target
        weights = solve(gram, cross, len(gram))
        metadata = {"n_rows": int(n_rows), "first_frame": first_frame, "ridge": float(ridge),
                    "dm_response": float(-np.mean(np.diag(response)))}
        return cls(control, response, weights, latency_frames, gain, command_ridge, metadata)

    def reset(self, batch_size=1):
        """No residual seen and a flat DM, for every sequence."""
        b = self._start_batch(batch_size)
        self._p = np.zeros((self.n_history, b, self.n_modes))          # p_t, ..., p_{t-n+1}
        self._c = np.zeros((self.latency_frames, b, self.n_modes))     # c_{t-1}, ..., c_{t-L}

    def step(self, slopes):
        """Rebuild ``p_t``, predict it L frames on, and command what nulls it."""
        pol = self._frame(slopes) @ self._read.T - self._c[-1] @ self.response     # a_t = c_{t-L}
        self._p = np.concatenate([pol[None], self._p[:-1]], axis=0)
        target = np.concatenate(list(self._p), axis=-1) @ self.weights
        c = (1.0 - self.gain) * self._c[0] + self.gain * (target @ self._inverse)
        self._c = np.concatenate([c[None], self._c[:-1]], axis=0)
        return c @ self.basis.T

    def get_state(self):
        """Copies of the pseudo-open-loop history and the commands in flight."""
        return {"p": self._p.copy(), "c": self._c.copy()}

    def set_state(self, state):
        """Restore a state returned by :meth:`get_state`."""
        self._p, self._c = np.array(state["p"], dtype=float), np.array(state["c"], dtype=float)

    def flop_per_frame(self):
        """Reading the slopes, ``G a``, the filter, the command and the gain: ``2k(n_s + (n+2)k + n_act) + 4k``."""
        k = self.n_modes
        return 2 * k * (self.n_slopes + (self.n_history + 2) * k + self.n_actuators) + 4 * k
