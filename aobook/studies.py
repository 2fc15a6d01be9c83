"""The paper's studies as data, and the run that reproduces each one at full scale.

Each study of Liu et al. (section 4) is one :class:`Study`: the system, the scenarios
(atmosphere, per-frame wind schedule and, for the guide-star SNR sweep, the test's
magnitude), the test protocol (sequences, frames, seed, cut-off frame, latency), the
predictors and the paper's values. The command line
(``python -m aobook reproduce STUDY``) and the study's chapter both read it from
:data:`STUDIES`, so a study is defined once.

:func:`reproduce` runs every scenario with the paper's protocol (1,000 test sequences of
100 frames), beside the zero-delay and delayed loops and the linear predictors fitted
for the scenario (:func:`scenario_references`; :data:`LINEAR_PREDICTORS`), and writes
``data/results/STUDY.json`` after each scenario, with the definition, the weights (path
and SHA-256), the commit, the wall time and every per-frame mean. An interrupted run
resumes with the first scenario it has not written; :func:`load_results` gives a
chapter the file only when it matches the study's definition and the weights on disk
(:func:`book_results` runs the study when it does not).

:func:`paper_comparison` sets each of the paper's values of a study beside ours, and
:func:`calibration_comparison` reruns the headline scenarios with the interaction matrix
poked at 1 rad, a small poke like the paper's simulator's (``python -m aobook calibration``).
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from aobook.atmosphere import eso35_profile, four_layer_profile, single_layer, wind_schedule
from aobook.config import SystemConfig
from aobook.evaluation import check_protocol, score_predictors
from aobook.loop import OpenLoopAO, simulate
from aobook.predictors import IteratedPredictor, LinearPredictor, StreamingLSTM, load_predictor
from aobook.predictors.storage import git_commit, sha256, write_json

__all__ = ["CALIBRATION_SCENARIOS", "LINEAR_PREDICTORS", "PAPER_FIGURES", "REFERENCE_PREDICTORS", "STUDIES",
           "Scenario", "Study", "book_results", "calibration_comparison", "load_results", "paper_comparison",
           "reproduce", "scenario_references"]

#: Folder of the shipped weights and results (the repository's ``data/``).
DATA = Path(__file__).resolve().parents[1] / "data"


@dataclass(frozen=True)
class Scenario:
    """One test atmosphere of a study.

    Parameters
    ----------
    name : str
        Label, e.g. ``"speed switching"``.
    profile : {"single", "four-layer", "eso35"}
        The turbulence profile (paper, section 4.4 for the last two).
    wind_speed, wind_direction : float
        Constant wind of a single layer (m/s, deg).
    same_direction : bool
        Multi-layer profiles: every layer along 0 deg instead of the paper's directions.
    speed_schedule, direction_schedule : tuple of float, optional
        Values taken in turn every 10 frames after frame 20 (``wind_schedule``), for
        every test sequence alike, as the paper's synthetic sequences (section 4.3).
    profile_seed : int
        Seed of the ESO profile's random integer directions.
    magnitude : float, optional
        Guide-star magnitude of this scenario's test; the study's when None.
    noise : bool
        ``False`` tests with the noise-free WFS (no photon and no read noise).
    """

    name: str
    profile: str = "single"
    wind_speed: float = 15.0
    wind_direction: float = 0.0
    same_direction: bool = False
    speed_schedule: tuple | None = None
    direction_schedule: tuple | None = None
    profile_seed: int = 35
    magnitude: float | None = None
    noise: bool = True

    def layer_profile(self, r0):
        """The :class:`~aobook.atmosphere.LayerProfile` of this scenario at Fried parameter ``r0`` (m)."""
        if self.profile == "single":
            return single_layer(r0=r0, wind_speed=self.wind_speed, wind_direction=self.wind_direction)
        if self.profile == "four-layer":
            return four_layer_profile(same_direction=self.same_direction, r0=r0)
        if self.profile == "eso35":
            directions = (0.0,) * 35 if self.same_direction else None
            return eso35_profile(r0=r0, wind_directions=directions, seed=self.profile_seed)
        raise ValueError(f"profile = {self.profile!r}; allowed: 'single', 'four-layer', 'eso35'")

    def winds(self, n_sequences, n_frames):
        """Per-frame ``(wind_speed, wind_direction)`` for ``simulate``, shape (n_sequences, n_frames).

        ``None`` where the scenario keeps the profile's constant wind.
        """
        def schedule(values):
            if values is None:
                return None
            return np.broadcast_to(wind_schedule(n_frames, values), (n_sequences, n_frames))
        return schedule(self.speed_schedule), schedule(self.direction_schedule)


#: The predictors that are not networks, as a study lists them in ``Study.linear``:
#: what each one knows and what it is fitted on (:func:`scenario_references`).
LINEAR_PREDICTORS = {
    "wind-known linear": "ridge LMMSE filter fitted on the scenario's own atmosphere and wind schedule",
    "wind-blind linear": "ridge LMMSE filter fitted on the network's random-wind recipe",
    "wind-blind EOF": "EOF filter (truncated SVD) fitted on the network's random-wind recipe",
    "adaptive": "forgetting-factor least squares learnt on each test sequence, from the wind-blind filter",
    "wind bank": "24 wind-sector filters (2 speeds x 12 directions, 8 frames) mixed by their recent errors",
}

#: The two lines every predictor is judged between (``DESIGN.md``): what knowing the
#: atmosphere is worth, and what a predictor that does not know it must beat.
REFERENCE_PREDICTORS = ("wind-known linear", "wind-blind linear")


@dataclass(frozen=True)
class Study:
    """One of the paper's studies, with its protocol and the paper's values.

    Parameters
    ----------
    name : str
        Slug of the study and of its chapter, e.g. ``"varying-wind"``.
    section : str
        Section of the paper.
    magnitude : float
        Guide-star magnitude of the test.
    r0 : float
        Fried parameter (m at 500 nm).
    scenarios : tuple of Scenario
    predictors : tuple of str
        Network predictors: names of weights in ``data/weights/`` (``"mag10"``), or
        ``"mag10 x2"`` for the one-frame network used twice.
    latency_frames : int
        Loop latency in frames.
    start_frame : int
        The paper's cut-off: means are taken from this frame on.
    paper : dict
        The paper's values, nm, keyed by what they measure.
    n_sequences, n_frames, seed : int
        Test protocol (the paper: 1,000 sequences of 100 frames; our unseen seed).
    n_fit : int
        Sequences each scenario's linear predictors are fitted on (600 of ``n_frames``
        for the wind-known one, 60,000 frames; 600 of 60 frames and their reversals for
        the wind-blind one).
    slope_errors : bool
        Also score every loop's RMS slope error (mas) against the measured and the
        ideal-WFS slopes (:func:`aobook.evaluation.score_predictors`).
    linear : tuple of str
        The predictors that are not networks, fitted for each scenario by
        :func:`scenario_references`; names from :data:`LINEAR_PREDICTORS` (all of
        them by default; :data:`REFERENCE_PREDICTORS` for the two reference lines only).
    """

    name: str
    section: str
    magnitude: float
    r0: float
    scenarios: tuple
    predictors: tuple = ("mag10",)
    latency_frames: int = 1
    start_frame: int = 20
    paper: dict = field(default_factory=dict)
    n_sequences: int = 1000
    n_frames: int = 100
    seed: int = 2026
    n_fit: int = 600
    slope_errors: bool = False
    linear: tuple = tuple(LINEAR_PREDICTORS)

    def __post_init__(self):
        unknown = [name for name in self.linear if name not in LINEAR_PREDICTORS]
        if unknown:
            raise ValueError(f"linear = {self.linear!r}: {unknown[0]!r} unknown; allowed: "
                             + ", ".join(repr(n) for n in LINEAR_PREDICTORS))

    def config(self, scenario):
        """The :class:`~aobook.config.SystemConfig` a scenario is tested with."""
        magnitude = self.magnitude if scenario.magnitude is None else scenario.magnitude
        return SystemConfig(magnitude=magnitude, noise=scenario.noise)

    def to_dict(self):
        """The definition as a JSON-serialisable dictionary (what a results file must match)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def weights_paths(self):
        """Weights file of each network predictor (``data/weights/NAME.pt``)."""
        return {name: DATA / "weights" / f"{name.split(' x')[0]}.pt" for name in self.predictors}


