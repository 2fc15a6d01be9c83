"""Soapy 0.15.0 side of ``benchmarks/soapy_loop.py`` (runs in ``benchmarks/.venv-soapy``).

It runs Soapy's own open-loop AO loop (``soapy.Sim``: its atmosphere, Shack-Hartmann
WFS, interaction matrix, MVM reconstructor, DM and science line of sight) on the system
of aobook's ``SystemConfig``, and writes a JSON file (``--out``) with the RMS wavefront error of
every frame of every sequence at each latency, as Soapy's science camera measures it
(``calc_wavefronterror``: nm, piston removed, over the pupil).

The DM is Soapy's ``CustomShapes`` loaded with aobook's influence functions (Gaussian,
coupling 0.3, Fried geometry; ``--dm-type CustomShapes --influence FILE``), so the DM and
its geometry are the same in both simulators, or Soapy's own ``Piezo`` DM
(``--dm-type Piezo``, its default ``interpOrder`` of 2), as the ``paper`` preset has it;
everything else is Soapy's. The reconstructor (``MVM``) inverts the interaction matrix
with ``numpy.linalg.pinv(imat, svdConditioning)``, which drops the singular values at or
below ``svdConditioning`` times the largest: aobook's ``svd_conditioning``, relative to
the largest as well. The loop gain is 1 (Soapy's default of 0.6
would low-pass the open-loop commands; aobook applies the reconstruction as it is), and
the interaction matrix is poked without WFS noise, as aobook's is.

Latency. ``Sim.loopFrame`` reconstructs from the slopes of the previous frame before
measuring the current one, so its ``loopDelay = L`` corrects frame t with the slopes of
frame t - 1 - L. To get the zero-delay loop as well, this worker calls the same Soapy
objects in the order measure, reconstruct, correct, and delays the commands by k frames
with Soapy's ``DelayBuffer``; all latencies are evaluated from one WFS pass, as aobook
does. ``--check-frames N`` first runs Soapy's own ``loopFrame`` for N frames at
``loopDelay`` 0 and 1 and reports how far its WFEs are from this loop's latency 1 and 2
on the same seeds (they should agree to rounding).

Readout. ``Sim.runWfs`` reads the WFS out when ``int(loopTime * (i + 1) / exposureTime)``
moves on; at 150 Hz float rounding keeps it at 48 for iteration i = 48, so Soapy's loop
skips that readout: it returns zero slopes, so the next frame goes uncorrected, and the
readout after it sums two exposures.
This worker reads the WFS at every frame (``wfs.frame(..., read=True)``), and the check
stays below iteration 48.

``--dump-influence FILE`` writes the influence functions of Soapy's DM instead of running a
loop: Soapy's ``iMatShapes`` over its ``iMatValue`` (each function 1 at its actuator's
node before its mean is removed), cut to the pupil, shape (n_act, n, n), so that
``tests/test_dm_loop.py`` can check aobook's :func:`aobook.dm.soapy_piezo_influence`
against them.

Not importable from the main venv (it needs Soapy).
"""

import argparse
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import numpy as np  # noqa: E402
import yaml  # noqa: E402
from astropy.io import fits  # noqa: E402

import soapy  # noqa: E402
from soapy import atmosphere, simulation  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from soapy_worker import add_system_arguments, soapy_config  # noqa: E402


#: The iteration whose readout ``Sim.runWfs`` skips at 150 Hz (module docstring).
SKIPPED_READOUT = 48


