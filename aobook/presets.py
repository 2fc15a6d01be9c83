"""The ``paper`` system preset against the paper's absolute figures, one factor at a time.

The book's default system (:class:`aobook.config.SystemConfig`, the paper's Table 1)
reproduces the paper's ratios but not its absolute WFEs. :meth:`SystemConfig.paper`
tests the hypothesis that the paper's runs had Soapy's code defaults and conventions in
force where Table 1 says otherwise. :func:`measure_variants` scores the default system,
the preset, and the preset with one factor changed at a time, on the same seeds and
the same two scenarios of the paper (:data:`SCENARIOS`):

- **magnitude 10** (section 4.1): zero-delay 243.4 nm and one-frame delayed 253.9 nm,
  means from frame 12;
- **magnitude 6** (sections 4.2 and 4.5): zero-delay 157.1 nm and two-frame delayed
  225.6 nm, means from frame 30;

each 15 m/s along 0 deg, one frozen-flow layer of r0 = 0.16 m and L0 = 25 m, 100 frames.
Every variant (:data:`VARIANTS`) says what it changes, why, and whether the choice is
read from Soapy's source, measured, fitted or assumed. :func:`floor` checks the preset
against its floor: every figure within 5% and the magnitude-10 / magnitude-6
zero-delay ratio (1.549) within 2%.

Run ``python -m aobook.presets`` (resumable: variants already stored for the same
protocol are skipped) to write ``data/results/paper-preset.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from aobook.atmosphere import single_layer
from aobook.config import system_config
from aobook.evaluation import LoopScores, check_protocol
from aobook.loop import OpenLoopAO, simulate
from aobook.metrics import standard_error
from aobook.results import ResultsFile, jsonable

__all__ = ["PAPER_FIGURES", "PAPER_RATIO", "SCENARIOS", "TOLERANCE", "VARIANTS", "PresetScenario", "Variant",
           "floor", "main", "measure_variants"]

#: The paper's figures the preset must meet: ``{scenario: {loop: nm}}``.
PAPER_FIGURES = {"magnitude 10": {"zero-delay": 243.4, "delayed 1 frame": 253.9},
                 "magnitude 6": {"zero-delay": 157.1, "delayed 2 frames": 225.6}}
#: The paper's zero-delay WFE at magnitude 10 over that at magnitude 6.
PAPER_RATIO = PAPER_FIGURES["magnitude 10"]["zero-delay"] / PAPER_FIGURES["magnitude 6"]["zero-delay"]
#: The floor the preset must meet: relative tolerance on each figure and on the ratio.
TOLERANCE = {"figure": 0.05, "ratio": 0.02}

#: Loops scored in every scenario: name -> latency in frames.
LOOPS = {"zero-delay": 0, "delayed 1 frame": 1, "delayed 2 frames": 2}


@dataclass(frozen=True)
class PresetScenario:
    """One of the paper's scenarios: a guide-star magnitude and a cut-off frame.

    Parameters
    ----------
    name : str
        Key in :data:`PAPER_FIGURES`.
    magnitude : float
        Guide-star magnitude.
    start_frame : int
        First frame of the means (the paper's cut-off).
    source : str
        Where the paper gives the figures.
    """

    name: str
    magnitude: float
    start_frame: int
    source: str


#: The two scenarios the floor is measured on.
SCENARIOS = (PresetScenario("magnitude 10", 10.0, 12, "section 4.1, the Mag-10 network's test (means after "
                                                      "frame 12)"),
             PresetScenario("magnitude 6", 6.0, 30, "section 4.2 (zero-delay) and section 4.5 (two-frame "
                                                    "delayed), means after frame 30"))


@dataclass(frozen=True)
class Variant:
    """A system scored by :func:`measure_variants`: a base system with some fields changed.

    Parameters
    ----------
    name : str
        Its key in the results file.
    base : {"default", "paper"}
        :class:`SystemConfig` or :meth:`SystemConfig.paper`.
    changes : dict
        :class:`SystemConfig` fields changed from the base.
    basis : str
        What the change is and how it is known: read in Soapy's source, measured,
        fitted or assumed.
    adopted : bool
        Whether the preset has it.
    r0, L0 : float
        Fried parameter (m, at 500 nm) and outer scale (m) of the layer.
    science_mask : {"annulus", "circle"}
        Pupil pixels over which the residual is measured: the telescope's annulus (as
        Soapy's science camera) or the full circle, the obscuration included.
    """

    name: str
    base: str
    changes: dict = field(default_factory=dict)
    basis: str = ""
    adopted: bool = False
    r0: float = 0.16
    L0: float = 25.0
    science_mask: str = "annulus"

    def config(self, magnitude):
        """The variant's :class:`SystemConfig` at a guide-star magnitude."""
        return system_config(self.base, **{**self.changes, "magnitude": float(magnitude)})

    def system(self, magnitude):
        """The prepared :class:`~aobook.loop.OpenLoopAO` at a guide-star magnitude."""
        config = self.config(magnitude)
        if self.science_mask == "annulus":
            return OpenLoopAO(config)
        if self.science_mask == "circle":
            x = (np.arange(config.n_pupil) + 0.5) * config.pixel_scale - config.telescope_diameter / 2
            return OpenLoopAO(config, science_mask=np.hypot(x[None, :], x[:, None]) <= config.telescope_diameter / 2)
        raise ValueError(f"variant {self.name!r}: science_mask = {self.science_mask!r} must be 'annulus' or 'circle'")

    def definition(self):
        """What the variant's results depend on (its text excluded)."""
        return jsonable({"base": self.base, "changes": self.changes, "r0": self.r0, "L0": self.L0,
                         "science_mask": self.science_mask,
                         "configs": {s.name: self.config(s.magnitude).to_dict() for s in SCENARIOS}})


_SOAPY_POKE_NM = 10.0          # Soapy's default DmConfig.iMatValue, nm of OPD
_NM_PER_RAD = 500.0 / (2 * math.pi)

#: The variants, in the order of the table: the steps from the default system to the
#: preset, then the preset with one factor changed at a time.
VARIANTS = (
    Variant("default system", "default", {},
            "Table 1 as the book reads it: TCoG threshold 0.1, 480 photons per full subaperture at magnitude 10, "
            "Gaussian DM (coupling 0.3), conditioning 0.05 (50 modes), 20 rad poke."),
    Variant("threshold 0", "default", {"threshold": 0.0},
            "The hypothesis: Soapy's code default for centThreshold is 0 (its documentation says 0.1). aobook's "
            "TCoG at 0 still zeroes the pixels that read noise makes negative."),
    Variant("+ plain centre of gravity", "default", {"threshold": 0.0, "keep_negative_pixels": True},
            "Read in aotools' centre_of_gravity (Soapy 0.15's centroider): with threshold 0 it applies no threshold, "
            "so the negative pixels stay. Zeroing them leaves a positive background that lowers the slope gain "
            "at faint magnitudes (the row 'preset, negative pixels zeroed').",
            adopted=True),
    Variant("+ Soapy photometry", "default", {"threshold": 0.0, "keep_negative_pixels": True, "photometry": "soapy"},
            "Read in Soapy's ShackHartmann.readDetectorPlane and integrateDetectorPlane: the pupil's photons "
            "shared by the active subapertures as fill^2 (ShackHartmann.photons gives each subaperture's count).",
            adopted=True),
    Variant("+ Soapy Piezo DM", "default", {"threshold": 0.0, "keep_negative_pixels": True, "photometry": "soapy",
                                            "dm_influence": "soapy-piezo"},
            "The paper's '8 x 8 piezo' is Soapy's Piezo DM (read in soapy/DM.py; interpOrder 2, Soapy's default). "
            "At the default conditioning of 0.05 it keeps 51 modes.", adopted=True),
    Variant("paper preset", "paper", {},
            "SystemConfig.paper(): the above with svd_conditioning 0.0167 (56 modes). The conditioning is fitted to "
            "the paper's level: the paper does not state it and Soapy's default of 0 is unusable.", adopted=True),
    Variant("preset, Gaussian DM", "paper", {"dm_influence": "gaussian", "svd_conditioning": 0.011},
            "aobook's Gaussian influence functions (coupling 0.3), with conditioning 0.011 to keep 56 of its modes, "
            "as many as the preset keeps of the Piezo DM's."),
    Variant("preset, aobook photometry", "paper", {"photometry": "subaperture"},
            "Each subaperture gets 480 photons times its illuminated fraction (DESIGN.md)."),
    Variant("preset, negative pixels zeroed", "paper", {"keep_negative_pixels": False},
            "aobook's TCoG at threshold 0."),
    Variant("preset, threshold 0.1", "paper", {"threshold": 0.1},
            "Table 1's threshold with the preset's other choices."),
    Variant("preset, 55 modes", "paper", {"svd_conditioning": 0.03},
            "Conditioning 0.03, as in a run of stock Soapy 0.15.0 with a 500 nm poke (any value in 0.0189-0.0325 keeps "
            "the same 55 modes)."),
    Variant("preset, 58 modes", "paper", {"svd_conditioning": 0.0134},
            "Conditioning 0.0134 (any value in 0.0122-0.0148 keeps the same 58 modes)."),
    Variant("preset, 59 modes", "paper", {"svd_conditioning": 0.0042},
            "Conditioning 0.0042 (any value in 0.0014-0.0122 keeps the same 59 modes)."),
    Variant("preset, 500 nm poke", "paper", {"calibration_poke": 500.0 / _NM_PER_RAD},
            "A 500 nm (6.28 rad) poke, as in a run of stock Soapy 0.15.0; assumed: the paper does not state it."),
    Variant("preset, 10 nm poke", "paper", {"calibration_poke": _SOAPY_POKE_NM / _NM_PER_RAD},
            "Soapy's default iMatValue, 10 nm (0.126 rad): over-estimates the TCoG's gain on the undersampled spot."),
    Variant("preset, full-circle science mask", "paper", {},
            "The residual over the full circle, obscuration included. Soapy's science camera gets the telescope "
            "mask (the annulus), so not adopted.", science_mask="circle"),
    Variant("preset, r0 0.16 m at 550 nm", "paper", {},
            "One Soapy docstring gives r0 at 550 nm; its code turns the screens into nm with 500 / (2 pi), i.e. r0 at "
            "500 nm. 0.16 m at 550 nm is 0.143 m at 500 nm.", r0=0.16 * (500.0 / 550.0) ** 1.2),
    Variant("preset, Kolmogorov (L0 = 1e9 m)", "paper", {},
            "Soapy's default L0 is None, which it replaces by 1e10 m (Kolmogorov); Table 1 says 25 m.", L0=1e9),
    Variant("preset, 8 pixels per subaperture", "paper", {"n_pix_subap": 8},
            "Pupil sampled at 7.5 cm (56 pixels) instead of 3.75 cm; the paper's pupilSize is not stated."),
)


def _measure(variant, n_sequences, n_frames, seed, progress):
    """One variant on every scenario: means, standard errors, the ratio and the paper's figures."""
    out, zero_per_sequence = {"scenarios": {}}, {}
    for scenario in SCENARIOS:
        system = variant.system(scenario.magnitude)
        result = simulate(system, single_layer(r0=variant.r0, L0=variant.L0, wind_speed=15.0, wind_direction=0.0),
                          n_sequences, n_frames, seed=seed, latencies=tuple(LOOPS.values()), progress=progress)
        scores = LoopScores({name: result.wfe[f"latency {k}"] for name, k in LOOPS.items()}, scenario.start_frame,
                            max(LOOPS.values()))
        loops = {name: {"mean_nm": round(scores.mean(name), 2), "sem_nm": round(scores.sem(name), 2)}
                 for name in LOOPS}
        zero_per_sequence[scenario.name] = scores.per_sequence("zero-delay")
        for name, paper in PAPER_FIGURES[scenario.name].items():
            loops[name]["paper_nm"] = paper
            loops[name]["relative_to_paper"] = round(loops[name]["mean_nm"] / paper - 1, 4)
        out["scenarios"][scenario.name] = {"magnitude": scenario.magnitude, "start_frame": scenario.start_frame,
                                           "n_modes": system.n_modes, "loops": loops}
    a, b = zero_per_sequence["magnitude 10"], zero_per_sequence["magnitude 6"]
    ratio = float(a.mean() / b.mean())
    # the same seeds give the same phase at both magnitudes, so the two means are correlated:
    # the ratio's standard error by the delta method on the paired per-sequence values
    ratio_sem = float(standard_error(a / a.mean() - b / b.mean()) * ratio)
    out["ratio_mag10_mag6"] = {"value": round(ratio, 4), "sem": round(ratio_sem, 4), "paper": round(PAPER_RATIO, 4),
                               "relative_to_paper": round(ratio / PAPER_RATIO - 1, 4)}
    return out


def floor(entry):
    """Whether a variant's entry meets the floor: each figure within 5%, the ratio within 2%.

    Parameters
    ----------
    entry : dict
        A variant's entry of the results file (or of :func:`measure_variants`).

    Returns
    -------
    dict
        ``checks``: ``{"scenario / loop": relative difference}`` and ``"ratio"``; ``met``:
        True when every check is inside its tolerance (:data:`TOLERANCE`).
    """
    checks, met = {}, True
    for scenario, figures in PAPER_FIGURES.items():
        for loop in figures:
            rel = entry["scenarios"][scenario]["loops"][loop]["relative_to_paper"]
            checks[f"{scenario} / {loop}"] = rel
            met &= abs(rel) <= TOLERANCE["figure"]
    checks["ratio"] = entry["ratio_mag10_mag6"]["relative_to_paper"]
    met &= abs(checks["ratio"]) <= TOLERANCE["ratio"]
    return {"checks": checks, "met": bool(met), "tolerance": dict(TOLERANCE)}


def measure_variants(save, variants=None, n_sequences=100, n_frames=100, seed=2026, command="", progress=True):
    """Score the variants on the paper's two scenarios, on the same seeds, resumably.

    Parameters
    ----------
    save : str or Path
        Results file (:class:`aobook.results.ResultsFile`), rewritten atomically after
        each variant; a variant already stored for the same protocol and definition is
        not run again.
    variants : sequence of str, optional
        Names from :data:`VARIANTS` (all by default).
    n_sequences, n_frames : int
        Test sequences per scenario and their length (100 and 100).
    seed : int
        Seed of the sequences, the same for every variant and scenario (2026, the studies'
        unseen test seed).
    command : str
        The command line, recorded.
    progress : bool
        Show progress bars.

    Returns
    -------
    dict
        The record: ``variants[name]`` holds each scenario's loops (``mean_nm``,
        ``sem_nm``, the paper's figure and the relative difference), ``n_modes``, the
        magnitude-10 / magnitude-6 ratio, the variant's definition and basis; ``floor``
        is :func:`floor` of the preset, when it has been run.

    Raises
    ------
    ValueError
        For an unknown variant name or a protocol with empty means.
    """
    for scenario in SCENARIOS:
        check_protocol(n_sequences, n_frames, scenario.start_frame, latency_frames=2)
    known = {v.name: v for v in VARIANTS}
    names = list(known) if variants is None else list(variants)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"variant {unknown[0]!r} is unknown; allowed: " + ", ".join(repr(n) for n in known))
    protocol = {"n_sequences": int(n_sequences), "n_frames": int(n_frames), "seed": int(seed),
                "layer": "one frozen-flow layer, 15 m/s along 0 deg",
                "scenarios": [{k: v for k, v in dataclasses.asdict(s).items() if k != "source"} for s in SCENARIOS],
                "loops": LOOPS, "paper": PAPER_FIGURES,
                "tolerance": TOLERANCE}
    store = ResultsFile(save, match={"protocol": protocol}, entries="variants")
    record = store.load()
    for name in tqdm(names, desc="paper preset", unit="variant", disable=not progress):
        variant = known[name]
        definition = variant.definition()
        stored = store.entries().get(name)
        if stored is not None and stored.get("definition") == definition:
            if (stored.get("basis"), stored.get("adopted")) != (variant.basis, variant.adopted):
                def relabel(rec, name=name, variant=variant):   # the text changed, not the physics
                    rec["variants"][name].update(basis=variant.basis, adopted=variant.adopted)
                    return rec

                record = store.update(relabel, store.load().get("command", command))
            continue
        t0 = time.perf_counter()
        entry = {"definition": definition, "basis": variant.basis, "adopted": variant.adopted,
                 **_measure(variant, n_sequences, n_frames, seed, progress)}
        entry["wall_time_s"] = round(time.perf_counter() - t0, 1)

        def change(rec, name=name, entry=entry):
            rec["variants"][name] = entry
            order = [v.name for v in VARIANTS]
            rec["variants"] = dict(sorted(rec["variants"].items(), key=lambda kv: order.index(kv[0])))
            if "paper preset" in rec["variants"]:
                rec["floor"] = floor(rec["variants"]["paper preset"])
            return rec

        record = store.update(change, command)
    return record if record is not None else store.load()


