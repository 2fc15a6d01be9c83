"""Linear (LMMSE) slope predictors: the yardsticks every network is judged against.

A linear predictor of ``k`` frames ahead from ``n`` past frames is one matrix,

``s_{t+k} ~ W^T [s_t, s_{t-1}, ..., s_{t-n+1}, 1]``,

fitted by ridge least squares on slope sequences: the linear minimum-mean-square-error
(LMMSE) predictor of the statistics those sequences hold. Two fits serve as reference
lines wherever a predictor is scored (:mod:`aobook.baselines` fits them):

- **wind-known**: fitted on sequences with the test's own wind, the bound of what
  knowing the atmosphere buys a linear filter;
- **wind-blind**: fitted on the random-wind recipe the network is trained on (10-15 m/s,
  0-360 deg, time-reversed copies), what a linear filter reaches without that knowledge.

A network that learns nothing beyond second-order statistics averaged over winds lands
on the wind-blind line; the paper's claim is that an LSTM does better.

The history length ``n`` and the ridge are chosen on a validation split of the fitting
sequences (:meth:`LinearPredictor.select`) and recorded in ``metadata``.

The **EOF** predictor of Guyon & Males (2017) is the same regression regularised by
truncation instead of a ridge: the least-squares solution restricted to the
``n_modes`` leading principal directions of the history (the right singular vectors
of the history matrix, the empirical orthogonal functions). ``fit(..., n_modes=k)`` and
``select(..., n_modes=(...))`` give it; the streaming filter is the same matrix.
"""

from __future__ import annotations

import numpy as np

from aobook.predictors.base import History, StreamingPredictor

__all__ = ["LinearPredictor", "lagged_rows", "normal_equations", "persistence", "ridge_solve"]

#: Sequences per block when accumulating the normal equations (bounded memory).
_BLOCK = 256


def _check_slopes(slopes, n_history, latency_frames):
    slopes = np.asarray(slopes)
    if slopes.ndim != 3:
        raise ValueError(f"slopes have shape {slopes.shape}; expected (n_sequences, n_frames, n_slopes)")
    if slopes.shape[0] < 1:
        raise ValueError("slopes hold no sequences (n_sequences = 0); a fit needs at least one")
    if slopes.shape[1] < n_history + latency_frames:
        raise ValueError(f"sequences of {slopes.shape[1]} frames are too short for n_history = {n_history} "
                         f"and latency_frames = {latency_frames} (need n_frames >= {n_history + latency_frames})")
    return slopes


def lagged_rows(block, n_history, latency_frames, first_target):
    """Regressors ``[s_t, ..., s_{t-n+1}, 1]`` and targets ``s_{t+k}`` of a block of sequences."""
    n_seq, n_time, n_slopes = block.shape
    targets = np.arange(first_target, n_time)
    now = targets - latency_frames
    rows = np.concatenate([block[:, now - lag] for lag in range(n_history)]
                          + [np.ones((n_seq, len(targets), 1))], axis=-1)
    return rows.reshape(-1, n_history * n_slopes + 1), block[:, targets].reshape(-1, n_slopes)


def normal_equations(slopes, n_history, latency_frames, first_target=None):
    """``X^T X``, ``X^T Y`` and the row count, in float64, accumulated block by block."""
    first_target = n_history - 1 + latency_frames if first_target is None else first_target
    n_slopes = slopes.shape[-1]
    n_feat = n_history * n_slopes + 1
    gram, cross, n_rows = np.zeros((n_feat, n_feat)), np.zeros((n_feat, n_slopes)), 0
    for lo in range(0, slopes.shape[0], _BLOCK):
        x, y = lagged_rows(np.asarray(slopes[lo:lo + _BLOCK], dtype=np.float64), n_history, latency_frames,
                       first_target)
        gram += x.T @ x
        cross += x.T @ y
        n_rows += len(x)
    return gram, cross, n_rows