def loop_config(args, shapes_file, poke_nm):
    """Soapy's configuration: the WFS benchmark's, plus the DM, reconstructor and science path.

    ``shapes_file`` is the FITS file of a ``CustomShapes`` DM's influence functions; ``None``
    for the ``Piezo`` DM, whose ``nxActuators`` is the number across (the custom one's is
    the total).
    """
    config = soapy_config(args)
    config.update({"nDM": 1, "nSci": 1, "nIters": max(args.frames, args.check_frames)})
    dm = {"type": args.dm_type, "svdConditioning": args.svd_conditioning, "gain": 1.0, "closed": False,
          "iMatValue": poke_nm}
    if args.dm_type == "Piezo":
        dm["nxActuators"] = int(round(args.n_actuators ** 0.5))
    else:
        dm.update({"dmShapesFilename": shapes_file, "nxActuators": args.n_actuators})
    config["DM"] = {0: dm}
    config["Reconstructor"] = {"type": "MVM", "svdConditioning": args.svd_conditioning, "gain": 1.0,
                               "imat_noise": False}
    config["Science"] = {0: {"position": [0.0, 0.0], "FOV": 1.0, "wavelength": 1.65e-6, "pxls": 32,
                             "propagationMode": "Geometric", "fftwThreads": args.threads}}
    return config


def initialised_sim(args, shapes_file, poke_nm):
    """A ``soapy.Sim`` of :func:`loop_config`, initialised (``aoinit``), without its interaction matrix."""
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as fh:
        yaml.safe_dump(loop_config(args, shapes_file, poke_nm), fh)
        path = fh.name
    try:
        sim = simulation.Sim(path)
        sim.aoinit()
    finally:
        os.unlink(path)
    return sim


def make_sim(args, shapes_file, poke_nm):
    """An initialised ``soapy.Sim`` with its interaction and control matrices made."""
    sim = initialised_sim(args, shapes_file, poke_nm)
    sim.makeIMat(forceNew=True)
    return sim


def dump_influence(args, path):
    """Write Soapy's influence functions, cut to the pupil, to ``path`` (module docstring)."""
    dm = initialised_sim(args, None, 1.0).dms[0]
    shapes = np.asarray(dm.iMatShapes, np.float64) / dm.config.iMatValue
    n, start = args.pupil_size, (shapes.shape[-1] - args.pupil_size) // 2
    np.save(path, shapes[:, start:start + n, start:start + n].astype(np.float32))


def reset(sim, seed):
    """Fresh screens (seeded) and an empty controller: the start of one sequence."""
    sim.config.atmos.randomSeed = int(seed)
    sim.atmos = atmosphere.atmos(sim.config)
    np.random.seed(int(seed))  # Soapy's WFS noise draws from numpy's global generator
    sim.iters = 0
    sim.wfsFrameNo[:] = 0
    sim.recon.reset()
    sim.buffer = simulation.DelayBuffer()
    sim.slopes = np.zeros_like(sim.slopes)


def run_sequence(sim, n_frames, latencies, seed):
    """WFE (nm) of each frame at each latency: measure, reconstruct, delay, correct."""
    reset(sim, seed)
    buffers = {k: simulation.DelayBuffer() for k in latencies}
    wfe = {k: np.full(n_frames, np.nan) for k in latencies}
    science = sim.sciCams[0]
    for t in range(n_frames):
        scrns = sim.atmos.moveScrns()
        slopes = sim.wfss[0].frame(scrns, read=True)
        commands = sim.recon.reconstruct(slopes).copy()
        for k in latencies:
            applied = buffers[k].delay(commands, k)
            if t < k:
                continue  # no measurement has reached the DM yet (NaN, as in aobook)
            correction = sim.runDM(applied, closed=False).copy()
            # the science line of sight only: calc_wavefronterror reads its residual phase,
            # and the PSF that science.frame would also compute costs 90% of the frame
            science.los.frame(scrns, correction)
            wfe[k][t] = science.calc_wavefronterror()
    return wfe


