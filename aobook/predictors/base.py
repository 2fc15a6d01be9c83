"""The streaming-predictor protocol that every slope predictor implements, and its history buffer.

The AO loop runs a predictor one frame at a time on a batch of independent sequences:
``reset(batch_size)`` at the start of every sequence, then, once per frame,
``step(s_t)``, which returns the prediction of ``s_{t + latency_frames}``.
:class:`StreamingPredictor` states that contract once:

- ``latency_frames`` (int): the prediction horizon L in frames;
- ``n_slopes`` (int): slopes per frame;
- ``batch_size`` (int): sequences in the current batch, set by :meth:`~StreamingPredictor.reset`;
- ``metadata`` (dict): how the predictor was made (JSON-serialisable);
- ``reset``, ``step``, ``get_state``, ``set_state`` and ``flop_per_frame``.

Every concrete subclass is found by :func:`predictor_classes`, so that a conformance
test runs each one through the same checks (causality, state round trip, a batch of
one and of many, a FLOP count); nothing lists the predictors by hand.

:class:`History` is the regressor ``[s_t, s_{t-1}, ..., s_{t-n+1}, 1]`` of the linear
predictors, one row per sequence, shifted by one frame per step.
"""

from __future__ import annotations

import abc
import inspect

import numpy as np

__all__ = ["History", "StreamingPredictor", "checked_batch_size", "concrete_subclasses", "predictor_classes"]


class StreamingPredictor(abc.ABC):
    """A frame-by-frame slope predictor: ``step(s_t) -> s_{t + latency_frames}``.

    Subclasses set ``latency_frames``, ``n_slopes`` and ``metadata`` in their
    constructor and implement the abstract methods below. Frames before the first
    measurement of a sequence count as zero slopes (the state is zeroed by
    :meth:`reset`).

    Attributes
    ----------
    latency_frames : int
        Prediction horizon in frames.
    n_slopes : int
        Slopes per frame.
    batch_size : int
        Sequences in the current batch.
    metadata : dict
        How the predictor was made, JSON-serialisable.
    """

    latency_frames: int
    n_slopes: int
    batch_size: int
    metadata: dict

    @abc.abstractmethod
    def reset(self, batch_size=1):
        """Zero the state for a new batch of ``batch_size`` sequences (call at every sequence start)."""

    @abc.abstractmethod
    def step(self, slopes):
        """Read the measured frame t of every sequence and predict frame ``t + latency_frames``.

        Parameters
        ----------
        slopes : array, shape (batch_size, n_slopes) or (n_slopes,)
            Measured slopes of frame t, in arcsec.

        Returns
        -------
        array, the same shape
            The predicted slopes in arcsec, a fresh array that later steps do not change.
        """

    @abc.abstractmethod
    def get_state(self):
        """A copy of everything :meth:`step` changes, for :meth:`set_state`."""

    @abc.abstractmethod
    def set_state(self, state):
        """Restore a state returned by :meth:`get_state` (same batch size)."""

    @abc.abstractmethod
    def flop_per_frame(self):
        """FLOP of one step of one sequence, 2 per multiply-accumulate (the paper's convention)."""

    def _start_batch(self, batch_size):
        """Check and set ``batch_size`` (for :meth:`reset`); return it as an int."""
        self.batch_size = checked_batch_size(batch_size)
        return self.batch_size

    def _frame(self, slopes, dtype=None):
        """One frame as (batch_size, n_slopes), and whether it came as (n_slopes,).

        Raises
        ------
        ValueError
            If the frame does not match the batch set by :meth:`reset`.
        """
        slopes = np.asarray(slopes, dtype=dtype)
        squeeze = slopes.ndim == 1
        frame = slopes.reshape(1, -1) if squeeze else slopes
        if frame.shape != (self.batch_size, self.n_slopes):
            raise ValueError(f"slopes have shape {slopes.shape}; expected ({self.batch_size}, {self.n_slopes}) "
                             f"after reset({self.batch_size})")
        return frame, squeeze


def checked_batch_size(batch_size):
    """``batch_size`` as an int, or a ValueError naming it when it is not a positive integer."""
    if isinstance(batch_size, bool) or int(batch_size) != batch_size or int(batch_size) < 1:
        raise ValueError(f"batch_size = {batch_size!r} must be a positive integer")
    return int(batch_size)


def concrete_subclasses(root):
    """Every concrete subclass of ``root`` defined so far, ``"module.ClassName"`` to the class."""
    found, stack = {}, list(root.__subclasses__())
    while stack:
        cls = stack.pop(0)
        stack.extend(cls.__subclasses__())
        if not inspect.isabstract(cls):
            found[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return found


def predictor_classes():
    """Every concrete :class:`StreamingPredictor` subclass defined so far, by qualified name.

    Returns
    -------
    dict of str to type
        ``"module.ClassName"`` to the class, in definition order.
    """
    return concrete_subclasses(StreamingPredictor)


class History:
    """The regressor ``[s_t, s_{t-1}, ..., s_{t-n+1}, 1]`` of every sequence of a batch.

    Parameters
    ----------
    batch_size : int
        Sequences.
    n_history : int
        Frames held, newest first.
    n_slopes : int
        Slopes per frame.
    dtype : numpy dtype
        Precision of the buffer.

    Attributes
    ----------
    values : numpy.ndarray, shape (batch_size, n_history * n_slopes + 1)
        The regressor; zeros (and the constant 1) before the first frame.
    """

    def __init__(self, batch_size, n_history, n_slopes, dtype=np.float32):
        self.n_history, self.n_slopes = int(n_history), int(n_slopes)
        self.values = np.zeros((int(batch_size), self.n_history * self.n_slopes + 1), dtype)
        self.values[:, -1] = 1.0

    def push(self, frame):
        """Shift every row by one frame and put ``frame`` (batch_size, n_slopes) first."""
        m = self.n_slopes
        self.values[:, m:self.n_history * m] = self.values[:, :(self.n_history - 1) * m].copy()
        self.values[:, :m] = frame
        return self.values
