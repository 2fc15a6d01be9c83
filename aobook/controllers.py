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

Both obey one protocol, :class:`StreamingController`, the controller counterpart of
:class:`aobook.predictors.StreamingPredictor` (``reset``, ``step``, ``get_state``,
``set_state``, ``flop_per_frame``, ``latency_frames``, ``metadata``);
:func:`controller_classes` finds every implementation, so that a conformance test runs
each one through the same checks.
"""

from __future__ import annotations

import abc

import numpy as np

from aobook.predictors.base import StreamingPredictor, checked_batch_size, concrete_subclasses

__all__ = ["POLC", "Integrator", "StreamingController", "check_gain", "controller_classes"]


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