#: The paper's speed and direction schedules (section 4.3): one value held to frame 20,
#: then one per 10 frames, drawn once within 10-15 m/s and 0-45 deg.
_SPEEDS = (12.5, 10.0, 15.0, 11.0, 14.5, 10.5, 13.5, 15.0, 11.5)
_DIRECTIONS = (0.0, 45.0, 10.0, 40.0, 0.0, 35.0, 15.0, 45.0, 5.0)

#: Test magnitudes of the guide-star SNR sweep: the paper's 6 to 10, extended until WFS
#: noise dominates our loop as it did the paper's at magnitude 10.
_MAGNITUDES = tuple(float(m) for m in range(5, 15))

STUDIES = {
    study.name: study for study in (
        Study("training-regime", "4.1", magnitude=10.0, r0=0.16, start_frame=12,
              scenarios=(Scenario("15 m/s, 0 deg"),),
              paper={"delayed": 253.9, "mag10": 244.3, "zero-delay": 243.4}),
        Study("guide-star-snr", "4.2", magnitude=6.0, r0=0.16, start_frame=30,
              predictors=("mag10", "mag8", "noise-free"), slope_errors=True, n_sequences=500, n_fit=300,
              scenarios=tuple(Scenario(f"magnitude {m:g}", magnitude=m) for m in _MAGNITUDES)
              + (Scenario("noise-free WFS", noise=False),),
              paper={"mag10 sigma_pred max": 40.0, "mag10 sigma_pred min": 19.9, "sigma_bw mean": 78.3,
                     "sigma_bw std": 4.4, "zero-delay at magnitude 6": 157.1, "zero-delay at magnitude 10": 243.4}),
        Study("varying-wind", "4.3", magnitude=6.0, r0=0.16, start_frame=20,
              scenarios=(Scenario("speed switching", speed_schedule=_SPEEDS),
                         Scenario("direction switching", direction_schedule=_DIRECTIONS))),
        Study("multi-layer", "4.4", magnitude=6.0, r0=0.157, start_frame=20,
              scenarios=(Scenario("1 layer", wind_speed=9.21),
                         Scenario("4 layers", profile="four-layer"),
                         Scenario("35 layers", profile="eso35"),
                         Scenario("4 layers, one direction", profile="four-layer", same_direction=True),
                         Scenario("35 layers, one direction", profile="eso35", same_direction=True)),
              paper={"delayed": 167.9, "35 layers": 166.4, "4 layers": 164.6, "1 layer": 161.9,
                     "zero-delay": 159.2, "35 layers, one direction": 164.0, "4 layers, one direction": 162.4}),
        Study("two-frame-latency", "4.5", magnitude=6.0, r0=0.16, latency_frames=2, start_frame=30,
              predictors=("mag10-2frame", "mag10 x2"), scenarios=(Scenario("15 m/s, 0 deg"),),
              paper={"delayed": 225.6, "mag10-2frame": 166.9, "mag10 x2": 174.4, "zero-delay": 157.1}),
    )
}


