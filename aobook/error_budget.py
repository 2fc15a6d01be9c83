"""The error budget of the open loop: each term of the residual from a run that isolates it.

The residual of a loop of latency L at frame t is ``phi_t - F C s_(t-L)``, with ``F`` the
DM's influence functions, ``C`` the control matrix and ``s`` the measured slopes. Write
``Pi`` for the least-squares fit of the influence functions over the science pupil
(:meth:`aobook.dm.DeformableMirror.fit`), ``s0`` for the noise-free WFS and
``n = s - s0(phi)`` for the noise the sensor adds. The residual is the sum of five terms,

- **fitting** ``phi_t - Pi phi_t``: what no DM command removes;
- **reconstruction** ``Pi phi_t - F C s0(Pi phi_t)``: the part of the phase the DM could
  fit that the loop does not, with no noise and nothing outside the DM's range: the
  modes the WFS does not see or the conditioning drops, and the centroider's gain error;
- **temporal** ``F C (s0(Pi phi_t) - s0(Pi phi_(t-L)))``: the change of that part over the
  latency, the bandwidth error without noise or aliasing in it;
- **aliasing** ``-F C (s0(phi_(t-L)) - s0(Pi phi_(t-L)))``: what the phase outside the DM's
  range adds to the slopes, folded into the modes the loop controls;
- **noise** ``-F C n_(t-L)``: photon and read noise through the centroider, at the loop's
  own phase,

exactly, whatever the centroider's nonlinearity. The fitting term lies outside the DM's
range and the others inside it, and the noise is independent of the phase, so those
pairs add in quadrature; the others need not. :func:`error_budget` measures every term
and every cross term, so that the loop's mean square WFE is their sum to rounding.

A predictive loop applies ``p_t``, the predictor's estimate of ``s_t`` from the slopes
up to ``t - L``. Its residual splits into the fitting, reconstruction and aliasing terms
(the aliasing at frame t) and one more, **prediction** ``-F C (p_t - s0(phi_t))``: how far
the prediction misses the noise-free slopes of the frame it is applied at. It takes the
place of the temporal and noise terms, so that the budget shows what a predictor
removes (the sum of those two) and what it adds.

Every term is an RMS over the science pupil with piston removed, in nm, from the mean
square over frames and sequences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aobook.atmosphere import phase_frames
from aobook.evaluation import check_protocol
from aobook.loop import as_system, rad_to_nm
from aobook.predictors import predict_sequences
from aobook.wfs import ShackHartmann

__all__ = ["PREDICTIVE_TERMS", "TERMS", "ErrorBudget", "error_budget"]

#: The terms of the budget, in the order they are listed.
TERMS = ("fitting", "reconstruction", "temporal", "aliasing", "noise")
#: The terms of a predictive loop's budget.
PREDICTIVE_TERMS = ("fitting", "reconstruction", "aliasing", "prediction")


@dataclass(frozen=True)
class ErrorBudget:
    """The terms of one loop's error, their cross terms and the loop's WFE.

    Parameters
    ----------
    terms : dict of str to float
        Each of :data:`TERMS` (:data:`PREDICTIVE_TERMS` for a predictive loop): its RMS
        over the pupil (nm).
    cross_nm2 : dict of (str, str) to float
        Twice the mean inner product of each pair of terms over the pupil (nm^2), so that
        ``sum(t**2) + sum(cross_nm2) = loop_nm**2``.
    loop_nm : float
        RMS WFE of the loop itself (the noisy WFS, the latency), from the same phase.
    latency_frames : int
    n_frames_scored : int
        Frames (over all sequences) the mean squares are taken over.
    """

    terms: dict
    cross_nm2: dict
    loop_nm: float
    latency_frames: int
    n_frames_scored: int

    @property
    def quadrature_sum_nm(self):
        """The terms added in quadrature, without their cross terms (nm)."""
        return float(np.sqrt(sum(value ** 2 for value in self.terms.values())))

    @property
    def closure(self):
        """The quadrature sum over the loop's WFE, minus 1: what the cross terms are worth."""
        return self.quadrature_sum_nm / self.loop_nm - 1


