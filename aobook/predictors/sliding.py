"""A linear predictor refitted on its own recent telemetry: the LMMSE filter as a telescope runs it.

:class:`SlidingLinearPredictor` is the ridge LMMSE filter of
:class:`~aobook.predictors.LinearPredictor` fitted, as it runs, on the last
``window_frames`` frames it has measured, and refitted every ``refit_every`` frames
(Guyon & Males 2017; van Kooten et al. 2021 on Keck). Nothing is simulated: it needs no
training set and no model of the atmosphere, only time to gather telemetry, and it
follows a wind that changes as fast as its window allows.

Each fit shrinks the weights towards persistence rather than towards zero and fits no
constant (the slopes are zero-mean; their mean over a few seconds is turbulence): with
little telemetry the filter stays near the delayed loop instead of near no correction.
The normal equations of the window are kept up to date block by block: at each refit the
rows of the frames measured since the last one are added and those that left the window
subtracted, ``2 n_new d^2`` FLOP for ``d = n_history n_slopes + 1`` regressors, and one
``d x d`` solve follows. Before the first refit (until ``refit_every`` frames have been
measured) it applies persistence, the delayed loop. Every sequence of a batch has its own
window and weights.
"""

from __future__ import annotations

import numpy as np

from aobook.predictors.base import StreamingPredictor
from aobook.predictors.linear import persistence, ridge_solve

__all__ = ["SlidingLinearPredictor"]