def ridge_solve(gram, cross, ridge, towards=None, constant=True):
    """Ridge solution; ``ridge`` is relative to the mean diagonal of the slope block of ``gram``.

    ``towards`` (weights of the slope rows, ``(n - 1, n_slopes)``) is what the ridge
    shrinks the slope rows to instead of zero, e.g. :func:`persistence`. With
    ``constant=False`` the constant's weight is zero (the slopes are zero-mean), which a
    fit on a few seconds of telemetry needs: their mean over so short a time is turbulence.
    """
    n = len(gram)
    penalty = ridge * np.trace(gram[:-1, :-1]) / (n - 1)
    keep = n if constant else n - 1
    prior = np.zeros((keep, cross.shape[1]))
    if towards is not None:
        prior[:n - 1] = towards
    g = gram[:keep, :keep]
    diagonal = np.r_[np.full(n - 1, penalty), np.zeros(keep - (n - 1))]     # the constant is not shrunk
    weights = prior + np.linalg.solve(g + np.diag(diagonal), cross[:keep] - g @ prior)
    return weights if constant else np.vstack([weights, np.zeros((1, cross.shape[1]))])


def persistence(n_history, n_slopes):
    """The slope rows of the persistence filter ``s_{t+L} = s_t``, ``(n_history * n_slopes, n_slopes)``."""
    rows = np.zeros((n_history * n_slopes, n_slopes))
    rows[:n_slopes] = np.eye(n_slopes)
    return rows


def _centred(gram, cross):
    """The slope block of ``X^T X`` and ``X^T Y`` about their means, and the means.

    ``gram``'s last row and column belong to the constant regressor, so they hold the
    row count and the sums of the regressors (and ``cross``'s last row the sums of the
    targets).
    """
    n_rows = gram[-1, -1]
    mean_x, mean_y = gram[:-1, -1] / n_rows, cross[-1] / n_rows
    return (gram[:-1, :-1] - n_rows * np.outer(mean_x, mean_x), cross[:-1] - n_rows * np.outer(mean_x, mean_y),
            mean_x, mean_y)


def _solve_truncated(gram, cross, n_modes, basis=None):
    """Least squares on the ``n_modes`` leading EOFs of the centred history; the constant restores the means.

    ``basis`` (eigenvalues and eigenvectors of the centred slope block, largest first)
    may be passed to reuse one decomposition over several truncations.
    """
    gram_c, cross_c, mean_x, mean_y = _centred(gram, cross)
    values, vectors = basis if basis is not None else _eofs(gram_c)
    k = int(n_modes)
    if not 1 <= k <= len(values):
        raise ValueError(f"n_modes = {n_modes!r} must be in [1, {len(values)}] (history frames x slopes)")
    lead = vectors[:, :k]
    w = lead @ ((lead.T @ cross_c) / values[:k, None])
    return np.vstack([w, mean_y - mean_x @ w])


def _eofs(gram_c):
    """Eigenvalues and eigenvectors of a centred Gram matrix, largest first, eigenvalues floored above zero."""
    values, vectors = np.linalg.eigh(gram_c)
    order = np.argsort(values)[::-1]
    values = np.maximum(values[order], values.max() * 1e-12)
    return values, vectors[:, order]