def _table(record):
    """The results as text lines: one per variant."""
    lines = [f"{'variant':36s} {'m10 zero':>13s} {'m10 1-frame':>13s} {'m6 zero':>13s} {'m6 2-frame':>13s} "
             f"{'ratio':>7s} modes"]
    figures = [PAPER_FIGURES["magnitude 10"]["zero-delay"], PAPER_FIGURES["magnitude 10"]["delayed 1 frame"],
               PAPER_FIGURES["magnitude 6"]["zero-delay"], PAPER_FIGURES["magnitude 6"]["delayed 2 frames"]]
    lines.append(f"{'paper':36s} " + " ".join(f"{v:13.1f}" for v in figures) + f" {PAPER_RATIO:7.3f}")
    for name, entry in record["variants"].items():
        s10, s6 = entry["scenarios"]["magnitude 10"], entry["scenarios"]["magnitude 6"]
        cells = [s10["loops"]["zero-delay"], s10["loops"]["delayed 1 frame"], s6["loops"]["zero-delay"],
                 s6["loops"]["delayed 2 frames"]]
        text = " ".join(f"{c['mean_nm']:7.1f} ± {c['sem_nm']:3.1f}" for c in cells)
        lines.append(f"{name:36s} {text} {entry['ratio_mag10_mag6']['value']:7.3f} {s10['n_modes']}")
    if "floor" in record:
        lines.append(f"floor met by the paper preset: {record['floor']['met']} "
                     f"(relative differences {record['floor']['checks']})")
    return lines


def main(argv=None):
    """``python -m aobook.presets``: measure the variants and print the table; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(prog="python -m aobook.presets", description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=100, help="test sequences per scenario and variant (100)")
    parser.add_argument("--frames", type=int, default=100, help="frames per sequence (100)")
    parser.add_argument("--seed", type=int, default=2026, help="seed of the sequences, the same for all (2026)")
    parser.add_argument("--variant", action="append", default=None,
                        help="run only this variant (repeatable); all by default")
    parser.add_argument("--save", default="data/results/paper-preset.json", help="results file")
    args = parser.parse_args(argv)
    try:
        record = measure_variants(args.save, variants=args.variant, n_sequences=args.sequences,
                                  n_frames=args.frames, seed=args.seed,
                                  command="python -m aobook.presets " + " ".join(argv))
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print("\n".join(_table(record)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
