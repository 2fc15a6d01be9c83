"""Soapy 0.15.0's own AO loop against aobook's on the same system: two calibrations, and the paper preset.

Run with the main venv's python from the repository root::

    python benchmarks/soapy_loop.py [--part pokes|preset]

It writes ``data/results/soapy-loop.json`` (atomically, after every run, so an
interrupted run resumes) and prints a table. Each part is stored with its own definition,
commit and command, and resumed only when its definition is unchanged: ``pokes`` at the
top level of the file, ``preset`` under its key ``"preset"``; a part is never recomputed
by a run of the other. The scenario is the guide-star study's
(``aobook.studies.STUDIES["guide-star-snr"]``): one frozen-flow layer, r0 = 0.16 m,
L0 = 25 m, 15 m/s, 100-frame sequences scored from frame 30, at magnitudes 6 and 10.

``--part pokes`` (the default):

* Soapy: ``benchmarks/soapy_loop_worker.py`` in ``benchmarks/.venv-soapy`` runs Soapy's
  atmosphere, Shack-Hartmann WFS, interaction matrix, MVM reconstructor and science line
  of sight, with aobook's DM influence functions, at latency 0, 1 and 2 frames, with
  the interaction matrix poked at Soapy's default (``iMatValue`` = 10 nm, 0.126 rad at
  500 nm) and at aobook's 20 rad. Before its sequences, each run checks over 40 frames
  that the worker's loop gives the WFEs of Soapy's own ``Sim.loopFrame`` (see the
  worker's docstring).
* aobook: ``aobook.loop.simulate`` on the same scenario, poked at 20 rad, 1 rad (the
  ``python -m aobook calibration`` comparison) and Soapy's 0.126 rad.

``--part preset`` runs both simulators on the ``paper`` preset
(:meth:`aobook.config.SystemConfig.paper`) instead, on the same scenario: Soapy with its
own ``Piezo`` DM, ``centThreshold`` 0 (aotools' plain centre of gravity, negative pixels
kept), its own photometry, the 20 rad poke and the preset's ``svd_conditioning`` for the
MVM reconstructor, which Soapy reads as aobook does (a fraction of the largest singular
value: ``numpy.linalg.pinv``'s ``rcond``), so it is passed as it is; aobook with
``SystemConfig.paper``, whose ``"soapy-piezo"`` influence functions are Soapy's own
(``tests/test_dm_loop.py`` checks them against Soapy's to 1e-5). Each run records the modes
its reconstructor keeps and the conditioning that kept them.

The two simulators draw different phase screens and noise, so their means differ by
sampling as well: each is given with its standard error over sequences.

Options: ``--part`` (``pokes``), ``--soapy-sequences`` (100), ``--aobook-sequences``
(200), ``--jobs`` (Soapy workers at once, 2), ``--save``; see ``--help``. About 5 s per
Soapy sequence on an idle core, 8-10 s on a shared one. The stored parts were written by
``python benchmarks/soapy_loop.py --soapy-sequences 60`` and
``python benchmarks/soapy_loop.py --part preset --soapy-sequences 40`` (each part's
``command`` in the file).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from aobook.dm import DeformableMirror
from aobook.loop import OpenLoopAO, rad_to_nm, simulate
from aobook.provenance import git_commit, write_json
from aobook.studies import DATA, STUDIES

ROOT = Path(__file__).resolve().parent.parent
SOAPY_PYTHON = ROOT / "benchmarks" / ".venv-soapy" / "bin" / "python"
SOAPY_WORKER = ROOT / "benchmarks" / "soapy_loop_worker.py"
SOAPY_SETUP = ("python3 -m venv benchmarks/.venv-soapy && benchmarks/.venv-soapy/bin/pip install "
               "-r benchmarks/requirements-soapy.txt")

STUDY = "guide-star-snr"
MAGNITUDES = (6.0, 10.0)
LATENCIES = (0, 1, 2)
#: Soapy 0.15.0's default ``DM.iMatValue``: the poke, in nm of the phase screens' units.
SOAPY_DEFAULT_POKE_NM = 10.0
#: aobook's default poke and the calibration study's 1 rad, in rad at 500 nm.
AOBOOK_POKES = (20.0, 1.0, SOAPY_DEFAULT_POKE_NM / rad_to_nm)
SOAPY_POKES = (SOAPY_DEFAULT_POKE_NM / rad_to_nm, 20.0)
#: The parts of the benchmark (``--part``).
PARTS = ("pokes", "preset")


def summary(wfe, start_frame):
    """Mean WFE (nm) after ``start_frame`` and its standard error over sequences."""
    per_sequence = np.nanmean(np.asarray(wfe, dtype=float)[:, start_frame:], axis=1)
    return {"mean_nm": float(per_sequence.mean()),
            "sem_nm": float(per_sequence.std(ddof=1) / np.sqrt(len(per_sequence))),
            "n_sequences": int(len(per_sequence))}


def scenario(magnitude, system="default"):
    """The guide-star study's scenario at ``magnitude`` on the named ``system``: (study, config, profile)."""
    study = STUDIES[STUDY].on(system)
    scene = next(s for s in study.scenarios if s.magnitude == magnitude)
    return study, study.config(scene), scene.layer_profile(study.r0)


