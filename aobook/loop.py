"""The open-loop AO correction with latency, and the simulation driver.

Open loop: the WFS always sees the uncorrected phase. With unit gain and throughput the
DM at frame t takes the shape reconstructed from the slopes applied at frame t,

``phi_DM(t) = F C s_applied(t)``,

where ``s_applied(t) = s(t)`` in the zero-delay loop, ``s(t - k)`` with a latency of k
frames, or a predictor's estimate of ``s(t)`` made from ``s(1) .. s(t - k)``. The residual
``phi(t) - phi_DM(t)`` is measured by its RMS over the pupil with piston removed, in nm.

The driver :func:`simulate` streams sequences in chunks: atmosphere, WFS, then every
requested loop from the same phase, so memory stays bounded for any number of
sequences.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from aobook.atmosphere import phase_frames
from aobook.dm import DeformableMirror, control_matrix, interaction_matrix
from aobook.long_runs import tilt_phase, vibration_angles
from aobook.metrics import quadrature_excess
from aobook.wfs import PHASE_WAVELENGTH, ShackHartmann, n_slopes, pupil_mask

__all__ = [
    "OpenLoopAO",
    "SimulationResult",
    "as_system",
    "bandwidth_error",
    "check_memory",
    "delayed",
    "mean_wfe",
    "rad_to_nm",
    "simulate",
    "simulate_chunk",
]

#: Phase in rad at 500 nm to optical path in nm.
rad_to_nm = PHASE_WAVELENGTH * 1e9 / (2 * np.pi)


def delayed(slopes, latency_frames):
    """Slopes applied at each frame by a loop of ``latency_frames`` frames of delay.

    Parameters
    ----------
    slopes : numpy.ndarray, shape (..., n_frames, n_slopes)
        Measured slopes.
    latency_frames : int
        Delay k >= 0; frame t receives ``slopes[..., t - k, :]``.

    Returns
    -------
    numpy.ndarray
        Same shape; the first k frames, which have no measurement yet, are NaN.
    """
    k = int(latency_frames)
    if k < 0:
        raise ValueError(f"latency_frames = {latency_frames} must be >= 0")
    out = np.full_like(slopes, np.nan)
    if k < slopes.shape[-2]:
        out[..., k:, :] = slopes[..., : slopes.shape[-2] - k, :]
    return out


class OpenLoopAO:
    """WFS, DM and reconstructor of the open-loop SCAO system.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The system.
    device : str, optional
        Device of the WFS FFTs.
    science_mask : numpy.ndarray of bool, shape (n_pupil, n_pupil), optional
        Pupil pixels over which the residual is measured; by default the telescope's
        annulus (``pupil_mask(config) > 0.5``), as Soapy's science camera measures it.

    Attributes
    ----------
    wfs : aobook.wfs.ShackHartmann
    dm : aobook.dm.DeformableMirror
    interaction : numpy.ndarray, shape (n_slopes, n_actuators)
        Poked interaction matrix (arcsec per unit command).
    control : numpy.ndarray, shape (n_actuators, n_slopes)
        Truncated-SVD control matrix.
    n_modes : int
        Singular modes kept in the control matrix.
    mask : numpy.ndarray of bool, shape (n_pupil, n_pupil)
        Pupil pixels over which the residual is measured.
    """

    def __init__(self, config, device="cpu", science_mask=None):
        self.config = config
        self.wfs = ShackHartmann(config, device=device)
        self.dm = DeformableMirror(config)
        self.interaction = interaction_matrix(self.wfs, self.dm)
        self.control, self.n_modes = control_matrix(self.interaction, config.svd_conditioning)
        self.mask = pupil_mask(config) > 0.5
        if science_mask is not None:
            science_mask = np.asarray(science_mask, dtype=bool)
            if science_mask.shape != self.mask.shape or not science_mask.any():
                raise ValueError(f"science_mask must be a non-empty boolean array of shape {self.mask.shape} "
                                 f"(n_pupil, n_pupil); got shape {science_mask.shape}")
            self.mask = science_mask
        basis = self.dm.influence[:, self.mask].astype(float)
        self._basis = basis - basis.mean(axis=1, keepdims=True)  # piston-free F, (n_act, n_pix)
        self._gram = self._basis @ self._basis.T

    def _pupil_terms(self, phase):
        """Piston-free ||phi||^2 and F phi per frame, for the residual in Gram form."""
        values = np.asarray(phase)[..., self.mask].astype(float)
        values -= values.mean(axis=-1, keepdims=True)
        return np.einsum("...p,...p->...", values, values), values @ self._basis.T

    def wfe(self, phase, applied_slopes):
        """RMS residual wavefront error in nm, piston removed, over the pupil.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., n_pupil, n_pupil)
            Phase in rad at 500 nm.
        applied_slopes : numpy.ndarray or dict of numpy.ndarray, shape (..., n_slopes)
            Slopes (arcsec) the DM is driven with at each frame; NaN gives NaN. A dict
            gives one result per key from a single pass over the phase.

        Returns
        -------
        numpy.ndarray of shape (...) or dict of them
            RMS WFE in nm.
        """
        norm2, proj = self._pupil_terms(phase)
        n_pix = self.mask.sum()
        many = isinstance(applied_slopes, dict)
        results = {}
        for name, slopes in (applied_slopes.items() if many else [(None, applied_slopes)]):
            c = np.asarray(slopes, dtype=float) @ self.control.T
            # ||phi - F^T c||^2 = ||phi||^2 - 2 c.(F phi) + c^T G c
            res2 = norm2 - 2 * np.einsum("...a,...a->...", c, proj) + np.einsum(
                "...a,ab,...b->...", c, self._gram, c)
            results[name] = np.sqrt(np.maximum(res2, 0.0) / n_pix) * rad_to_nm
        return results if many else results[None]

    def residual(self, phase, applied_slopes):
        """Residual phase ``phi - F C s`` over the pupil (rad at 500 nm), piston removed.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., n_pupil, n_pupil)
        applied_slopes : numpy.ndarray, shape (..., n_slopes)

        Returns
        -------
        numpy.ndarray, shape (..., n_pupil, n_pupil)
            Zero outside the pupil.
        """
        res = np.asarray(phase) - self.dm.surface(np.asarray(applied_slopes) @ self.control.T)
        inside = res[..., self.mask]
        out = np.zeros_like(res)
        out[..., self.mask] = inside - inside.mean(axis=-1, keepdims=True)
        return out


@dataclass
class SimulationResult:
    """WFE time series and slopes of a simulation.

    Attributes
    ----------
    wfe : dict of str to numpy.ndarray, shape (n_sequences, n_frames)
        RMS WFE in nm of each loop, e.g. ``"latency 0"``, ``"latency 1"``, or a
        predictor's name.
    slopes : numpy.ndarray, shape (n_sequences, n_frames, n_slopes), float32
        Measured (noisy) slopes in arcsec.
    slope_error : dict of str to dict of str to numpy.ndarray, shape (n_sequences, n_frames)
        ``slope_error[reference][loop]``: RMS over the slopes (arcsec) of the difference
        between what each loop applies at a frame and the reference slopes of that frame
        (``simulate(slope_references=...)``); NaN on frames a loop has not reached.
    """

    wfe: dict = field(default_factory=dict)
    slopes: np.ndarray = None
    slope_error: dict = field(default_factory=dict)


def mean_wfe(wfe, start_frame=0):
    """Mean RMS WFE (nm) over sequences and over frames from ``start_frame`` on, ignoring NaN.

    Raises
    ------
    ValueError
        If no finite value is left to average (no sequences, ``start_frame`` at or past
        the last frame, or only frames before the loop's first correction), naming
        ``start_frame`` and its range.
    """
    wfe = np.asarray(wfe)
    n_frames = wfe.shape[-1] if wfe.ndim else 0
    if not 0 <= int(start_frame) < max(n_frames, 1) or not np.isfinite(wfe[..., start_frame:]).any():
        raise ValueError(f"start_frame = {start_frame} leaves nothing to average: allowed 0 to "
                         f"{n_frames - 1} for {n_frames} frames, with at least one corrected frame "
                         f"in {wfe.shape[0] if wfe.ndim > 1 else 0} sequences")
    return float(np.nanmean(wfe[..., start_frame:]))


def bandwidth_error(wfe_delayed, wfe_zero, start_frame=0):
    """``sqrt(<WFE_delayed>^2 - <WFE_0>^2)`` in nm from two WFE series (nm)."""
    return quadrature_excess(mean_wfe(wfe_delayed, start_frame), mean_wfe(wfe_zero, start_frame))


def simulate_chunk(wfs, profile, n_sequences, n_frames, seed_sequence, wind_speed=None,
                   wind_direction=None, vibrations=()):
    """Phase and measured slopes of one chunk of sequences: the one simulation path.

    Both :func:`simulate` and the training-set generator
    (:func:`aobook.datasets.generate_slopes`) call this.

    Parameters
    ----------
    wfs : aobook.wfs.ShackHartmann
        The WFS (its configuration also gives the pupil grid and frame rate).
    profile : aobook.atmosphere.LayerProfile
        The turbulence.
    n_sequences, n_frames : int
        Chunk size and sequence length.
    seed_sequence : numpy.random.SeedSequence
        Seeds the phase screens and, independently, the WFS noise.
    wind_speed, wind_direction : array_like, optional
        As for :func:`aobook.atmosphere.phase_frames`.
    vibrations : sequence of aobook.long_runs.Vibration
        The telescope's tip-tilt lines, added to the phase (their phases and wander drawn
        from a third, independent seed of ``seed_sequence``); none by default.

    Returns
    -------
    phase : numpy.ndarray, shape (n_sequences, n_frames, n_pupil, n_pupil)
        Phase in rad at 500 nm.
    slopes : numpy.ndarray, shape (n_sequences, n_frames, n_slopes)
        Slopes in arcsec.
    """
    phase_seed, noise_seed = seed_sequence.generate_state(2)
    phase = phase_frames(profile, wfs.config, n_sequences, n_frames, seed=int(phase_seed),
                         wind_speed=wind_speed, wind_direction=wind_direction)
    if vibrations:
        rng = np.random.default_rng(int(seed_sequence.generate_state(5)[4]))
        phase = phase + tilt_phase(vibration_angles(vibrations, n_sequences, n_frames, wfs.config.frame_rate, rng),
                                   wfs.config)
    generator = torch.Generator(device=wfs.device).manual_seed(int(noise_seed))
    return phase, wfs.measure(phase, generator=generator)


def as_system(system):
    """An :class:`OpenLoopAO` from a configuration, or the prepared system itself.

    Parameters
    ----------
    system : aobook.config.SystemConfig or OpenLoopAO
        A configuration (the system is built: WFS, DM, interaction and control
        matrices), or a prepared system, reused with its own configuration.
    """
    return system if isinstance(system, OpenLoopAO) else OpenLoopAO(system)


def _n_slopes(system):
    """Slopes per frame of a configuration or a prepared system."""
    return system.wfs.n_slopes if isinstance(system, OpenLoopAO) else n_slopes(system)


def check_memory(n_bytes, what):
    """Refuse, before any work, arrays that cannot fit in this machine's physical memory.

    Parameters
    ----------
    n_bytes : int
        Bytes the arrays would take.
    what : str
        What they hold, named with the parameters that set their size.

    Raises
    ------
    ValueError
        Naming ``what``, the size needed and the memory there is.
    """
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):          # no sysconf (Windows): nothing to compare with
        return
    if n_bytes > total:
        raise ValueError(f"{what} would need {n_bytes / 2**30:,.1f} GiB of memory, more than this machine's "
                         f"{total / 2**30:,.1f} GiB; run fewer sequences or frames at a time")


def simulate(system, profile, n_sequences, n_frames, seed=0, latencies=(0, 1, 2), predictors=None,
             chunk_sequences=16, progress=True, wind_speed=None, wind_direction=None, slope_references=None):
    """Simulate open-loop sequences and the WFE of several loops from the same phase.

    Parameters
    ----------
    system : aobook.config.SystemConfig or OpenLoopAO
        The system's configuration, or a prepared system (to reuse its interaction
        matrix across runs; :func:`as_system`).
    profile : aobook.atmosphere.LayerProfile
        The turbulence.
    n_sequences, n_frames : int
        Number and length of the sequences.
    seed : int
        Seed of the whole run; chunk c draws from ``SeedSequence(seed).spawn``.
    latencies : sequence of int
        Loops with this many frames of delay (0 = zero-delay) to evaluate.
    predictors : dict of str to callable, optional
        ``name -> f(slopes) -> applied slopes``: ``f`` takes measured slopes of shape
        (b, n_frames, n_slopes) and returns the slopes the DM applies at each frame.
    system : OpenLoopAO, optional
        A prepared system (to reuse its interaction matrix); built from ``config``
        otherwise.
    chunk_sequences : int
        Sequences per chunk (part of what a seed reproduces).
    progress : bool
        Show a tqdm bar.
    wind_speed, wind_direction : array_like, optional
        Per-sequence or per-frame winds, as for :func:`aobook.atmosphere.phase_frames`
        (sliced per chunk along the first axis when they have one).
    slope_references : dict of str to callable, optional
        ``name -> g(phase, slopes) -> reference slopes`` of shape (b, n_frames, n_slopes)
        in arcsec, e.g. the measured slopes themselves or an ideal WFS's
        (:class:`aobook.wfs.IdealWFS`); every loop's RMS slope error against each is
        returned in ``slope_error``.

    Returns
    -------
    SimulationResult
    """
    for name, value in (("n_sequences", n_sequences), ("n_frames", n_frames), ("chunk_sequences", chunk_sequences)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} = {value!r} must be an integer >= 1")
    predictors = predictors or {}
    slope_references = slope_references or {}
    n_loops = len(latencies) + len(predictors)
    check_memory(n_sequences * n_frames * (4 * _n_slopes(system) + 8 * n_loops * (1 + len(slope_references))),
                 f"n_sequences = {n_sequences} x n_frames = {n_frames} (slopes and the WFE of {n_loops} loops)")
    system = as_system(system)
    n_chunks = -(-n_sequences // chunk_sequences)
    children = np.random.SeedSequence(seed).spawn(n_chunks)
    result = SimulationResult(wfe={}, slopes=np.empty((n_sequences, n_frames, system.wfs.n_slopes),
                                                      np.float32))
    names = [f"latency {k}" for k in latencies] + list(predictors)
    for name in names:
        result.wfe[name] = np.empty((n_sequences, n_frames))
    result.slope_error = {ref: {name: np.empty((n_sequences, n_frames)) for name in names}
                          for ref in slope_references}
    bar = tqdm(total=n_sequences, desc="simulating", unit="seq", disable=not progress)
    for c, child in enumerate(children):
        lo, hi = c * chunk_sequences, min((c + 1) * chunk_sequences, n_sequences)
        phase, slopes = simulate_chunk(system.wfs, profile, hi - lo, n_frames, child,
                                       _chunk(wind_speed, lo, hi), _chunk(wind_direction, lo, hi))
        applied = {f"latency {k}": delayed(slopes, k) for k in latencies}
        applied.update({name: f(slopes) for name, f in predictors.items()})
        for name, value in system.wfe(phase, applied).items():
            result.wfe[name][lo:hi] = value
        for ref, reference in slope_references.items():
            target = reference(phase, slopes)
            for name, value in applied.items():
                result.slope_error[ref][name][lo:hi] = np.sqrt(np.mean((value - target) ** 2, axis=-1))
        result.slopes[lo:hi] = slopes
        bar.update(hi - lo)
    bar.close()
    return result


def _chunk(value, lo, hi):
    if value is None or np.ndim(value) == 0:
        return value
    return np.asarray(value)[lo:hi]