class SlidingLinearPredictor(StreamingPredictor):
    """Ridge LMMSE filter refitted every ``refit_every`` frames on the last ``window_frames`` of its own input.

    Parameters
    ----------
    n_slopes : int
        Slopes per frame.
    n_history : int
        Past frames per prediction.
    latency_frames : int
        Prediction horizon L (frames).
    ridge : float
        Tikhonov weight relative to the mean diagonal of the window's Gram matrix (as
        :meth:`~aobook.predictors.LinearPredictor.fit`), towards persistence.
    window_frames : int
        Frames of telemetry each fit reads (the most recent ones); at least ``refit_every``.
    refit_every : int
        Frames between fits.
    metadata : dict, optional
        How the constants were chosen.

    Attributes
    ----------
    n_fits : int
        Fits made since the last :meth:`reset`.
    """

    def __init__(self, n_slopes=72, n_history=3, latency_frames=1, ridge=1e-3, window_frames=1500, refit_every=150,
                 metadata=None):
        for name, value in (("n_slopes", n_slopes), ("n_history", n_history), ("latency_frames", latency_frames),
                            ("window_frames", window_frames), ("refit_every", refit_every)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} = {value!r} must be an integer >= 1")
        if not ridge >= 0.0:
            raise ValueError(f"ridge = {ridge!r} must be >= 0")
        if window_frames < refit_every:
            raise ValueError(f"window_frames = {window_frames} must be >= refit_every = {refit_every}: the frames "
                             f"between two fits would never be fitted")
        self.n_slopes, self.n_history, self.latency_frames = int(n_slopes), int(n_history), int(latency_frames)
        self.ridge, self.window_frames, self.refit_every = float(ridge), int(window_frames), int(refit_every)
        self.n_features = self.n_history * self.n_slopes + 1
        # the slopes a fit needs: the window's targets and the history behind its first one
        self._capacity = self.window_frames + self.refit_every + self.n_history + self.latency_frames
        self.metadata = {"kind": "ridge LMMSE refitted on a sliding window of its own telemetry",
                         "n_history": self.n_history, "latency_frames": self.latency_frames, "ridge": self.ridge,
                         "window_frames": self.window_frames, "refit_every": self.refit_every,
                         **dict(metadata or {})}
        self.reset(1)

    def reset(self, batch_size=1):
        """Empty the window and return to persistence for ``batch_size`` new sequences."""
        b = self._start_batch(batch_size)
        self._buffer = np.zeros((b, self._capacity, self.n_slopes))
        self._gram = np.zeros((b, self.n_features, self.n_features))
        self._cross = np.zeros((b, self.n_features, self.n_slopes))
        self._weights = None
        self._t = 0                     # frames measured
        self._added = self._removed = self.n_history - 1 + self.latency_frames    # first target not yet in / out
        self.n_fits = 0

    def _rows(self, first, stop):
        """Regressors and targets of the target frames ``first`` to ``stop`` (absolute), from the buffer."""
        targets = np.arange(first, stop)
        now = targets - self.latency_frames
        cap = self._capacity
        x = np.concatenate([self._buffer[:, (now - lag) % cap] for lag in range(self.n_history)]
                           + [np.ones((self.batch_size, len(targets), 1))], axis=-1)
        return x, self._buffer[:, targets % cap]

    def _refit(self):
        stop = self._t                                       # every frame measured is a target now
        x, y = self._rows(self._added, stop)
        self._gram += np.einsum("bri,brj->bij", x, x)
        self._cross += np.einsum("bri,brj->bij", x, y)
        self._added = stop
        keep_from = max(self._removed, stop - self.window_frames)
        if keep_from > self._removed:
            x, y = self._rows(self._removed, keep_from)
            self._gram -= np.einsum("bri,brj->bij", x, x)
            self._cross -= np.einsum("bri,brj->bij", x, y)
            self._removed = keep_from
        prior = persistence(self.n_history, self.n_slopes)
        self._weights = np.stack([ridge_solve(g, c, self.ridge, towards=prior, constant=False)
                                  for g, c in zip(self._gram, self._cross)])
        self.n_fits += 1

    def step(self, slopes):
        """Measure frame t, refit when due, and predict frame ``t + latency_frames`` (arcsec)."""
        frame, squeeze = self._frame(slopes, dtype=np.float64)
        self._buffer[:, self._t % self._capacity] = frame
        self._t += 1
        if self._t % self.refit_every == 0 and self._t > self._added:
            self._refit()
        if self._weights is None:
            out = frame.copy()
        else:
            lags = [(self._t - 1 - lag) % self._capacity for lag in range(self.n_history)]
            x = np.concatenate([self._buffer[:, lags].reshape(self.batch_size, -1),
                                np.ones((self.batch_size, 1))], axis=1)
            out = np.einsum("bi,bij->bj", x, self._weights)
        return out[0] if squeeze else out

    def get_state(self):
        """A copy of the window, its normal equations, the weights and the counters."""
        return {"buffer": self._buffer.copy(), "gram": self._gram.copy(), "cross": self._cross.copy(),
                "weights": None if self._weights is None else self._weights.copy(), "t": self._t,
                "added": self._added, "removed": self._removed, "n_fits": self.n_fits}

    def set_state(self, state):
        """Restore a state from :meth:`get_state`."""
        if state["buffer"].shape != self._buffer.shape:
            raise ValueError(f"state has a buffer of shape {state['buffer'].shape}; expected {self._buffer.shape}")
        self._buffer, self._gram, self._cross = (state[k].copy() for k in ("buffer", "gram", "cross"))
        self._weights = None if state["weights"] is None else state["weights"].copy()
        self._t, self._added, self._removed = int(state["t"]), int(state["added"]), int(state["removed"])
        self.n_fits = int(state["n_fits"])

    def flop_per_frame(self):
        """FLOP of one step, 2 per multiply-accumulate, the fits spread over the frames between them.

        The prediction (``2 d n_slopes``); per fit, the rows of ``refit_every`` frames
        added and as many removed (``2 x 2 refit_every d (d + n_slopes)``) and a Cholesky-type
        solve (``d^3 / 3 + 2 d^2 n_slopes``), divided by ``refit_every``.
        """
        d, n = self.n_features, self.n_slopes
        fit = 4 * self.refit_every * d * (d + n) + d ** 3 // 3 + 2 * d * d * n
        return 2 * d * n + fit // self.refit_every