def paper_figures():
    """The paper's WFE (nm) of the preset's loops: (magnitude, latency) -> nm.

    Its zero-delay loops at magnitudes 6 and 10 (Fig. 5), the one-frame loop of the training
    regime (magnitude 10) and the two-frame loop of the two-frame study (magnitude 6), as the
    ``reproduction`` chapter pairs them.
    """
    snr = STUDIES[STUDY].paper_figures
    return {(6.0, 0): snr["zero-delay at magnitude 6"], (10.0, 0): snr["zero-delay at magnitude 10"],
            (10.0, 1): STUDIES["training-regime"].paper_figures["delayed"],
            (6.0, 2): STUDIES["two-frame-latency"].paper_figures["delayed"]}


def part_record(old, part, definition):
    """The file's record and the part of it that this run resumes.

    Parameters
    ----------
    old : dict
        The stored file (empty if none).
    part : {"pokes", "preset"}
        The part this run computes: stored at the top level of the file (``pokes``) or
        under its key ``"preset"``.
    definition : dict
        This run's definition of the part; its stored runs are kept only if the stored
        definition is the same.

    Returns
    -------
    record : dict
        What the file will hold: the other part as it was stored.
    section : dict
        The part within ``record`` (``record`` itself for ``pokes``), with its
        ``definition`` and ``runs``.
    """
    section = old if part == "pokes" else old.get("preset", {})
    if section.get("definition") != definition:
        section = {"definition": definition, "runs": {}}
    if part == "pokes":
        record = {**section, **({"preset": old["preset"]} if "preset" in old else {})}
        return record, record
    return {**old, "preset": section}, section


def soapy_command(config, profile, magnitude, poke_nm, n_sequences, n_frames, influence, out, seed):
    """Worker command line for one magnitude and poke, from aobook's configuration.

    ``influence`` is the .npy file of the DM's influence functions, loaded into Soapy as
    ``CustomShapes``; ``None`` runs Soapy's own ``Piezo`` DM, which needs
    ``config.dm_influence = "soapy-piezo"``.
    """
    if len(profile.fractions) != 1:
        raise ValueError(f"the Soapy loop takes one layer, got {len(profile.fractions)}")
    if influence is None and config.dm_influence != "soapy-piezo":
        raise ValueError(f"Soapy's Piezo DM is not dm_influence = {config.dm_influence!r}; "
                         "pass that DM's influence functions")
    dm = {"--dm-type": "Piezo"} if influence is None else {"--dm-type": "CustomShapes", "--influence": influence}
    args = {
        "--out": out, **dm, "--pokes-nm": poke_nm, "--sequences": n_sequences,
        "--frames": n_frames, "--check-frames": 40, "--seed": seed,
        "--n-actuators": config.n_actuators_across ** 2, "--svd-conditioning": config.svd_conditioning,
        "--pupil-size": config.n_pupil, "--diameter": config.telescope_diameter,
        "--obscuration": config.central_obscuration, "--n-subaps": config.n_subaps_across,
        "--det-pixels": config.n_det_pix, "--fov": config.subap_fov, "--fft-oversamp": config.fft_oversampling,
        "--wavelength": config.wfs_wavelength, "--magnitude": magnitude, "--zero-point": config.zero_point,
        "--read-noise": config.read_noise, "--threshold": config.threshold, "--r0": profile.r0,
        "--L0": profile.L0, "--wind-speed": profile.wind_speeds[0], "--frame-rate": config.frame_rate,
    }
    return [str(SOAPY_PYTHON), str(SOAPY_WORKER)] + [str(x) for kv in args.items() for x in kv]


