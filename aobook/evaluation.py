"""Predictors scored in the loop: one protocol for the command line, the studies and the chapters.

:func:`score_predictors` runs the paper's test protocol on one scenario: unseen
sequences, the zero-delay and delayed loops, and every given streaming predictor
applied from the same phase and the same measured slopes, with the means taken after a
cut-off frame. :class:`LoopScores` holds the per-frame means and standard errors (the
paper's figures), the means after the cut-off with the standard error over sequences,
``sigma_pred`` and ``sigma_BW``, and :meth:`LoopScores.paired` compares two loops by the
standard error of their per-sequence difference, which is far smaller than either
loop's own spread because both see the same turbulence.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from aobook.loop import as_system, simulate
from aobook.metrics import paired_difference, quadrature_excess, stabilisation_frame, standard_error
from aobook.predictors.streaming import predict_sequences
from aobook.wfs import IdealWFS

__all__ = ["LoopScores", "check_protocol", "score_predictors"]


def _nanmean_frames(values):
    """Per-frame mean over sequences, NaN (without numpy's warning) where no loop has a value."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=0)


def check_protocol(n_sequences, n_frames, start_frame, latency_frames=1, names=None):
    """Refuse a test protocol whose means would be empty or NaN, naming the parameter.

    Parameters
    ----------
    n_sequences : int
        Test sequences; at least 1 (2 for a standard error).
    n_frames : int
        Frames per sequence; more than ``latency_frames``, so that a delayed or
        predicted frame exists.
    start_frame : int
        First frame of the means (the cut-off); in ``[latency_frames, n_frames - 1]``,
        so that every loop has a value on every frame it averages.
    latency_frames : int
        The delay of the loop (frames).
    names : dict of str to str, optional
        How the caller calls each parameter, e.g. ``{"n_sequences": "--sequences"}`` for
        a command line, so that the message names what the user typed.
    """
    label = {key: key for key in ("n_sequences", "n_frames", "start_frame")} | dict(names or {})
    for key, value in (("n_sequences", n_sequences), ("n_frames", n_frames), ("start_frame", start_frame)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{label[key]} = {value!r} must be an integer")
    if n_sequences < 1:
        raise ValueError(f"{label['n_sequences']} = {n_sequences} must be >= 1: a mean over zero sequences "
                         f"is empty")
    if n_frames <= latency_frames:
        raise ValueError(f"{label['n_frames']} = {n_frames} must be > {latency_frames} (the latency in frames): "
                         f"with fewer frames no delayed or predicted frame exists")
    if not latency_frames <= start_frame <= n_frames - 1:
        raise ValueError(f"{label['start_frame']} = {start_frame} must be in [{latency_frames}, {n_frames - 1}] "
                         f"(the latency to the last frame): outside it the means are empty or include frames "
                         f"that have no correction yet")


@dataclass
class LoopScores:
    """The loops of one scenario, scored after a cut-off frame.

    Attributes
    ----------
    wfe : dict of str to numpy.ndarray, shape (n_sequences, n_frames)
        RMS WFE in nm of every loop: ``"zero-delay"``, ``"delayed"`` and each predictor.
    start_frame : int
        First frame of the means.
    latency_frames : int
        Delay of the delayed loop and horizon of the predictors.
    slope_error : dict of str to dict of str to numpy.ndarray, optional
        ``slope_error[reference][loop]``, shape (n_sequences, n_frames): RMS over the 72
        slopes (mas) of what the loop applies at a frame against the reference slopes of
        that frame, ``"measured"`` (the WFS's zero-delay measurement) or ``"ideal"`` (the
        ideal Zernike WFS, :class:`aobook.wfs.IdealWFS`). Its square is the networks'
        training metric.
    """

    wfe: dict
    start_frame: int
    latency_frames: int
    slope_error: dict = None

    def per_sequence(self, name):
        """Mean WFE (nm) of each sequence over the frames from ``start_frame`` on."""
        return np.mean(self.wfe[name][:, self.start_frame:], axis=1)

    def mean(self, name):
        """Mean WFE (nm) over sequences and frames from the cut-off on."""
        return float(np.mean(self.per_sequence(name)))

    def sem(self, name):
        """Standard error (nm) of :meth:`mean`, over sequences (:func:`aobook.metrics.standard_error`)."""
        return standard_error(self.per_sequence(name))

    def sigma(self, name):
        """``sqrt(<WFE_name>^2 - <WFE_0>^2)`` in nm, 0 where the loop beats zero delay.

        ``sigma("delayed")`` is the bandwidth error sigma_BW, a predictor's is its
        sigma_pred (:func:`aobook.metrics.quadrature_excess`).
        """
        return quadrature_excess(self.mean(name), self.mean("zero-delay"))

    def paired(self, name, reference):
        """Mean of ``name - reference`` per sequence (nm) and its standard error (nm)."""
        return paired_difference(self.per_sequence(name), self.per_sequence(reference))

    def slope_error_mean(self, reference, name, minus=None):
        """Mean RMS slope error (mas) of loop ``name`` against ``reference``, over sequences and
        frames from the cut-off on, and its standard error over sequences.

        With ``minus``, the mean per-sequence difference from that loop's error and its
        standard error (paired, as :meth:`paired`).
        """
        values = np.mean(self.slope_error[reference][name][:, self.start_frame:], axis=1)
        if minus is not None:
            values = values - np.mean(self.slope_error[reference][minus][:, self.start_frame:], axis=1)
        return float(np.mean(values)), standard_error(values)

    def summary(self):
        """A JSON-serialisable record of every loop and every pair of loops.

        ``loops[name]`` holds the mean (nm), its standard error, sigma, sigma / sigma_BW,
        the per-frame means and standard errors, the mean of each sequence after the
        cut-off (so that a loop added later can be paired with this one) and the
        stabilisation frame (of its
        ratio to the zero-delay loop's WFE on the same sequences, which cancels the
        turbulence's own fluctuation from frame to frame; :func:`metrics.stabilisation_frame`);
        ``paired["a - b"]`` the mean per-sequence difference of two loops and its
        standard error (nm), for every ordered pair; with slope errors,
        ``slope_error_mas[reference][name]`` their mean and standard error after the cut-off,
        the paired difference from the zero-delay loop's and the per-frame means (mas).
        """
        sigma_bw = self.sigma("delayed")
        loops = {}
        for name, wfe in self.wfe.items():
            finite = np.isfinite(wfe)
            counts = finite.sum(axis=0)                      # frames no loop has reached are NaN
            curve = np.where(counts > 0, np.where(finite, wfe, 0.0).sum(axis=0) / np.maximum(counts, 1), np.nan)
            loops[name] = {
                "mean_nm": self.mean(name), "sem_nm": self.sem(name), "sigma_nm": self.sigma(name),
                "sigma_over_sigma_bw": self.sigma(name) / sigma_bw if sigma_bw > 0 else None,
                "per_frame_mean_nm": [None if not np.isfinite(v) else round(float(v), 3) for v in curve],
                "per_frame_sem_nm": [None if not (np.isfinite(v) and c > 1) else round(float(v), 3)
                                     for v, c in zip(standard_error(wfe), counts)],
                "per_sequence_mean_nm": [round(float(v), 4) for v in self.per_sequence(name)],
                "stabilisation_frame": stabilisation_frame(wfe / self.wfe["zero-delay"])}
        paired = {f"{a} - {b}": list(self.paired(a, b)) for a in self.wfe for b in self.wfe if a != b}
        out = {"start_frame": self.start_frame, "latency_frames": self.latency_frames, "paired": paired,
               "n_sequences": int(next(iter(self.wfe.values())).shape[0]),
               "n_frames": int(next(iter(self.wfe.values())).shape[1]), "sigma_bw_nm": sigma_bw, "loops": loops}
        if self.slope_error:
            out["slope_error_mas"] = {
                reference: {name: {"mean_mas": mean, "sem_mas": sem,
                                   "minus_zero_delay_mas": list(self.slope_error_mean(reference, name,
                                                                                      minus="zero-delay")),
                                   "per_frame_mean_mas": [None if not np.isfinite(v) else round(float(v), 4)
                                                          for v in _nanmean_frames(values)]}
                            for name, values in errors.items()
                            for mean, sem in [self.slope_error_mean(reference, name)]}
                for reference, errors in self.slope_error.items()}
        return out


def score_predictors(system, profile, predictors, n_sequences=1000, n_frames=100, seed=2026, start_frame=30,
                     latency_frames=1, progress=False, wind_speed=None, wind_direction=None, slope_errors=False):
    """The paper's test protocol for one scenario: every loop on the same unseen sequences.

    Parameters
    ----------
    system : aobook.config.SystemConfig or aobook.loop.OpenLoopAO
        The test's system, or a prepared one reused across scenarios
        (:func:`aobook.loop.as_system`).
    profile : aobook.atmosphere.LayerProfile
        The turbulence and its wind.
    predictors : dict of str to predictor
        Streaming predictors (``reset``/``step``, e.g. a
        :class:`~aobook.predictors.streaming.StreamingLSTM` or a
        :class:`~aobook.predictors.linear.LinearPredictor`) or :class:`LSTMPredictor`
        modules; each must predict ``latency_frames`` ahead.
    n_sequences, n_frames : int
        Test sequences and their length (the paper: 1,000 of 100).
    seed : int
        Seed of the test set (never a training seed).
    start_frame : int
        First frame of the means (the paper's cut-off; 30 for sigma_pred).
    latency_frames : int
        Delay of the delayed loop.
    progress : bool
        Show a tqdm bar.
    wind_speed, wind_direction : array_like, optional
        Per-sequence or per-frame winds, as for :func:`aobook.loop.simulate`.
    slope_errors : bool
        Also score every loop's RMS slope error against the measured slopes and
        against the ideal Zernike WFS (modes 2-36) of each frame (``LoopScores.slope_error``).

    Returns
    -------
    LoopScores
    """
    check_protocol(n_sequences, n_frames, start_frame, latency_frames)
    for name, predictor in predictors.items():
        if predictor.latency_frames != latency_frames:
            raise ValueError(f"predictor {name!r} predicts {predictor.latency_frames} frames ahead, "
                             f"the test has latency_frames = {latency_frames}")
    system = as_system(system)
    references = {}
    if slope_errors:
        ideal = IdealWFS(system.config)
        references = {"measured": lambda phase, slopes: slopes, "ideal": lambda phase, slopes: ideal.measure(phase)}
    result = simulate(system, profile, n_sequences, n_frames, seed=seed, latencies=(0, latency_frames),
                      progress=progress, wind_speed=wind_speed, wind_direction=wind_direction,
                      predictors={name: (lambda s, p=p: predict_sequences(p, s)) for name, p in predictors.items()},
                      slope_references=references)
    loop_names = {"zero-delay": "latency 0", "delayed": f"latency {latency_frames}", **{n: n for n in predictors}}
    wfe = {name: result.wfe[key] for name, key in loop_names.items()}
    slope_error = {ref: {name: 1e3 * errors[key] for name, key in loop_names.items()}
                   for ref, errors in result.slope_error.items()}
    return LoopScores(wfe=wfe, start_frame=start_frame, latency_frames=latency_frames, slope_error=slope_error or None)