def check_own_loop(sim, n_frames, seed):
    """Largest |WFE| difference (nm) between ``Sim.loopFrame`` at loopDelay L and latency L + 1 here."""
    if not 1 <= n_frames <= SKIPPED_READOUT:
        raise ValueError(f"check_frames = {n_frames} must be 1 to {SKIPPED_READOUT}: Soapy's loop skips "
                         f"the readout of iteration {SKIPPED_READOUT} (see the module docstring)")
    ours = run_sequence(sim, n_frames, (1, 2), seed)
    out = {}
    for delay in (0, 1):
        reset(sim, seed)
        sim.config.sim.loopDelay = delay
        theirs = np.empty(n_frames)
        for t in range(n_frames):
            sim.loopFrame()
            theirs[t] = sim.sciCams[0].calc_wavefronterror()
        valid = np.isfinite(ours[delay + 1])
        out[f"loopDelay {delay} vs latency {delay + 1}"] = float(
            np.max(np.abs(theirs[valid] - ours[delay + 1][valid])))
    sim.config.sim.loopDelay = 0
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", required=True, help="JSON file to write (Soapy prints its own log to stdout)")
    p.add_argument("--dm-type", choices=("CustomShapes", "Piezo"), default="CustomShapes",
                   help="Soapy DM: aobook's influence functions (--influence) or Soapy's own Piezo")
    p.add_argument("--influence", help="aobook's influence functions, .npy (n_act, n, n), for CustomShapes")
    p.add_argument("--dump-influence", help="write the DM's influence functions (.npy) and run no loop")
    p.add_argument("--pokes-nm", type=float, nargs="+", required=True,
                   help="interaction-matrix poke amplitudes, nm of optical path at the actuator")
    p.add_argument("--sequences", type=int, default=20)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--latencies", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--check-frames", type=int, default=0)
    p.add_argument("--n-actuators", type=int, default=64, help="in all (a square number for Piezo)")
    p.add_argument("--svd-conditioning", type=float, default=0.05)
    add_system_arguments(p)  # the WFS and atmosphere, as benchmarks/soapy_worker.py takes them
    args = p.parse_args()
    args.warmup = 0
    for name in ("sequences", "frames"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} = {getattr(args, name)} must be >= 1")

    if (args.dm_type == "CustomShapes") != (args.influence is not None):
        raise SystemExit("--influence is needed with --dm-type CustomShapes, and only with it")
    if args.dm_type == "Piezo" and round(args.n_actuators ** 0.5) ** 2 != args.n_actuators:
        raise SystemExit(f"--n-actuators = {args.n_actuators} must be a square for the Piezo DM")
    if args.dump_influence:
        if args.dm_type != "Piezo":
            raise SystemExit("--dump-influence takes --dm-type Piezo")
        dump_influence(args, args.dump_influence)
        return 0
    shapes_file = None
    if args.influence is not None:
        with tempfile.NamedTemporaryFile(suffix=".fits", delete=False) as fh:
            shapes_file = fh.name
        fits.writeto(shapes_file, np.load(args.influence).astype(np.float32), overwrite=True)
    runs = []
    try:
        for poke_nm in args.pokes_nm:
            t0 = time.perf_counter()
            sim = make_sim(args, shapes_file, poke_nm)
            setup_s = time.perf_counter() - t0
            check = check_own_loop(sim, args.check_frames, args.seed) if args.check_frames else {}
            t0 = time.perf_counter()
            wfe = {k: [] for k in args.latencies}
            for s in range(args.sequences):
                for k, series in run_sequence(sim, args.frames, args.latencies, args.seed + 1 + s).items():
                    wfe[k].append(series.tolist())
                print(f"poke {poke_nm:g} nm: sequence {s + 1}/{args.sequences}", file=sys.stderr, flush=True)
            singular = np.linalg.svd(sim.recon.interaction_matrix, compute_uv=False)
            runs.append({
                "poke_nm": poke_nm, "setup_s": setup_s, "loop_s": time.perf_counter() - t0,
                "n_modes": int(np.linalg.matrix_rank(sim.recon.control_matrix)),
                "svd_conditioning": sim.recon.config.svdConditioning,
                "relative_singular_values": (singular / singular[0]).tolist(),
                "own_loop_check_nm": check,
                "wfe_nm": {str(k): v for k, v in wfe.items()},
            })
    finally:
        if shapes_file is not None:
            os.unlink(shapes_file)
    with open(args.out, "w") as fh:
        json.dump({"soapy_version": soapy.__version__, "magnitude": args.magnitude,
                   "frames": args.frames, "sequences": args.sequences, "runs": runs}, fh)


if __name__ == "__main__":
    sys.exit(main())