def error_budget(system, profile, n_sequences, n_frames, seed=0, latency_frames=1, start_frame=None,
                 predictor=None):
    """Measure the error budget of the open loop of latency ``latency_frames`` on one atmosphere.

    Parameters
    ----------
    system : aobook.config.SystemConfig or aobook.loop.OpenLoopAO
        The system; its configuration gives the WFS, its noise and magnitude.
    profile : aobook.atmosphere.LayerProfile
        The turbulence.
    n_sequences, n_frames : int
        Sequences of phase simulated, and frames in each.
    seed : int
        Seed of the phase and of the noise.
    latency_frames : int
        Frames of delay of the loop (0: the zero-delay loop, whose temporal term is 0).
    start_frame : int, optional
        First frame scored (default ``latency_frames``, the first frame with a measurement).
    predictor : StreamingPredictor or LSTMPredictor, optional
        Score the predictive loop instead, which applies this predictor's estimate of each
        frame's slopes (:func:`aobook.predictors.predict_sequences`); it must predict
        ``latency_frames`` ahead.

    Returns
    -------
    ErrorBudget
    """
    start_frame = latency_frames if start_frame is None else int(start_frame)
    check_protocol(n_sequences, n_frames, start_frame, latency_frames)
    if predictor is not None and predictor.latency_frames != latency_frames:
        raise ValueError(f"predictor predicts {predictor.latency_frames} frame(s) ahead; latency_frames = "
                         f"{latency_frames}")
    system = as_system(system)
    config, mask = system.config, system.mask
    phase = np.asarray(phase_frames(profile, config, n_sequences, n_frames, seed=seed), dtype=np.float32)
    fitted = system.dm.surface(system.dm.fit(phase, mask))          # Pi phi on the whole grid
    clean_wfs = ShackHartmann(config.replace(noise=False))
    clean = clean_wfs.measure(phase).astype(np.float64)
    clean_fitted = clean_wfs.measure(fitted).astype(np.float64)
    noisy = system.wfs.measure(phase, seed=seed + 1).astype(np.float64)
    now = slice(start_frame, None)
    before = slice(start_frame - latency_frames, n_frames - latency_frames)

    def pupil(frames):
        """Pupil values of phase frames (rad), piston removed: (n_scored, n_pixels)."""
        values = np.asarray(frames, dtype=np.float64)[..., mask].reshape(-1, mask.sum())
        return values - values.mean(axis=1, keepdims=True)

    def dm(slopes):
        """Pupil values of the DM shape the loop makes of ``slopes``."""
        return pupil(system.dm.surface(slopes @ system.control.T))

    phase_now = pupil(phase[:, now])
    vectors = {"fitting": phase_now - pupil(fitted[:, now]),
               "reconstruction": pupil(fitted[:, now]) - dm(clean_fitted[:, now])}
    if predictor is None:
        vectors.update(temporal=dm(clean_fitted[:, now] - clean_fitted[:, before]),
                       aliasing=-dm(clean[:, before] - clean_fitted[:, before]),
                       noise=-dm(noisy[:, before] - clean[:, before]))
        applied = noisy[:, before]
    else:
        applied = predict_sequences(predictor, noisy).astype(np.float64)[:, now]
        vectors.update(aliasing=-dm(clean[:, now] - clean_fitted[:, now]), prediction=-dm(applied - clean[:, now]))
    loop = phase_now - dm(applied)
    names = list(vectors)

    def mean_product(a, b):
        return float(np.mean(np.einsum("fp,fp->f", a, b) / mask.sum())) * rad_to_nm ** 2

    terms = {name: float(np.sqrt(mean_product(vectors[name], vectors[name]))) for name in names}
    cross = {(a, b): 2 * mean_product(vectors[a], vectors[b]) for i, a in enumerate(names) for b in names[i + 1:]}
    return ErrorBudget(terms, cross, float(np.sqrt(mean_product(loop, loop))), int(latency_frames), len(loop))