class LinearPredictor(StreamingPredictor):
    """Ridge LMMSE predictor of ``s_{t+L}`` from the ``n_history`` last frames, streaming.

    Build one with :meth:`fit` or :meth:`select`. It is a
    :class:`~aobook.predictors.base.StreamingPredictor`, so it plugs into
    :func:`~aobook.predictors.streaming.predict_sequences`, the loop and the benchmarks.
    Frames before the first measurement count as zero slopes (the state is zeroed at
    the start of each sequence, as the LSTM's is).

    Parameters
    ----------
    weights : numpy.ndarray, shape (n_history * n_slopes + 1, n_slopes)
        Rows for ``s_t``, ``s_{t-1}``, ... (``n_slopes`` each), then the constant.
    n_history : int
        Past frames read per prediction.
    latency_frames : int
        Prediction horizon L in frames.
    metadata : dict, optional
        How the weights were fitted (ridge, sequences, selection table, ...).
    dtype : {"float32", "float64"}
        Arithmetic precision of :meth:`step`.

    Attributes
    ----------
    n_slopes : int
    batch_size : int
        Sequences in the current batch (set by :meth:`reset`).
    """

    def __init__(self, weights, n_history, latency_frames=1, metadata=None, dtype="float32"):
        if dtype not in ("float32", "float64"):
            raise ValueError(f"dtype = {dtype!r}; allowed: 'float32', 'float64'")
        weights = np.asarray(weights, dtype=np.float64)
        self.n_history = int(n_history)
        self.latency_frames = int(latency_frames)
        if self.n_history < 1:
            raise ValueError(f"n_history = {n_history!r} must be an integer >= 1")
        if self.latency_frames < 1:
            raise ValueError(f"latency_frames = {latency_frames!r} must be an integer >= 1")
        if weights.ndim != 2 or weights.shape[0] != self.n_history * weights.shape[1] + 1:
            raise ValueError(f"weights have shape {weights.shape}; expected (n_history * n_slopes + 1, n_slopes) "
                             f"with n_history = {self.n_history}")
        self.n_slopes = weights.shape[1]
        self.weights = weights
        self.metadata = dict(metadata or {})
        self._dtype = np.dtype(dtype)
        self._w = weights.astype(self._dtype)
        self.reset(1)

    @classmethod
    def fit(cls, slopes, n_history=5, latency_frames=1, ridge=1e-4, dtype="float32", n_modes=None):
        """Fit by ridge least squares, or by truncation to the leading EOFs, on slope sequences.

        Parameters
        ----------
        slopes : array, shape (n_sequences, n_frames, n_slopes)
            Fitting sequences in arcsec (a memory map is read block by block). Every
            frame from ``n_history - 1 + latency_frames`` on is a target.
        n_history : int
            Past frames per prediction.
        latency_frames : int
            Horizon in frames.
        ridge : float
            Tikhonov weight relative to the mean diagonal of the slopes' Gram matrix
            (1e-4: a light touch that only tames the near-null directions).
        dtype : {"float32", "float64"}
            Precision of :meth:`step`.
        n_modes : int, optional
            The EOF predictor (Guyon & Males 2017): least squares restricted to the
            ``n_modes`` leading principal directions of the centred history
            (``n_history * n_slopes`` at most) instead of the ridge, which is then
            ignored.

        Returns
        -------
        LinearPredictor
        """
        if not ridge >= 0.0:
            raise ValueError(f"ridge = {ridge!r} must be >= 0")
        slopes = _check_slopes(slopes, int(n_history), int(latency_frames))
        gram, cross, n_rows = normal_equations(slopes, int(n_history), int(latency_frames))
        meta = {"n_history": int(n_history), "latency_frames": int(latency_frames),
                "n_sequences": int(slopes.shape[0]), "n_frames": int(slopes.shape[1]), "n_rows": int(n_rows)}
        if n_modes is None:
            meta["ridge"] = float(ridge)
            return cls(ridge_solve(gram, cross, ridge), n_history, latency_frames, meta, dtype)
        meta["n_modes"] = int(n_modes)
        return cls(_solve_truncated(gram, cross, n_modes), n_history, latency_frames, meta, dtype)

    @classmethod
    def select(cls, slopes, histories=(1, 2, 3, 5, 8), ridges=(1e-6, 1e-4, 1e-2), latency_frames=1,
               val_fraction=0.2, seed=0, dtype="float32", n_modes=None):
        """Choose the history and the regularisation on a validation split, then refit on everything.

        Every candidate is fitted on the same training sequences with the same targets
        (the frames from ``max(histories) - 1 + latency_frames`` on) and scored by its
        one-step MSE on the held-out sequences; the best pair is refitted on all of
        ``slopes``.

        Parameters
        ----------
        slopes : array, shape (n_sequences, n_frames, n_slopes)
            Fitting sequences in arcsec; at least two.
        histories : sequence of int
            Candidate history lengths.
        ridges : sequence of float
            Candidate relative ridges.
        latency_frames : int
            Horizon in frames.
        val_fraction : float
            Fraction of the sequences held out, in (0, 1).
        seed : int
            Seed of the split.
        dtype : {"float32", "float64"}
            Precision of :meth:`step`.
        n_modes : sequence of int, optional
            Select the EOF predictor instead: candidate numbers of leading EOFs kept,
            each used with every history it fits in (``ridges`` are then ignored).

        Returns
        -------
        LinearPredictor
            Its ``metadata["selection"]`` lists every candidate's validation MSE
            (arcsec^2).
        """
        histories = sorted({int(n) for n in histories})
        if not histories or histories[0] < 1:
            raise ValueError(f"histories = {histories!r} must be one or more integers >= 1")
        if not ridges or any(not r >= 0.0 for r in ridges):
            raise ValueError(f"ridges = {ridges!r} must be one or more numbers >= 0")
        if not 0.0 < val_fraction < 1.0:
            raise ValueError(f"val_fraction = {val_fraction!r} must be in (0, 1)")
        n_max = histories[-1]
        slopes = _check_slopes(slopes, n_max, int(latency_frames))
        n_seq = slopes.shape[0]
        n_val = int(round(val_fraction * n_seq))
        if not 1 <= n_val < n_seq:
            raise ValueError(f"cannot split {n_seq} sequences with val_fraction = {val_fraction}: "
                             f"both sides need at least one")
        order = np.random.default_rng(seed).permutation(n_seq)
        val_idx, train_idx = np.sort(order[:n_val]), np.sort(order[n_val:])
        first = n_max - 1 + int(latency_frames)
        gram, cross, _ = normal_equations(slopes[train_idx], n_max, int(latency_frames), first)
        x_val, y_val = lagged_rows(np.asarray(slopes[val_idx], dtype=np.float64), n_max, int(latency_frames), first)
        n_slopes = slopes.shape[-1]
        if n_modes is not None and (not len(n_modes) or any(int(k) < 1 for k in n_modes)):
            raise ValueError(f"n_modes = {n_modes!r} must be one or more integers >= 1")
        table = []
        for n in histories:
            cols = np.r_[np.arange(n * n_slopes), n_max * n_slopes]     # the first n frames and the constant
            sub_gram, sub_cross = gram[np.ix_(cols, cols)], cross[cols]
            if n_modes is None:
                candidates = [({"ridge": float(r)}, ridge_solve(sub_gram, sub_cross, r)) for r in ridges]
            else:
                basis = _eofs(_centred(sub_gram, sub_cross)[0])
                candidates = [({"n_modes": int(k)}, _solve_truncated(sub_gram, sub_cross, k, basis))
                              for k in sorted({int(k) for k in n_modes}) if k <= n * n_slopes]
            for params, w in candidates:
                mse = float(np.mean((x_val[:, cols] @ w - y_val) ** 2))
                table.append({"n_history": n, **params, "val_mse": mse})
        if not table:
            raise ValueError(f"n_modes = {n_modes!r}: none fits in histories {histories} of {n_slopes} slopes")
        best = min(table, key=lambda row: row["val_mse"])
        model = cls.fit(slopes, best["n_history"], latency_frames, best.get("ridge", 0.0), dtype,
                        n_modes=best.get("n_modes"))
        model.metadata.update(selection=table, val_fraction=val_fraction, split_seed=seed,
                              val_mse=best["val_mse"])
        return model

    def flop_per_frame(self):
        """FLOP of one prediction, 2 per multiply-accumulate (the paper's convention)."""
        return 2 * self.weights.shape[0] * self.n_slopes

    def reset(self, batch_size=1):
        """Zero the history for a new batch of sequences (call at every sequence start)."""
        b = self._start_batch(batch_size)
        self._history = History(b, self.n_history, self.n_slopes, self._dtype)
        self._y = np.zeros((b, self.n_slopes), self._dtype)

    def step(self, slopes):
        """Read the measured frame t and predict ``s_{t + latency_frames}`` (arcsec).

        Parameters
        ----------
        slopes : numpy.ndarray, shape (batch, n_slopes) or (n_slopes,)

        Returns
        -------
        numpy.ndarray, the same shape, a fresh array
        """
        x, squeeze = self._frame(slopes)
        np.matmul(self._history.push(x), self._w, out=self._y)
        return (self._y[0] if squeeze else self._y).copy()

    def get_state(self):
        """A copy of the history buffer."""
        return self._history.values.copy()

    def set_state(self, state):
        """Restore a history returned by :meth:`get_state` (same batch size)."""
        self._history.values[...] = state