def run_soapy(cmd, log):
    """Run one worker; return its JSON record."""
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1", QT_QPA_PLATFORM="offscreen")
    out = cmd[cmd.index("--out") + 1]
    with open(log, "w") as fh:
        proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=fh, env=env, cwd=ROOT)
    if proc.returncode:
        raise RuntimeError(f"Soapy worker failed (rc {proc.returncode}); its log: {log}\n"
                           f"command: {shlex.join(cmd)}")
    return json.loads(Path(out).read_text())


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--part", choices=PARTS, default="pokes",
                   help="the two pokes on the default system, or the paper preset")
    p.add_argument("--soapy-sequences", type=int, default=100)
    p.add_argument("--aobook-sequences", type=int, default=200)
    p.add_argument("--jobs", type=int, default=2, help="Soapy workers at once")
    p.add_argument("--save", type=Path, default=DATA / "results" / "soapy-loop.json")
    args = p.parse_args()
    for name, low in (("soapy_sequences", 2), ("aobook_sequences", 2), ("jobs", 1)):
        if getattr(args, name) < low:  # two sequences at least: the standard error needs them
            raise SystemExit(f"--{name.replace('_', '-')} = {getattr(args, name)} must be >= {low}")
    if not SOAPY_PYTHON.exists():
        raise SystemExit(f"Soapy venv missing: {SOAPY_PYTHON.relative_to(ROOT)} does not exist.\n"
                         f"Create it with (from the repository root):\n    {SOAPY_SETUP}")
    study = STUDIES[STUDY]
    definition = {"study": STUDY, "magnitudes": list(MAGNITUDES), "latencies": list(LATENCIES),
                  "n_frames": study.n_frames, "start_frame": study.start_frame, "seed": study.seed}
    if args.part == "pokes":
        definition.update(aobook_pokes_rad=list(AOBOOK_POKES), soapy_pokes_rad=list(SOAPY_POKES))
    else:
        preset = scenario(MAGNITUDES[0], "paper")[1]
        definition.update(system="paper", poke_rad=preset.calibration_poke,
                          svd_conditioning=preset.svd_conditioning)
    definition.update(soapy_sequences=args.soapy_sequences, aobook_sequences=args.aobook_sequences)
    record, section = part_record(json.loads(args.save.read_text()) if args.save.exists() else {},
                                  args.part, definition)
    command = "python benchmarks/soapy_loop.py" + "".join(
        f" --{k.replace('_', '-')} {v}" for k, v in vars(args).items()
        if k in ("part", "soapy_sequences", "aobook_sequences") and v != p.get_default(k))

    def store(key, value):
        section["runs"][key] = value
        section.update(commit=git_commit(), command=command)
        write_json(args.save, record)

    work = Path(tempfile.mkdtemp(prefix="soapy-loop-"))
    system = "default" if args.part == "pokes" else "paper"
    influence = work / "influence.npy"  # the DM does not depend on the magnitude
    np.save(influence, DeformableMirror(scenario(MAGNITUDES[0], system)[1]).influence)
    if args.part == "pokes":
        soapy_loops = [(f"soapy / magnitude {m:g} / poke {poke:.4g}", m, poke, influence)
                       for m in MAGNITUDES for poke in SOAPY_POKES]
        aobook_loops = [(f"aobook / magnitude {m:g} / poke {poke:.4g}", m, poke)
                        for m in MAGNITUDES for poke in AOBOOK_POKES]
    else:
        soapy_loops = [(f"soapy / magnitude {m:g}", m, definition["poke_rad"], None) for m in MAGNITUDES]
        aobook_loops = [(f"aobook / magnitude {m:g}", m, definition["poke_rad"]) for m in MAGNITUDES]
    jobs = []
    for key, magnitude, poke, dm in soapy_loops:
        if key not in section["runs"]:
            _, config, profile = scenario(magnitude, system)
            out = work / f"soapy-{len(jobs)}.json"
            jobs.append((key, soapy_command(config, profile, magnitude, poke * rad_to_nm, args.soapy_sequences,
                                            study.n_frames, dm, out, study.seed), work / f"{out.stem}.log"))
    print(f"{len(jobs)} Soapy runs of {args.soapy_sequences} sequences; logs in {work}", flush=True)

    def soapy_part(job):
        key, cmd, log = job
        t0 = time.perf_counter()
        result = run_soapy(cmd, log)
        run = result["runs"][0]
        return key, {"soapy_version": result["soapy_version"], "poke_nm": run["poke_nm"],
                     "n_modes": run["n_modes"], "svd_conditioning": run["svd_conditioning"],
                     "own_loop_check_nm": run["own_loop_check_nm"],
                     "wall_time_s": round(time.perf_counter() - t0, 1),
                     "loops": {f"latency {k}": summary(v, study.start_frame) for k, v in run["wfe_nm"].items()}}

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        soapy_parts = pool.map(soapy_part, jobs)
        for key, magnitude, poke in aobook_loops:
            if key in section["runs"]:
                continue
            _, config, profile = scenario(magnitude, system)
            t0 = time.perf_counter()
            ao = OpenLoopAO(config.replace(calibration_poke=float(poke)))
            result = simulate(ao, profile, args.aobook_sequences, study.n_frames, seed=study.seed,
                              latencies=LATENCIES, progress=False)
            value = {"wall_time_s": round(time.perf_counter() - t0, 1),
                     "loops": {k: summary(v, study.start_frame) for k, v in result.wfe.items()}}
            if args.part == "preset":
                value["n_modes"] = ao.n_modes
            store(key, value)
            print(f"{key}: done", flush=True)
        for key, value in soapy_parts:
            store(key, value)
            print(f"{key}: done, own-loop check {value['own_loop_check_nm']}", flush=True)
    shutil.rmtree(work)  # the workers' logs and outputs; kept only when one fails
    if args.part == "pokes":
        print_table(record)
    else:
        print_preset_table(record["preset"])


