"""The closed loop: the WFS measures the residual, a controller drives the DM, L frames later.

Frame t of a closed loop, batched over sequences:

1. the DM holds ``a_t = u_{t-L}``, the command computed L frames earlier (zero, a flat
   DM, before the first one);
2. the WFS measures the residual phase ``phi_t - F_true a_t``, with its photon and read
   noise and its TCoG, giving the residual slopes ``s_t``;
3. the science path sees the same residual, scored as the RMS WFE over the pupil with
   piston removed (nm), as in the open loop (:class:`aobook.loop.OpenLoopAO`);
4. the controller (:mod:`aobook.controllers`) reads ``s_t`` and returns ``u_t``.

L = 1 is the loop that computes a command from frame t's measurement and applies it
during frame t + 1, the latency of the open-loop "delayed" loop; Soapy's ``loopDelay``
counts the frames beyond that, so L = 1 + ``loopDelay``. A closed loop has no L = 0.

``F_true`` is the DM the light meets; the controller keeps the model it was calibrated
with (the interaction matrix D and the control matrix M of the nominal DM), so that a
DM gain error or a misregistration (:meth:`aobook.dm.DeformableMirror.misregistered`)
is a model error of the controller, not of the simulation.

:func:`score_controllers` runs the test protocol of :func:`aobook.evaluation.score_predictors`
for closed-loop controllers: every controller, and the open-loop zero-delay and delayed
loops, on the same phase (the same seeds give the open-loop studies' phase), each
controller with the same noise draws. :func:`integrator_rejection` is the error
transfer function of the integrator with L frames of delay, and :func:`tune_gain` picks
a controller's gain on sequences apart from the test, as an operator does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from aobook.controllers import DataDrivenController, Integrator, controlled_modes
from aobook.evaluation import LoopScores, check_protocol
from aobook.loop import _chunk, as_system, check_memory, delayed, rad_to_nm, simulate_chunk
from aobook.wfs import IdealWFS

__all__ = ["INTEGRATOR_GAINS", "POLC_GAINS", "ClosedLoopAO", "ClosedLoopResult", "Identification", "close_loop",
           "effective_gain", "identify", "integrator_rejection", "run_closed_loop", "score_controllers",
           "sinusoid_rejection", "take_telemetry", "telemetry_kalman", "tune_gain", "tuned_controllers"]


def integrator_rejection(frequency, gain, latency_frames=1, frame_rate=150.0):
    """Error transfer function ``|E|^2`` of the integrator with L frames of delay.

    With ``u_t = u_{t-1} + g r_t``, ``a_t = u_{t-L}`` and ``r_t = phi_t - a_t`` (a perfect
    reconstructor, no noise), ``E(z) = r / phi = (1 - z^-1) / (1 - z^-1 + g z^-L)``.

    Parameters
    ----------
    frequency : array_like
        Temporal frequency (Hz), 0 to ``frame_rate / 2``.
    gain : float
        Loop gain g (the product of the controller's gain and the sensor's optical gain).
    latency_frames : int
        L >= 1.
    frame_rate : float
        Hz.

    Returns
    -------
    numpy.ndarray
        ``|E(exp(2 pi i f / frame_rate))|^2``: below 1 the loop rejects the turbulence,
        above 1 it amplifies it.
    """
    z_inv = np.exp(-2j * np.pi * np.asarray(frequency, dtype=float) / frame_rate)
    error = (1 - z_inv) / (1 - z_inv + gain * z_inv ** int(latency_frames))
    return np.abs(error) ** 2


def sinusoid_rejection(loop, make, frequencies, amplitude=0.5, mode=0, n_frames=120, settle_frames=60):
    """``|E(f)|^2`` measured through the whole loop: one DM mode driven as a sinusoid per frequency.

    The phase is ``amplitude cos(2 pi f t)`` times a unit-RMS DM shape (the command
    direction of the interaction matrix's singular mode ``mode``), so the DM can null it
    and what the loop leaves is its temporal rejection, through the real WFS, its TCoG
    and the control matrix. Use a noise-free configuration.

    Parameters
    ----------
    loop : ClosedLoopAO
    make : callable
        ``make() -> StreamingController``.
    frequencies : array_like
        Hz, below ``frame_rate / 2``.
    amplitude : float
        RMS phase of the mode at the crest (rad at 500 nm).
    mode : int
        Singular mode of the interaction matrix (0 is the best sensed).
    n_frames, settle_frames : int
        Frames run, and frames left out while the loop settles.

    Returns
    -------
    numpy.ndarray
        The residual's mean square over the driven one's, per frequency.
    """
    frequencies = np.asarray(frequencies, dtype=float)
    if not 0 <= settle_frames < n_frames - 1:
        raise ValueError(f"settle_frames = {settle_frames} must be in [0, n_frames - 2 = {n_frames - 2}]")
    direction = np.linalg.svd(loop.interaction, full_matrices=False)[2][mode]
    shape = loop.system.dm.surface(direction)
    scale = float(np.sqrt(np.mean(shape[loop.system.mask] ** 2)))      # rad RMS per unit command
    drive = amplitude * np.cos(2 * np.pi * frequencies[:, None] * np.arange(n_frames) / loop.config.frame_rate)
    phase = (drive[:, :, None, None] * (shape / scale)).astype(np.float32)
    applied, _ = close_loop(loop, phase, make(), torch.Generator().manual_seed(0))
    residual = drive - (applied @ direction) * scale
    tail = slice(settle_frames, None)
    return np.mean(residual[:, tail] ** 2, axis=1) / np.mean(drive[:, tail] ** 2, axis=1)


def effective_gain(frequencies, rejection, latency_frames=1, frame_rate=150.0, gains=np.linspace(0.05, 2.0, 391)):
    """The loop gain whose :func:`integrator_rejection` best fits measured ones (least squares in log).

    The integrator's gain times the sensor's optical gain: what the loop actually runs at.
    """
    log_measured = np.log(np.asarray(rejection, dtype=float))
    misfit = [np.sum((np.log(integrator_rejection(frequencies, g, latency_frames, frame_rate)) - log_measured) ** 2)
              for g in gains]
    return float(gains[int(np.argmin(misfit))])


class ClosedLoopAO:
    """A closed-loop SCAO system: the open-loop system's WFS and model, and the DM the light meets.

    Parameters
    ----------
    system : aobook.config.SystemConfig or aobook.loop.OpenLoopAO
        The system; its interaction and control matrices are the controllers' model.
    dm_gain : float
        True DM response relative to the calibrated one (1.0).
    misregistration : float or tuple of float
        Lateral shift (x, y) of the true DM against the WFS, in subapertures; a single
        value shifts it by that much along both axes.
    rotation : float
        Rotation of the true DM, in degrees.

    Attributes
    ----------
    system : aobook.loop.OpenLoopAO
    true_dm : aobook.dm.DeformableMirror
    model_error : dict
        The three parameters above.
    """

    def __init__(self, system, dm_gain=1.0, misregistration=(0.0, 0.0), rotation=0.0):
        self.system = as_system(system)
        shift = tuple(float(v) for v in np.broadcast_to(np.asarray(misregistration, float), (2,)))
        self.true_dm = self.system.dm.misregistered(gain=dm_gain, shift=shift, rotation=rotation)
        self.model_error = {"dm_gain": float(dm_gain), "misregistration": list(shift), "rotation": float(rotation)}
        mask = self.system.mask
        basis = self.true_dm.influence[:, mask].astype(float)
        self._basis = basis - basis.mean(axis=1, keepdims=True)
        self._gram = self._basis @ self._basis.T
        self._n_pix = int(mask.sum())

    @property
    def config(self):
        """The system's configuration."""
        return self.system.config

    @property
    def interaction(self):
        """The controllers' model D (the nominal DM's, poked through the WFS)."""
        return self.system.interaction

    @property
    def control(self):
        """The controllers' control matrix M."""
        return self.system.control

    def wfe(self, phase_terms, commands):
        """RMS WFE (nm) of ``phi - F_true a``, from :meth:`pupil_terms` of the phase and commands a."""
        norm2, proj = phase_terms
        res2 = norm2 - 2 * np.einsum("...a,...a->...", commands, proj) + np.einsum(
            "...a,ab,...b->...", commands, self._gram, commands)
        return np.sqrt(np.maximum(res2, 0.0) / self._n_pix) * rad_to_nm

    def pupil_terms(self, phase):
        """Piston-free ``||phi||^2`` and ``F_true phi`` over the pupil, for :meth:`wfe`."""
        values = np.asarray(phase)[..., self.system.mask].astype(float)
        values -= values.mean(axis=-1, keepdims=True)
        return np.einsum("...p,...p->...", values, values), values @ self._basis.T


class ClosedLoopResult:
    """WFE and, optionally, modal coefficients of every loop of one run.

    Attributes
    ----------
    wfe : dict of str to numpy.ndarray, shape (n_sequences, n_frames)
        RMS WFE (nm): ``"zero-delay"`` and ``"delayed"`` (open loop, the same phase) and
        each controller.
    modes : dict of str to numpy.ndarray, shape (n_sequences, n_frames, n_modes), or None
        Zernike coefficients (rad at 500 nm) of the residual of each controller, and of
        the turbulence under ``"turbulence"``.
    slopes : dict of str to numpy.ndarray, shape (n_sequences, n_frames, n_slopes), or None
        Residual slopes (arcsec) of each controller, the DM commands applied under
        ``"NAME commands"`` and the open-loop slopes of the same phase under
        ``"open loop"`` (when kept).
    """

    def __init__(self):
        self.wfe, self.modes, self.slopes = {}, None, None


def close_loop(loop, phase, controller, generator, probe=None):
    """Step one controller through phase frames in closed loop, batched over sequences.

    Parameters
    ----------
    loop : ClosedLoopAO
    phase : numpy.ndarray, shape (n_sequences, n_frames, n_pupil, n_pupil)
        The turbulence (rad at 500 nm), or any phase to correct.
    controller : aobook.controllers.StreamingController
        Reset here for ``n_sequences``.
    generator : torch.Generator
        The WFS noise.
    probe : numpy.ndarray, shape (n_sequences, n_frames, n_actuators), optional
        Added to the command the DM holds during each frame, for system identification
        (:meth:`aobook.controllers.DataDrivenController.fit`); the controller never sees
        it.

    Returns
    -------
    applied : numpy.ndarray, shape (n_sequences, n_frames, n_actuators)
        The command ``a_t = u_{t-L}`` (plus the probe) the DM holds during each frame
        (zero for t < L).
    slopes : numpy.ndarray, shape (n_sequences, n_frames, n_slopes), float32
        The residual slopes ``s_t`` (arcsec) the controller read.
    """
    n_seq, n_frames = phase.shape[:2]
    latency, n_act = controller.latency_frames, loop.true_dm.n_actuators
    controller.reset(n_seq)
    applied = np.zeros((n_seq, n_frames, n_act)) if probe is None else np.array(probe, dtype=float)
    slopes = np.empty((n_seq, n_frames, loop.system.wfs.n_slopes), np.float32)
    for t in range(n_frames):
        slopes[:, t] = loop.system.wfs.measure(phase[:, t] - loop.true_dm.surface(applied[:, t]), generator=generator)
        command = controller.step(slopes[:, t])
        if t + latency < n_frames:
            applied[:, t + latency] += command
    return applied, slopes


def run_closed_loop(loop, profile, controllers, n_sequences, n_frames, seed=0, latency_frames=1,
                    chunk_sequences=64, progress=True, wind_speed=None, wind_direction=None, modes=None,
                    keep_slopes=False, probe_rms=0.0, vibrations=()):
    """Simulate closed-loop sequences for several controllers from the same phase.

    Parameters
    ----------
    loop : ClosedLoopAO
    profile : aobook.atmosphere.LayerProfile
    controllers : dict of str to aobook.controllers.StreamingController
        Each with ``latency_frames`` equal to ``latency_frames``; reset at every chunk.
    n_sequences, n_frames : int
    seed : int
        Seed of the run: chunk c's phase and open-loop noise are those of
        :func:`aobook.loop.simulate` with the same seed and ``chunk_sequences``; every
        controller draws its WFS noise from one further seed of the chunk, the same for all.
    latency_frames : int
        L >= 1 of the controllers and of the open-loop "delayed" loop.
    chunk_sequences : int
        Sequences stepped together (part of what a seed reproduces).
    progress : bool
    wind_speed, wind_direction : array_like, optional
        As for :func:`aobook.loop.simulate`.
    modes : tuple of int, optional
        Noll indices (2-36) whose Zernike coefficients to record, of the turbulence and
        of each controller's residual.
    keep_slopes : bool
        Also keep each controller's residual slopes and applied commands, and the
        open-loop slopes.
    probe_rms : float
        RMS per controlled mode (command units) of a white probe added to every
        controller's commands from frame L on (:func:`close_loop`), drawn from one more
        seed of each chunk, the same for every controller, and kept under ``"NAME probe"``
        with the slopes; 0: none.
    vibrations : sequence of aobook.long_runs.Vibration
        Tip-tilt lines of the telescope added to the turbulence's phase (drawn from one
        more seed of each chunk); the open-loop loops measure the same phase with the
        noise draws they have without them.

    Returns
    -------
    ClosedLoopResult
    """
    for name, value in (("n_sequences", n_sequences), ("n_frames", n_frames), ("chunk_sequences", chunk_sequences)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} = {value!r} must be an integer >= 1")
    if not controllers:
        raise ValueError("controllers is empty: give at least one closed-loop controller to run")
    for name, controller in controllers.items():
        if controller.latency_frames != latency_frames:
            raise ValueError(f"controller {name!r} has latency_frames = {controller.latency_frames}; "
                             f"the run has latency_frames = {latency_frames}")
    system = loop.system
    n_act, n_sl = system.dm.n_actuators, system.wfs.n_slopes
    chunk_bytes = min(chunk_sequences, n_sequences) * n_frames * system.config.n_pupil ** 2 * 4
    check_memory(2 * chunk_bytes + n_sequences * n_frames * 8 * (len(controllers) + 2) * (
        1 + (n_sl + n_act) * keep_slopes), f"n_sequences = {n_sequences} x n_frames = {n_frames} closed loop")
    result = ClosedLoopResult()
    names = ["zero-delay", "delayed", *controllers]
    result.wfe = {name: np.empty((n_sequences, n_frames)) for name in names}
    zernike = None
    if modes is not None:
        zernike = IdealWFS(system.config)
        first = 2
        index = np.asarray(modes, int) - first
        if index.min() < 0 or index.max() >= zernike.projection.shape[0]:
            raise ValueError(f"modes = {modes!r}: Noll indices must be in [2, {zernike.projection.shape[0] + 1}]")
        projection = zernike.projection[index]                                  # (n_modes, n_in_pupil)
        dm_modes = loop.true_dm.influence[:, zernike.mask] @ projection.T       # (n_act, n_modes)
        result.modes = {name: np.empty((n_sequences, n_frames, len(index)))
                        for name in ["turbulence", *controllers]}
    if keep_slopes:
        result.slopes = {"open loop": np.empty((n_sequences, n_frames, n_sl), np.float32)}
        for name in controllers:
            result.slopes[name] = np.empty((n_sequences, n_frames, n_sl), np.float32)
            result.slopes[f"{name} commands"] = np.empty((n_sequences, n_frames, n_act), np.float32)
            if probe_rms:
                result.slopes[f"{name} probe"] = np.empty((n_sequences, n_frames, n_act), np.float32)
    modes = controlled_modes(loop.control) if probe_rms else None
    children = np.random.SeedSequence(seed).spawn(-(-n_sequences // chunk_sequences))
    bar = tqdm(total=n_sequences * len(controllers), desc="closed loop", unit="seq", disable=not progress)
    for c, child in enumerate(children):
        lo, hi = c * chunk_sequences, min((c + 1) * chunk_sequences, n_sequences)
        b = hi - lo
        phase, open_slopes = simulate_chunk(system.wfs, profile, b, n_frames, child, _chunk(wind_speed, lo, hi),
                                            _chunk(wind_direction, lo, hi), vibrations=vibrations)
        for key, applied in (("zero-delay", open_slopes), ("delayed", delayed(open_slopes, latency_frames))):
            result.wfe[key][lo:hi] = system.wfe(phase, applied)
        terms = loop.pupil_terms(phase)
        if keep_slopes:
            result.slopes["open loop"][lo:hi] = open_slopes
        if zernike is not None:
            turbulence = phase[..., zernike.mask] @ projection.T
            result.modes["turbulence"][lo:hi] = turbulence
        noise_seed, probe_seed = (int(v) for v in child.generate_state(4)[2:])
        probe = None
        if probe_rms:
            probe = np.zeros((b, n_frames, n_act))
            probe[:, latency_frames:] = np.random.default_rng(probe_seed).normal(
                0.0, float(probe_rms), (b, n_frames - latency_frames, modes.shape[1])) @ modes.T
        for name, controller in controllers.items():
            generator = torch.Generator(device=system.wfs.device).manual_seed(noise_seed)
            applied, slopes = close_loop(loop, phase, controller, generator, probe)
            result.wfe[name][lo:hi] = loop.wfe(terms, applied)
            if zernike is not None:
                result.modes[name][lo:hi] = turbulence - applied @ dm_modes
            if keep_slopes:
                result.slopes[name][lo:hi] = slopes
                result.slopes[f"{name} commands"][lo:hi] = applied
                if probe is not None:
                    result.slopes[f"{name} probe"][lo:hi] = probe
            bar.update(b)
    bar.close()
    return result


def score_controllers(loop, profile, controllers, n_sequences=1000, n_frames=100, seed=2026, start_frame=30,
                      latency_frames=1, progress=False, wind_speed=None, wind_direction=None, vibrations=()):
    """The test protocol for closed-loop controllers: every one on the same unseen sequences.

    As :func:`aobook.evaluation.score_predictors`: the open-loop zero-delay and delayed
    loops and every controller from the same phase, means after ``start_frame``, paired
    standard errors from the per-sequence means; ``vibrations`` as for
    :func:`run_closed_loop`.

    Returns
    -------
    aobook.evaluation.LoopScores
        ``wfe`` holds ``"zero-delay"``, ``"delayed"`` and every controller.
    """
    check_protocol(n_sequences, n_frames, start_frame, latency_frames)
    run = run_closed_loop(loop, profile, controllers, n_sequences, n_frames, seed=seed,
                          latency_frames=latency_frames, progress=progress, wind_speed=wind_speed,
                          wind_direction=wind_direction, vibrations=vibrations)
    return LoopScores(wfe=run.wfe, start_frame=start_frame, latency_frames=latency_frames)


def tune_gain(make, loop, profile, gains, n_sequences=50, n_frames=100, seed=9001, start_frame=30,
              latency_frames=1, progress=False, vibrations=()):
    """The gain that gives a controller its lowest mean WFE on tuning sequences.

    Parameters
    ----------
    make : callable
        ``make(gain) -> StreamingController``.
    loop : ClosedLoopAO
    profile : aobook.atmosphere.LayerProfile
    gains : sequence of float
        The gains scanned, each in (0, 2].
    n_sequences, n_frames, seed, start_frame, latency_frames
        The tuning protocol; ``seed`` must not be the test's.
    progress : bool
    vibrations : sequence of aobook.long_runs.Vibration
        As for :func:`run_closed_loop`.

    Returns
    -------
    best : float
        The gain of the lowest mean WFE.
    scan : list of dict
        ``{"gain", "mean_nm", "sem_nm"}`` for every gain; a gain whose loop diverged
        (a non-finite WFE) has ``mean_nm`` None and is never chosen.
    """
    gains = [float(g) for g in gains]
    if not gains:
        raise ValueError("gains is empty: give at least one gain to scan")
    check_protocol(n_sequences, n_frames, start_frame, latency_frames)
    controllers = {f"{g:g}": make(g) for g in gains}
    scores = score_controllers(loop, profile, controllers, n_sequences, n_frames, seed=seed,
                               start_frame=start_frame, latency_frames=latency_frames, progress=progress,
                               vibrations=vibrations)
    scan = []
    for g in gains:
        mean = scores.mean(f"{g:g}")
        finite = bool(np.isfinite(mean))
        scan.append({"gain": g, "mean_nm": mean if finite else None,
                     "sem_nm": scores.sem(f"{g:g}") if finite else None})
    usable = [row for row in scan if row["mean_nm"] is not None]
    if not usable:
        raise ValueError(f"every gain of {gains} diverged on the tuning sequences")
    return min(usable, key=lambda row: row["mean_nm"])["gain"], scan


#: The integrator gains an operator scans: 0.1 to 1.5 (above, even L = 1 with the TCoG's
#: small-signal optical gain of about 1.4 is unstable).
INTEGRATOR_GAINS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5)

#: The POLC gains scanned, with or without a predictor: 1 applies each reconstruction as it is.
POLC_GAINS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def tuned_controllers(loop, profile, predictors=None, latency_frames=1, integrator_gains=INTEGRATOR_GAINS,
                      polc_gains=POLC_GAINS, integrator_gain=None, n_sequences=20, n_frames=100, seed=9001,
                      start_frame=30, progress=False, identification=None, vibrations=(), kalman_lines=None):
    """The integrator, POLC, POLC with each predictor and the controllers fitted on telemetry, each at its best gain.

    Parameters
    ----------
    loop : ClosedLoopAO
    profile : aobook.atmosphere.LayerProfile
        The tuning sequences' turbulence (the test's conditions: an operator tunes on the
        night's own turbulence, on frames apart from those scored).
    predictors : dict of str to aobook.predictors.StreamingPredictor, optional
        Each used inside POLC as ``"POLC + NAME"`` (a copy per gain).
    latency_frames : int
    integrator_gains, polc_gains : sequence of float
        The gains scanned.
    integrator_gain : float, optional
        Use this integrator gain instead of scanning.
    n_sequences, n_frames, seed, start_frame
        The tuning protocol (its seed is never a test seed).
    progress : bool
    identification : Identification, optional
        Also ``"data-driven"``: identified (:func:`identify`) on telemetry of the
        integrator at its chosen gain, then its own gain scanned over ``polc_gains``.
    vibrations : sequence of aobook.long_runs.Vibration
        In the tuning sequences and the telemetry (:func:`run_closed_loop`).
    kalman_lines : dict, optional
        Also ``"LQG + lines"``: POLC with the Kalman predictor with vibration lines
        identified on the same telemetry (:func:`telemetry_kalman`; ``{"n_lines": N,
        "contrasts": (...)}``), its gain scanned over ``polc_gains``. Needs
        ``identification``.

    Returns
    -------
    controllers : dict of str to StreamingController
        ``"integrator"``, ``"POLC"``, ``"POLC + NAME"``, ``"data-driven"`` and ``"LQG + lines"``.
    tuning : dict
        For each: the chosen ``gain`` and the ``scan`` (:func:`tune_gain`); for the
        data-driven controller also its identification's ``metadata``, for LQG with lines
        the contrasts' held-out scores and the Kalman predictor's ``metadata``.
    """
    import copy

    from aobook.controllers import POLC

    control, interaction = loop.control, loop.interaction
    makers = {"integrator": lambda g: Integrator(control, g, latency_frames),
              "POLC": lambda g: POLC(interaction, control, g, latency_frames)}
    for name, predictor in (predictors or {}).items():
        makers[f"POLC + {name}"] = (lambda g, p=predictor: POLC(interaction, control, g, latency_frames,
                                                                 predictor=copy.deepcopy(p)))
    controllers, tuning = {}, {}
    for name, make in makers.items():
        if name == "integrator" and integrator_gain is not None:
            best, scan = float(integrator_gain), None
        else:
            gains = integrator_gains if name == "integrator" else polc_gains
            best, scan = tune_gain(make, loop, profile, gains, n_sequences, n_frames, seed=seed,
                                   start_frame=start_frame, latency_frames=latency_frames, progress=progress,
                                   vibrations=vibrations)
        controllers[name] = make(best)
        tuning[name] = {"gain": best, "scan": scan}
    if kalman_lines and identification is None:
        raise ValueError("kalman_lines needs identification: the Kalman predictor with lines is identified on "
                         "the loop's telemetry")
    if identification is not None:
        telemetry = take_telemetry(loop, profile, latency_frames, tuning["integrator"]["gain"], identification,
                                   n_frames, progress, vibrations, start_frame)
        identified = identify(loop, telemetry, latency_frames, tuning["integrator"]["gain"], identification,
                              start_frame)
        best, scan = tune_gain(identified.with_gain, loop, profile, polc_gains, n_sequences, n_frames, seed=seed,
                               start_frame=start_frame, latency_frames=latency_frames, progress=progress,
                               vibrations=vibrations)
        controllers["data-driven"] = identified.with_gain(best)
        tuning["data-driven"] = {"gain": best, "scan": scan, "identification": dict(identified.metadata)}
        if kalman_lines:
            kalman, table = telemetry_kalman(loop, telemetry, profile, latency_frames, seed=identification.seed + 1,
                                             **kalman_lines)
            make = (lambda g: POLC(interaction, control, g, latency_frames, predictor=copy.deepcopy(kalman)))
            best, scan = tune_gain(make, loop, profile, polc_gains, n_sequences, n_frames, seed=seed,
                                   start_frame=start_frame, latency_frames=latency_frames, progress=progress,
                                   vibrations=vibrations)
            controllers["LQG + lines"] = make(best)
            tuning["LQG + lines"] = {"gain": best, "scan": scan, "contrasts": table, "kalman": dict(kalman.metadata)}
    return controllers, tuning


@dataclass(frozen=True)
class Identification:
    """How :func:`take_telemetry` takes telemetry and :func:`identify` fits the data-driven controller on it.

    Parameters
    ----------
    n_sequences : int
        Closed-loop telemetry sequences (each of the tuning protocol's frames; 300 of 100
        frames are 200 s at 150 Hz).
    probe_rms : float
        RMS of the white probe added to the commands per controlled mode, in command
        units (0.7 is about a tenth of the integrator's command RMS at 15 m/s and
        r0 = 0.16 m).
    n_history : int
        Frames of pseudo-open-loop modes the filter reads.
    ridge : float
        Ridge of the fits (:meth:`aobook.controllers.DataDrivenController.fit`).
    seed : int
        Seed of the telemetry's phase, noise and probe: apart from the tuning and test seeds.
    """

    n_sequences: int = 300
    probe_rms: float = 0.7
    n_history: int = 6
    ridge: float = 1e-3
    seed: int = 9002


def take_telemetry(loop, profile, latency_frames, integrator_gain, identification=Identification(), n_frames=100,
                   progress=False, vibrations=(), start_frame=30):
    """Telemetry of the integrator with a probe in its commands (:func:`run_closed_loop`, slopes kept).

    Parameters
    ----------
    loop : ClosedLoopAO
        The loop as it is, model error included: the telemetry is the night's own.
    profile : aobook.atmosphere.LayerProfile
    latency_frames : int
    integrator_gain : float
        The gain of the integrator that runs while the telemetry is taken.
    identification : Identification
        Its sequences, probe and seed.
    n_frames : int
        Frames of each telemetry sequence.
    progress : bool
    vibrations : sequence of aobook.long_runs.Vibration
        The telescope's vibrations, in the telemetry as on the night.
    start_frame : int
        The first frame of the means taken of the telemetry: a protocol that leaves no
        frame after it is refused before any is simulated.

    Returns
    -------
    ClosedLoopResult
        Under ``"integrator"``, ``"integrator commands"`` and ``"integrator probe"``.
    """
    check_protocol(identification.n_sequences, n_frames, start_frame, latency_frames,
                   names={"n_sequences": "identification.n_sequences"})
    integrator = {"integrator": Integrator(loop.control, integrator_gain, latency_frames)}
    return run_closed_loop(loop, profile, integrator, identification.n_sequences, n_frames,
                           seed=identification.seed, latency_frames=latency_frames, progress=progress,
                           keep_slopes=True, probe_rms=identification.probe_rms, vibrations=vibrations)


def identify(loop, telemetry, latency_frames, integrator_gain, identification=Identification(), start_frame=30):
    """The data-driven controller fitted on the probed integrator's telemetry.

    Parameters
    ----------
    loop : ClosedLoopAO
    telemetry : ClosedLoopResult
        From :func:`take_telemetry` with these ``latency_frames``, ``integrator_gain`` and
        ``identification``.
    latency_frames : int
    integrator_gain : float
        The gain of the integrator that ran while the telemetry was taken.
    identification : Identification
    start_frame : int
        The first frame of ``telemetry_wfe_nm``.

    Returns
    -------
    aobook.controllers.DataDrivenController
        At gain 1; ``metadata`` adds ``telemetry_wfe_nm``, the mean WFE of the probed
        integrator from ``start_frame`` on (what taking the telemetry costs), and the
        identification's parameters.
    """
    wfe = telemetry.wfe["integrator"]
    check_protocol(wfe.shape[0], wfe.shape[1], start_frame, latency_frames)
    controller = DataDrivenController.fit(loop.control, telemetry.slopes["integrator"],
                                          telemetry.slopes["integrator commands"],
                                          telemetry.slopes["integrator probe"], latency_frames,
                                          n_history=identification.n_history, ridge=identification.ridge)
    controller.identification.update({
        "telemetry_wfe_nm": float(np.mean(wfe[:, start_frame:])),
        "integrator_gain": float(integrator_gain),
        **{f"identification_{key}": value for key, value in dataclasses.asdict(identification).items()}})
    return controller


def telemetry_kalman(loop, telemetry, profile, latency_frames, n_lines, contrasts, seed=0, held_out=1 / 3,
                     start_frame=10):
    """The Kalman predictor with vibration lines of the pseudo-open-loop slopes of closed-loop telemetry.

    The pseudo-open-loop slopes ``s_t + D a_t`` are rebuilt from the residual slopes and
    the commands the DM held (probe included) with the loop's own interaction matrix, as
    POLC rebuilds them. :meth:`aobook.predictors.KalmanPredictor.fit` identifies on them
    the KL modes, each mode's AR(2) and up to ``n_lines`` lines per mode; the noise is the
    sensor model's (:func:`aobook.wfs.slope_noise_covariance`). The least line contrast
    is the one of ``contrasts`` whose filter, fitted on the first sequences, best predicts
    the last ``held_out`` of them (MSE against the next measured pseudo-open-loop slopes
    from ``start_frame`` on); the filter is then fitted on all of them with it.

    Parameters
    ----------
    loop : ClosedLoopAO
    telemetry : ClosedLoopResult
        From :func:`take_telemetry`.
    profile : aobook.atmosphere.LayerProfile
        The turbulence of the phase on which the sensor model's noise is measured.
    latency_frames : int
    n_lines : int
    contrasts : sequence of float
    seed : int
        Seed of the sensor model's phase and noise.
    held_out : float
        Fraction of the sequences that scores the contrasts.
    start_frame : int

    Returns
    -------
    predictor : aobook.predictors.KalmanPredictor
    table : list of dict
        ``line_contrast`` and the held-out ``mse`` (arcsec^2) of each candidate.
    """
    from aobook.atmosphere import phase_frames
    from aobook.predictors import KalmanPredictor, predict_sequences
    from aobook.wfs import slope_noise_covariance

    pol = (telemetry.slopes["integrator"] + telemetry.slopes["integrator commands"] @ loop.interaction.T
           ).astype(np.float64)
    n_fit = int(round(len(pol) * (1 - held_out)))
    if not 1 <= n_fit < len(pol):
        raise ValueError(f"held_out = {held_out!r} leaves no sequence to fit or none to score among {len(pol)}")
    if not contrasts:
        raise ValueError("contrasts is empty: give one or more line contrasts")
    noise = slope_noise_covariance(loop.config, phase_frames(profile, loop.config, 1, 400, seed=seed)[0],
                                   seed=seed + 1)

    def fitted(sequences, contrast):
        return KalmanPredictor.fit(sequences, noise, latency_frames=latency_frames, remove_mean=False,
                                   n_lines=n_lines, line_contrast=contrast)
    table = []
    for contrast in contrasts:
        prediction = predict_sequences(fitted(pol[:n_fit], contrast), pol[n_fit:])
        table.append({"line_contrast": float(contrast),
                      "mse": float(np.mean((prediction[:, start_frame:] - pol[n_fit:, start_frame:]) ** 2))})
    best = min(table, key=lambda row: row["mse"])["line_contrast"]
    return fitted(pol, best), table