#: The paper's figures that are not a study's loops (DESIGN.md, "The paper's figures to
#: recompute"): the networks' sizes (sections 3.2 and 4.2-4.5), the trainable parameters
#: of Mag-10 (one bias per gate, as Keras counts), its FLOP per frame (Table 2) and the
#: WFS SNR of the training sets (Table 3).
PAPER_FIGURES = {
    "mag10 sizes": (247, 226), "mag8 sizes": (247, 203), "noise-free sizes": (162, 114),
    "mag10-2frame sizes": (122, 171), "mag10 trainable parameters": 761_000,
    "mag10 FLOP first LSTM": 630_344, "mag10 FLOP second LSTM": 855_184, "mag10 FLOP FC": 32_544,
    "mag10 FLOP total": 1_518_072, "WFS SNR at magnitude 10": 17.6, "WFS SNR at magnitude 8": 52.5,
}


def scenario_references(config, study, scenario, latency_frames=1, progress=False):
    """The predictors of ``study.linear`` for one scenario, fitted on unseen sequences of their own.

    - ``"wind-known linear"``: fitted on ``study.n_fit`` sequences of the scenario's own
      atmosphere and wind schedule (another seed): what knowing the atmosphere buys;
    - ``"wind-blind linear"``: fitted on the random-wind single-layer recipe the network
      is trained on (r0 = 0.16 m), with time-reversed copies, at the study's magnitude
      (:func:`aobook.predictors.wind_blind_spec`);
    - ``"wind-blind EOF"``: the EOF filter (leading 50-400 modes of up to 8 frames,
      chosen on a validation split) on the same sequences;
    - ``"adaptive"``: an :class:`~aobook.predictors.AdaptivePredictor` of 2 frames that
      starts from the wind-blind fit of 2 frames and learns on each test sequence;
    - ``"wind bank"``: :func:`aobook.predictors.wind_bank` on the network's training
      range, ``study.n_fit // 3`` sequences of 60 frames per sector (200 for 600), each
      filter of 8 frames, or fewer where a sector's set gives less than 4 fitting rows
      per weight.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The scenario's system.
    study : Study
    scenario : Scenario
    latency_frames : int
        Horizon of the filters.
    progress : bool
        Show progress bars.

    Returns
    -------
    dict of str to predictor
        Each fitted one with its fitting set in ``metadata["fitting_set"]`` and the
        seconds of its fit in ``metadata["fit_s"]`` (the simulation of the set excluded,
        except for the bank's sector sets when they are not cached).
    """
    from aobook.datasets import generate_slopes
    from aobook.predictors import wind_bank, wind_blind_spec

    out = {}
    if "wind-known linear" in study.linear:
        speed, direction = scenario.winds(study.n_fit, study.n_frames)
        fit = simulate(config, scenario.layer_profile(study.r0), study.n_fit, study.n_frames,
                       seed=study.seed + 7001, latencies=(), progress=progress, wind_speed=speed,
                       wind_direction=direction)
        t0 = time.perf_counter()
        known = LinearPredictor.select(fit.slopes, latency_frames=latency_frames)
        known.metadata["fit_s"] = time.perf_counter() - t0
        known.metadata["fitting_set"] = {"scenario": dataclasses.asdict(scenario), "n_sequences": study.n_fit,
                                         "n_frames": study.n_frames, "seed": study.seed + 7001}
        out["wind-known linear"] = known
    if {"wind-blind linear", "wind-blind EOF", "adaptive"} & set(study.linear):     # the random-wind set
        spec = wind_blind_spec(n_sequences=study.n_fit)
        slopes = np.asarray(generate_slopes(config, spec, progress=progress))
        slopes = np.concatenate([slopes, slopes[:, ::-1]])
        fitting_set = {**dataclasses.asdict(spec), "time_reversed_copies": True}
        fitters = {
            "wind-blind linear": lambda: LinearPredictor.select(slopes, latency_frames=latency_frames),
            "wind-blind EOF": lambda: LinearPredictor.select(slopes, latency_frames=latency_frames,
                                                             n_modes=(50, 100, 200, 400)),
            "adaptive": lambda: _adaptive(slopes, latency_frames)}
        fits = {}
        for name in [n for n in fitters if n in study.linear]:
            t0 = time.perf_counter()
            fits[name] = fitters[name]()
            fits[name].metadata.update(fit_s=time.perf_counter() - t0, fitting_set=fitting_set)
        out.update(fits)
    if "wind bank" in study.linear:
        per_sector, sector_frames = max(2, study.n_fit // 3), 60
        # as many frames as leave 4 fitting rows per weight, up to wind_bank's 8: a small set
        # (a chapter's quick run) would otherwise fit each sector's filter to its noise
        rows = per_sector * (sector_frames - latency_frames)
        n_history = int(np.clip(rows // (4 * 72), 1, 8))
        t0 = time.perf_counter()
        out["wind bank"] = wind_bank(config, n_sequences=per_sector, n_frames=sector_frames, n_history=n_history,
                                     latency_frames=latency_frames, progress=progress)
        out["wind bank"].metadata["fitting_set"] = {"sectors": len(out["wind bank"].members),
                                                    "n_sequences_per_sector": per_sector, "n_frames": sector_frames}
        out["wind bank"].metadata["fit_s"] = time.perf_counter() - t0     # with any simulation not cached
    return {name: out[name] for name in study.linear}


def _adaptive(slopes, latency_frames):
    """The adaptive predictor of a study, starting from the wind-blind fit of its own history.

    Two frames and a ridge of 1e4, from ``tools/tune_predictors.py``'s scan
    (``data/results/predictor-tuning.json``). A lighter ridge lets 100 frames overfit
    its 10,440 weights (145 regressors x 72 slopes; 1e3: 7% worse than the prior); 1e4 and 1e5 stay within 0.2% of
    the prior: no setting learns much from one sequence.
    """
    from aobook.predictors import AdaptivePredictor

    prior = LinearPredictor.fit(slopes, n_history=2, latency_frames=latency_frames)
    return AdaptivePredictor(prior.n_slopes, n_history=2, latency_frames=latency_frames, prior=prior.weights,
                             ridge=1e4, metadata={"prior": dict(prior.metadata)})


def _network_predictors(study):
    """Streaming network predictors of a study, and the weights' identity, or a clear error."""
    missing = {name: path for name, path in study.weights_paths().items() if not path.is_file()}
    if missing:
        raise ValueError(f"study {study.name!r} needs weights that are not in data/weights/: "
                         + ", ".join(f"{name} ({path.name})" for name, path in missing.items())
                         + "; train them with python -m aobook train (see README.md)")
    out, identity = {}, {}
    for name, path in study.weights_paths().items():
        model, _ = load_predictor(path, expected={"n_slopes": 72})
        stream = StreamingLSTM(model)
        if name.endswith(" x2"):
            stream = IteratedPredictor(stream, n_steps=2)
        if stream.latency_frames != study.latency_frames:
            raise ValueError(f"predictor {name!r} predicts {stream.latency_frames} frames ahead; study "
                             f"{study.name!r} has latency_frames = {study.latency_frames}")
        out[name] = stream
        identity[name] = {"path": str(path.relative_to(DATA.parent)), "sha256": sha256(path)}
    return out, identity


def load_results(study, path=None):
    """The results of ``study`` from ``data/results/STUDY.json``, or None when they do not match.

    A file matches when it was written for this very definition, with the weights that
    are on disk now, and holds every scenario.
    """
    path = Path(path) if path is not None else DATA / "results" / f"{study.name}.json"
    if not path.is_file():
        return None
    record = json.loads(path.read_text())
    try:
        _, identity = _network_predictors(study)
    except ValueError:
        return None
    if record.get("study") != study.to_dict() or record.get("weights") != identity:
        return None
    if set(record.get("scenarios", {})) != {s.name for s in study.scenarios}:
        return None
    return record


def book_results(study, quick):
    """A chapter's results of ``study``: the stored file when it matches, else a run.

    The run is the study itself in full mode, and in quick mode one scenario (the first
    at the study's magnitude) on 8 sequences of 20 frames after the cut-off, each
    scenario's predictors fitted on 30 sequences. It goes to a scratch file: a chapter
    never writes to ``data/``.

    Parameters
    ----------
    study : Study
    quick : bool
        The book's quick mode (:data:`aobook.QUICK`).

    Returns
    -------
    record : dict
    source : str
        Where the record came from, for the chapter to print.
    """
    import tempfile

    record = load_results(study)
    if record is not None:
        return record, f"loaded from data/results/{study.name}.json"
    run = study
    if quick:
        keep = [s for s in study.scenarios if s.magnitude in (None, study.magnitude)][:1]
        run = dataclasses.replace(study, n_sequences=8, n_frames=study.start_frame + 20, n_fit=30,
                                  scenarios=tuple(keep))
    record = reproduce(run, save=Path(tempfile.mkdtemp()) / f"{study.name}.json", progress=False)
    return record, f"computed here, {run.n_sequences} sequences of {run.n_frames} frames per scenario"


def _merge_scenario(save, base, scenario_name, result, identity):
    """Add one scenario's result to the results file, re-read under a lock.

    Runs of other scenarios of the same study (``reproduce(scenarios=...)`` in parallel
    processes) write the same file; each re-reads it under ``fcntl.flock`` on
    ``save.lock`` and keeps the scenarios the others wrote, when they match.
    """
    save.parent.mkdir(parents=True, exist_ok=True)
    with open(save.with_name(save.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            record = base
            if save.exists():
                old = json.loads(save.read_text())
                if old.get("study") == base["study"] and old.get("weights") == identity:
                    record = old
            record["scenarios"][scenario_name] = result
            record.update(commit=git_commit(), command=base["command"],
                          wall_time_s=round(sum(s["wall_time_s"] for s in record["scenarios"].values()), 1))
            write_json(save, record)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return record


def reproduce(study, save=None, progress=True, command="", scenarios=None):
    """Run every scenario of ``study`` with its protocol and write its results file.

    Parameters
    ----------
    study : Study
    save : str or Path, optional
        Results file (default ``data/results/STUDY.json``), rewritten atomically after
        every scenario; scenarios already in it, for the same definition and weights,
        are not run again.
    progress : bool
        Show a bar over the scenarios and one per simulation.
    command : str
        The command line, recorded.
    scenarios : sequence of str, optional
        Names of the scenarios to run (default: all). Processes given disjoint subsets
        can run at once: each merges its scenarios into the file under a lock.

    Returns
    -------
    dict
        The record written (every scenario in the file, not only this run's).
    """
    check_protocol(study.n_sequences, study.n_frames, study.start_frame, study.latency_frames)
    names = [s.name for s in study.scenarios]
    if scenarios is not None:
        unknown = [name for name in scenarios if name not in names]
        if unknown or not scenarios:
            raise ValueError(f"scenarios = {list(scenarios)!r}: give names of {study.name!r}'s scenarios: "
                             + ", ".join(repr(n) for n in names))
    wanted = [s for s in study.scenarios if scenarios is None or s.name in scenarios]
    save = Path(save) if save is not None else DATA / "results" / f"{study.name}.json"
    networks, identity = _network_predictors(study)
    record = {"study": study.to_dict(), "weights": identity, "scenarios": {}, "command": command}
    if save.exists():
        old = json.loads(save.read_text())
        if old.get("study") == record["study"] and old.get("weights") == identity:
            record = old
    bar = tqdm(wanted, desc=f"reproduce {study.name}", unit="scenario", disable=not progress)
    systems = {}
    for scenario in bar:
        if scenario.name in record["scenarios"]:
            continue
        t0 = time.perf_counter()
        config = study.config(scenario)
        if config not in systems:
            systems[config] = OpenLoopAO(config)
        system = systems[config]
        refs = scenario_references(config, study, scenario, study.latency_frames, progress=progress)
        speed, direction = scenario.winds(study.n_sequences, study.n_frames)
        scores = score_predictors(config, scenario.layer_profile(study.r0), {**networks, **refs}, study.n_sequences,
                                  study.n_frames, seed=study.seed, start_frame=study.start_frame,
                                  latency_frames=study.latency_frames, system=system, progress=progress,
                                  wind_speed=speed, wind_direction=direction, slope_errors=study.slope_errors)
        result = {
            **scores.summary(), "linear": {k: p.metadata for k, p in refs.items()},
            "wind_speed_per_frame": None if speed is None else speed[0].tolist(),
            "wind_direction_per_frame": None if direction is None else direction[0].tolist(),
            "wall_time_s": round(time.perf_counter() - t0, 1), "command": command}
        record = _merge_scenario(save, {**record, "command": command}, scenario.name, result, identity)
    return record


def paper_comparison(study, record):
    """Each of the paper's values of ``study`` beside ours, from a results record.

    A key of ``study.paper`` is read as a loop of the study's only scenario (the
    training-regime and two-frame studies), as a scenario, whose value is the first
    network's (multi-layer; its ``"delayed"`` and ``"zero-delay"`` are the single
    layer's loops), or, for the guide-star sweep, as a statistic over the magnitudes up
    to 10: sigma_pred of Mag-10 (max, min) and sigma_BW (mean, std), or a zero-delay WFE
    at one magnitude.

    Parameters
    ----------
    study : Study
    record : dict
        Its results (:func:`load_results` or :func:`reproduce`).

    Returns
    -------
    list of dict
        ``quantity``, ``paper`` and ``ours`` (nm), in the order of ``study.paper``.

    Raises
    ------
    ValueError
        When the record lacks a scenario or loop a key needs, naming it.
    """
    scenarios = record["scenarios"]

    def loops(name):
        if name not in scenarios:
            raise ValueError(f"results of {study.name!r} lack scenario {name!r}; run python -m aobook reproduce "
                             f"{study.name}")
        return scenarios[name]["loops"]

    network = study.predictors[0]
    first = study.scenarios[0].name
    magnitudes = [s for s in study.scenarios if s.magnitude is not None and s.magnitude <= 10 and s.noise]
    rows = []
    for key, paper in study.paper.items():
        if key.endswith(("sigma_pred max", "sigma_pred min")):
            values = [loops(s.name)[key.split()[0]]["sigma_nm"] for s in magnitudes]
            ours = max(values) if key.endswith("max") else min(values)
        elif key.startswith("sigma_bw"):
            values = [scenarios[s.name]["sigma_bw_nm"] for s in magnitudes if s.name in scenarios]
            if len(values) != len(magnitudes):
                raise ValueError(f"results of {study.name!r} lack magnitudes up to 10")
            ours = float(np.mean(values) if key.endswith("mean") else np.std(values, ddof=1))
        elif key.startswith("zero-delay at magnitude "):
            ours = loops(f"magnitude {key.rsplit(' ', 1)[1]}")["zero-delay"]["mean_nm"]
        elif key in {s.name for s in study.scenarios}:
            ours = loops(key)[network]["mean_nm"]
        else:
            if key not in loops(first):
                raise ValueError(f"results of {study.name!r}, scenario {first!r}, lack loop {key!r}")
            ours = loops(first)[key]["mean_nm"]
        rows.append({"quantity": key, "paper": float(paper), "ours": float(ours)})
    return rows


#: The headline scenarios :func:`calibration_comparison` recomputes: (study, scenario).
CALIBRATION_SCENARIOS = (("training-regime", "15 m/s, 0 deg"), ("guide-star-snr", "magnitude 6"),
                         ("guide-star-snr", "magnitude 10"), ("multi-layer", "1 layer"),
                         ("two-frame-latency", "15 m/s, 0 deg"))


def calibration_comparison(save, pokes=(20.0, 1.0), n_sequences=200, command="", progress=True):
    """The headline WFEs with the interaction matrix poked at each amplitude of ``pokes``.

    Soapy, the paper's simulator, calibrates with a small poke (its ``iMatValue``, 10 nm
    or 0.126 rad at 500 nm, which 1 rad stands for within 1%: ``benchmarks/soapy_loop.py``);
    aobook pokes 20 rad (``SystemConfig.calibration_poke``; DESIGN.md, "Calibration").
    For each scenario of :data:`CALIBRATION_SCENARIOS` and each poke this runs the
    study's protocol (its seed, frames, cut-off, latency and networks, no linear
    predictors) on ``n_sequences`` sequences: the same phase and slopes at every poke,
    only the control matrix differs.

    Parameters
    ----------
    save : str or Path
        Results file, rewritten atomically after every scenario and poke; entries
        already in it for the same definition and weights are not run again.
    pokes : sequence of float
        Poke amplitudes (rad at 500 nm).
    n_sequences : int
        Test sequences per scenario and poke.
    command : str
        The command line, recorded.
    progress : bool
        Show progress bars.

    Returns
    -------
    dict
        ``runs[f"{study} / {scenario} / poke {poke:g}"]`` holds :meth:`LoopScores.summary`.
    """
    for name, _ in CALIBRATION_SCENARIOS:
        study = STUDIES[name]
        check_protocol(n_sequences, study.n_frames, study.start_frame, study.latency_frames)
    if not pokes or any(not p > 0 for p in pokes):
        raise ValueError(f"pokes = {pokes!r} must be positive amplitudes (rad)")
    save = Path(save)
    definition = {"scenarios": [list(pair) for pair in CALIBRATION_SCENARIOS], "pokes": [float(p) for p in pokes],
                  "n_sequences": int(n_sequences),
                  "studies": {name: STUDIES[name].to_dict() for name, _ in CALIBRATION_SCENARIOS}}
    networks, identity = {}, {}
    for name, _ in CALIBRATION_SCENARIOS:
        networks[name], study_identity = _network_predictors(STUDIES[name])
        identity.update(study_identity)
    record = {"definition": definition, "weights": identity, "runs": {}, "command": command}
    if save.exists():
        old = json.loads(save.read_text())
        if old.get("definition") == definition and old.get("weights") == identity:
            record = old
    jobs = [(name, scenario, poke) for name, scenario in CALIBRATION_SCENARIOS for poke in pokes]
    for name, scenario_name, poke in tqdm(jobs, desc="calibration", unit="run", disable=not progress):
        key = f"{name} / {scenario_name} / poke {poke:g}"
        if key in record["runs"]:
            continue
        study = STUDIES[name]
        scenario = next(s for s in study.scenarios if s.name == scenario_name)
        config = study.config(scenario).replace(calibration_poke=float(poke))
        t0 = time.perf_counter()
        speed, direction = scenario.winds(n_sequences, study.n_frames)
        scores = score_predictors(config, scenario.layer_profile(study.r0), networks[name], n_sequences,
                                  study.n_frames,
                                  seed=study.seed, start_frame=study.start_frame, latency_frames=study.latency_frames,
                                  progress=progress, wind_speed=speed, wind_direction=direction)
        record["runs"][key] = {**scores.summary(), "calibration_poke": float(poke),
                               "wall_time_s": round(time.perf_counter() - t0, 1)}
        record.update(commit=git_commit(), command=command)
        write_json(save, record)
    return record