def print_table(record):
    """Soapy against aobook at each magnitude, poke and latency, with the ratio, then their speed."""
    runs = record["runs"]
    definition = record["definition"]
    print(f"\n{'magnitude':>9} {'poke rad':>8} {'latency':>7} {'Soapy nm':>14} {'aobook nm':>14} {'ratio':>6}")
    for magnitude in MAGNITUDES:
        for poke in SOAPY_POKES:
            soapy = runs.get(f"soapy / magnitude {magnitude:g} / poke {poke:.4g}")
            ours = runs.get(f"aobook / magnitude {magnitude:g} / poke {poke:.4g}")
            if soapy is None or ours is None:
                continue
            for k in LATENCIES:
                s, a = soapy["loops"][f"latency {k}"], ours["loops"][f"latency {k}"]
                print(f"{magnitude:>9g} {poke:>8.4g} {k:>7} {s['mean_nm']:>8.1f} +- {s['sem_nm']:<3.1f} "
                      f"{a['mean_nm']:>8.1f} +- {a['sem_nm']:<3.1f} {s['mean_nm'] / a['mean_nm']:>6.3f}")
    # wall time per sequence of every loop at once, calibration included, in this run (the parts
    # share the cores, so the ratio is rough)
    per_sequence = {name: [run["wall_time_s"] / definition[f"{name}_sequences"]
                           for key, run in runs.items() if key.startswith(name)] for name in ("soapy", "aobook")}
    if all(per_sequence.values()):
        soapy_s, aobook_s = (float(np.mean(v)) for v in per_sequence.values())
        print(f"\nwall time per {definition['n_frames']}-frame sequence: Soapy {soapy_s:.2f} s, "
              f"aobook {aobook_s:.2f} s; ratio Soapy / aobook {soapy_s / aobook_s:.1f}")


def print_preset_table(part):
    """The preset's loop in Soapy and in aobook, beside the paper."""
    runs, paper = part["runs"], paper_figures()
    names = ["soapy", "aobook"]

    def cell(name, magnitude, latency):
        run = runs.get(f"{name} / magnitude {magnitude:g}")
        if run is None:
            return f"{'-':>14}"
        loop = run["loops"][f"latency {latency}"]
        return f"{loop['mean_nm']:>8.1f} +- {loop['sem_nm']:<3.1f}"

    print(f"\n{'magnitude':>9} {'latency':>7} " + " ".join(f"{n:>18}" for n in names) + f" {'paper':>6}")
    for magnitude in MAGNITUDES:
        for latency in LATENCIES:
            theirs = paper.get((magnitude, latency))
            print(f"{magnitude:>9g} {latency:>7} " + " ".join(f"{cell(n, magnitude, latency):>18}" for n in names)
                  + f" {theirs if theirs else '-':>6}")
    print("modes kept: " + ", ".join(f"{key} {run['n_modes']}" for key, run in runs.items()))
    lo, hi = MAGNITUDES
    for name in names:
        pair = [runs.get(f"{name} / magnitude {m:g}") for m in (lo, hi)]
        if all(pair):
            (a, a_err), (b, b_err) = ((r["loops"]["latency 0"]["mean_nm"], r["loops"]["latency 0"]["sem_nm"])
                                      for r in pair)
            ratio_err = np.hypot(b_err / a, b * a_err / a**2)
            print(f"{name}: zero-delay magnitude {hi:g} / {lo:g} = {b / a:.3f} +- {ratio_err:.3f} "
                  f"(paper {paper[(hi, 0)] / paper[(lo, 0)]:.3f})")


if __name__ == "__main__":
    sys.exit(main())
