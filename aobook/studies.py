"""The paper's studies as data, and the run that reproduces each one at full scale.

Each study of Liu et al. (section 4) is one :class:`Study`: the system, the scenarios
(atmosphere, per-frame wind schedule and, for the guide-star SNR sweep, the test's
magnitude), the test protocol (sequences, frames, seed, cut-off frame, latency), the
networks and baselines it scores, the paper's values and the smaller run that the
book's quick mode makes of it. The command line (``python -m aobook reproduce STUDY``)
and the study's chapter both read it from :data:`STUDIES`, so a study is defined once.

:func:`reproduce` runs every scenario with the paper's protocol (1,000 test sequences of
100 frames), beside the zero-delay and delayed loops and the baselines fitted for the
scenario (:data:`aobook.baselines.BASELINES`), and writes ``data/results/STUDY.json``
through :class:`aobook.results.ResultsFile`. The file is matched loop by loop: a
scenario's entry holds its definition and the identity of every loop in it (the
weights' SHA-256 of a network, the tuning constants of a baseline), so that a rerun
computes only the loops that are missing or stale, on the same test sequences, and
keeps every other. :func:`load_results` gives a chapter the file only when every loop
the study asks for is there and valid (:func:`book_results` runs the study when not).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from aobook.atmosphere import eso35_profile, four_layer_profile, single_layer, wind_schedule
from aobook import baselines as registry
from aobook.baselines import REFERENCE_BASELINES, FittingData
from aobook.closed_loop import INTEGRATOR_GAINS, POLC_GAINS, Identification
from aobook.comparison import PaperValue
from aobook.config import SYSTEMS, SystemConfig, system_config
from aobook.evaluation import check_protocol, score_predictors
from aobook.loop import OpenLoopAO
from aobook.metrics import paired_difference
from aobook.predictors import IteratedPredictor, StreamingLSTM, load_predictor
from aobook.provenance import sha256
from aobook.results import DATA, ResultsFile, jsonable
from aobook.telemetry import (KALMAN_LINES, TELEMETRY, TELESCOPE_VIBRATIONS, TelemetryStudy, load_telemetry,
                              reproduce_telemetry)
from aobook.wfs import n_slopes

__all__ = ["CLOSED_LOOP", "DATA", "PAPER_FIGURES", "SCHEMA", "STUDIES", "ClosedLoopScenario", "ClosedLoopStudy",
           "Scenario", "Study", "all_studies", "book_results", "load_results", "network_predictors", "reproduce"]

#: Folder of the shipped weights and results (the repository's ``data/``).

#: Version of the layout of a study's results file.
SCHEMA = 2

#: The loops every scenario holds besides its predictors.
_REFERENCE_LOOPS = ("zero-delay", "delayed")

#: Relative agreement a rerun's zero-delay loop must have with the stored one before
#: new loops are added beside the stored ones (the same seeds give the same phase).
_RERUN_TOLERANCE = 1e-6


def _definition(obj, added):
    """A dataclass as a JSON-serialisable dictionary, without the ``added`` fields that hold their defaults.

    Fields added after results were first stored are left out while they hold their
    defaults, so that the stored definitions, which results are matched on, still match.
    """
    defaults = {f.name: f.default for f in dataclasses.fields(obj) if f.name in added}
    return {key: value for key, value in jsonable(dataclasses.asdict(obj)).items()
            if not (key in defaults and getattr(obj, key) == defaults[key])}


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
    boiling : float, optional
        Boiling rate of every layer, the per-frame autoregressive coefficient in (0, 1]
        of each Fourier mode (:class:`~aobook.atmosphere.LayerProfile`); None: frozen flow.
    boiling_time : float, optional
        Boiling time of every layer's outer-scale mode (s), smaller eddies boiling faster
        (:func:`~aobook.atmosphere.boiling_coefficient`); None: no such boiling.
    r0 : float, optional
        Fried parameter of this scenario's atmosphere (m at 500 nm); the study's when None.
    L0 : float
        Outer scale (m).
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
    boiling: float | None = None
    boiling_time: float | None = None
    r0: float | None = None
    L0: float = 25.0

    def definition(self):
        """The scenario as its results entry records it: the fields added after ``noise`` only where set.

        The entries stored before these fields existed thus still match.
        """
        return _definition(self, added=("boiling", "boiling_time", "r0", "L0"))

    def layer_profile(self, r0):
        """The :class:`~aobook.atmosphere.LayerProfile` of this scenario; ``r0`` (m) is the study's.

        The scenario's own ``r0``, where it has one, takes its place.
        """
        profile = self._frozen_profile(r0 if self.r0 is None else self.r0)
        return dataclasses.replace(profile, boiling=self.boiling, boiling_time=self.boiling_time)

    def _frozen_profile(self, r0):
        """The profile's layers and winds, before any boiling."""
        if self.profile == "single":
            return single_layer(r0=r0, L0=self.L0, wind_speed=self.wind_speed, wind_direction=self.wind_direction)
        if self.profile == "four-layer":
            return four_layer_profile(same_direction=self.same_direction, r0=r0, L0=self.L0)
        if self.profile == "eso35":
            directions = (0.0,) * 35 if self.same_direction else None
            return eso35_profile(r0=r0, L0=self.L0, wind_directions=directions, seed=self.profile_seed)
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
    generalists : tuple of str
        Networks trained across conditions rather than at the study's (``"generalist"``,
        or ``"generalist x2"``), named as ``predictors`` are. They are trained on the
        default system only, so :meth:`on` another system leaves them out.
    baselines : tuple of str
        The predictors that are not networks, names of
        :data:`aobook.baselines.BASELINES`, each fitted for every scenario.
    latency_frames : int
        Loop latency in frames.
    start_frame : int
        The paper's cut-off: means are taken from this frame on.
    paper : tuple of aobook.comparison.PaperValue
        The paper's values and the loops ours are read from.
    n_sequences, n_frames, seed : int
        Test protocol (the paper: 1,000 sequences of 100 frames; our unseen seed).
    n_fit : int
        Sequences each scenario's fitting sets hold (:class:`aobook.baselines.FittingData`).
    slope_errors : bool
        Also score every loop's RMS slope error (mas) against the measured and the
        ideal-WFS slopes (:func:`aobook.evaluation.score_predictors`).
    quick : dict
        What the book's quick mode changes (:meth:`quick_run`): any of the fields
        above, and ``"scenarios"`` as a tuple of names.
    system : str
        The named system of :data:`aobook.config.SYSTEMS` the study is run on:
        ``"default"`` (the paper's Table 1) or ``"paper"`` (:meth:`SystemConfig.paper
        <aobook.config.SystemConfig.paper>`), whose networks are the weights named
        ``SYSTEM-NAME.pt`` and whose results go to ``data/results/SYSTEM/`` (:meth:`on`).
    """

    name: str
    section: str
    magnitude: float
    r0: float
    scenarios: tuple
    predictors: tuple = ("mag10",)
    generalists: tuple = ()
    baselines: tuple = ()
    latency_frames: int = 1
    start_frame: int = 20
    paper: tuple = ()
    n_sequences: int = 1000
    n_frames: int = 100
    seed: int = 2026
    n_fit: int = 600
    slope_errors: bool = False
    quick: dict = field(default_factory=dict)
    system: str = "default"

    def __post_init__(self):
        if self.system not in SYSTEMS:
            raise ValueError(f"system = {self.system!r} is unknown; allowed: "
                             + ", ".join(repr(n) for n in SYSTEMS))
        unknown = [name for name in self.baselines if name not in registry.BASELINES]
        if unknown:
            raise ValueError(f"baselines = {self.baselines!r}: {unknown[0]!r} unknown; registered: "
                             + ", ".join(repr(n) for n in registry.BASELINES))
        names = [s.name for s in self.scenarios]
        if len(set(names)) != len(names):
            raise ValueError(f"study {self.name!r}: scenario names must be unique, got {names}")

    def on(self, system):
        """The same study run on the named ``system`` (:data:`aobook.config.SYSTEMS`).

        Off the default system it has no generalists: they are trained on the default one.
        """
        return dataclasses.replace(self, system=system, generalists=self.generalists if system == "default" else ())

    def config(self, scenario):
        """The :class:`~aobook.config.SystemConfig` a scenario is tested with."""
        magnitude = self.magnitude if scenario.magnitude is None else scenario.magnitude
        return system_config(self.system, magnitude=magnitude, noise=scenario.noise)

    def to_dict(self):
        """The whole definition as a JSON-serialisable dictionary.

        ``system`` is left out on the default system and ``generalists`` when there are
        none, so that the stored results, which are matched on this definition, hold as
        they were written before these fields existed; each scenario is its
        :meth:`Scenario.definition`.
        """
        out = _definition(self, added=("system", "generalists"))
        out["scenarios"] = [scenario.definition() for scenario in self.scenarios]
        return out

    @property
    def results_path(self):
        """The study's results file: ``data/results/STUDY.json``, or ``data/results/SYSTEM/STUDY.json``."""
        folder = DATA / "results" if self.system == "default" else DATA / "results" / self.system
        return folder / f"{self.name}.json"

    def protocol(self):
        """What every loop of a results file shares: the definition without its loops and scenarios.

        The networks, baselines, scenarios, paper values and quick mode are left out:
        they are matched entry by entry, or do not change a result.
        """
        out = self.to_dict()
        for key in ("predictors", "generalists", "baselines", "scenarios", "paper", "quick"):
            out.pop(key, None)
        return out

    @property
    def paper_figures(self):
        """The paper's values by quantity (nm)."""
        return {entry.quantity: entry.value for entry in self.paper}

    def networks(self):
        """The network loops: the study's own networks, then the generalists."""
        return tuple(self.predictors) + tuple(self.generalists)

    def loops(self):
        """The predictor loops of every scenario: the networks, then the baselines."""
        return self.networks() + tuple(self.baselines)

    def weights_paths(self):
        """Weights file of each network (:meth:`networks`): ``data/weights/NAME.pt``.

        Off the default system the file is ``data/weights/SYSTEM-NAME.pt``: a network is
        trained on the system it is tested on (``python -m aobook train --system
        SYSTEM``), so that its input has the noise and response it learnt.
        """
        prefix = "" if self.system == "default" else f"{self.system}-"
        return {name: DATA / "weights" / f"{prefix}{name.split(' x')[0]}.pt" for name in self.networks()}

    def quick_run(self):
        """The smaller study the book's quick mode runs.

        By default the first scenario at the study's magnitude, on 8 sequences of 20
        frames after the cut-off, its baselines fitted on 30 sequences; ``quick``
        overrides any of these.
        """
        changes = {"n_sequences": 8, "n_frames": self.start_frame + 20, "n_fit": 30, **self.quick}
        names = changes.pop("scenarios", None)
        if names is None:
            names = [s.name for s in self.scenarios if s.magnitude in (None, self.magnitude)][:1]
        unknown = [n for n in names if n not in {s.name for s in self.scenarios}]
        if unknown:
            raise ValueError(f"study {self.name!r}: quick scenarios {unknown} are not among its scenarios")
        return dataclasses.replace(self, scenarios=tuple(s for s in self.scenarios if s.name in names), quick={},
                                   **changes)

#: The paper's speed and direction schedules (section 4.3): one value held to frame 20,
#: then one per 10 frames, drawn once within 10-15 m/s and 0-45 deg.
_SPEEDS = (12.5, 10.0, 15.0, 11.0, 14.5, 10.5, 13.5, 15.0, 11.5)
_DIRECTIONS = (0.0, 45.0, 10.0, 40.0, 0.0, 35.0, 15.0, 45.0, 5.0)

#: Test magnitudes of the guide-star SNR sweep: the paper's 6 to 10, extended until WFS
#: noise dominates our loop as it did the paper's at magnitude 10.
_MAGNITUDES = tuple(float(m) for m in range(5, 15))

#: The baselines of the paper's studies: every one of :data:`aobook.baselines.BASELINES`.
_ALL_BASELINES = tuple(registry.BASELINES)

#: The networks trained across conditions that every study of the default system runs
#: (``data/weights/NAME.pt``): the generalist, and the same network and training set
#: trained with the relative loss (``TrainingRegime.relative_loss``).
GENERALISTS = ("generalist", "generalist-relative")


def _means(scenario=None, kind="absolute", **loops):
    """The paper's mean WFEs of one scenario, one :class:`PaperValue` per loop (quantity = loop)."""
    return tuple(PaperValue(loop, value, loop, scenario=scenario, kind=kind) for loop, value in loops.items())


STUDIES = {
    study.name: study for study in (
        Study("training-regime", "4.1", magnitude=10.0, r0=0.16, start_frame=12,
              scenarios=(Scenario("15 m/s, 0 deg"),), generalists=GENERALISTS, baselines=_ALL_BASELINES,
              paper=_means(delayed=253.9, mag10=244.3, **{"zero-delay": 243.4})),
        Study("guide-star-snr", "4.2", magnitude=6.0, r0=0.16, start_frame=30,
              predictors=("mag10", "mag8", "noise-free"), generalists=GENERALISTS, slope_errors=True,
              n_sequences=500, n_fit=300,
              scenarios=tuple(Scenario(f"magnitude {m:g}", magnitude=m) for m in _MAGNITUDES)
              + (Scenario("noise-free WFS", noise=False),), baselines=_ALL_BASELINES,
              paper=(PaperValue("mag10 sigma_pred max", 40.0, "mag10", statistic="sigma max", kind="sigma_pred"),
                     PaperValue("mag10 sigma_pred min", 19.9, "mag10", statistic="sigma min", kind="sigma_pred"),
                     PaperValue("sigma_bw mean", 78.3, "delayed", statistic="sigma mean", kind="sigma_bw"),
                     PaperValue("sigma_bw std", 4.4, "delayed", statistic="sigma std", kind="sigma_bw std"),
                     PaperValue("zero-delay at magnitude 6", 157.1, "zero-delay", scenario="magnitude 6"),
                     PaperValue("zero-delay at magnitude 10", 243.4, "zero-delay", scenario="magnitude 10")),
              quick={"n_sequences": 6, "n_frames": 40, "n_fit": 40, "baselines": REFERENCE_BASELINES,
                     "scenarios": ("magnitude 6", "magnitude 10", "magnitude 14", "noise-free WFS")}),
        Study("varying-wind", "4.3", magnitude=6.0, r0=0.16, start_frame=20,
              scenarios=(Scenario("speed switching", speed_schedule=_SPEEDS),
                         Scenario("direction switching", direction_schedule=_DIRECTIONS)),
              generalists=GENERALISTS, baselines=_ALL_BASELINES,
              quick={"n_sequences": 8, "n_frames": 100, "n_fit": 60, "baselines": REFERENCE_BASELINES,
                     "scenarios": ("speed switching", "direction switching")}),
        Study("multi-layer", "4.4", magnitude=6.0, r0=0.157, start_frame=20,
              scenarios=(Scenario("1 layer", wind_speed=9.21),
                         Scenario("4 layers", profile="four-layer"),
                         Scenario("35 layers", profile="eso35"),
                         Scenario("4 layers, one direction", profile="four-layer", same_direction=True),
                         Scenario("35 layers, one direction", profile="eso35", same_direction=True)),
              generalists=GENERALISTS, baselines=_ALL_BASELINES,
              paper=(PaperValue("delayed", 167.9, "delayed", scenario="1 layer"),
                     *(PaperValue(name, value, "mag10", scenario=name) for name, value in (
                         ("35 layers", 166.4), ("4 layers", 164.6), ("1 layer", 161.9))),
                     PaperValue("zero-delay", 159.2, "zero-delay", scenario="1 layer"),
                     *(PaperValue(name, value, "mag10", scenario=name) for name, value in (
                         ("35 layers, one direction", 164.0), ("4 layers, one direction", 162.4)))),
              quick={"n_sequences": 8, "n_frames": 50, "n_fit": 30, "baselines": REFERENCE_BASELINES,
                     "scenarios": ("1 layer", "4 layers", "35 layers", "4 layers, one direction",
                                   "35 layers, one direction")}),
        Study("two-frame-latency", "4.5", magnitude=6.0, r0=0.16, latency_frames=2, start_frame=30,
              predictors=("mag10-2frame", "mag10 x2"), generalists=tuple(f"{name} x2" for name in GENERALISTS),
              scenarios=(Scenario("15 m/s, 0 deg"),), baselines=_ALL_BASELINES,
              paper=_means(delayed=225.6, **{"mag10-2frame": 166.9, "mag10 x2": 174.4, "zero-delay": 157.1}),
              quick={"n_sequences": 8, "n_frames": 60, "n_fit": 60, "baselines": REFERENCE_BASELINES}),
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


def network_predictors(study, names=None):
    """Streaming network predictors of a study and each one's identity, or a clear error.

    Parameters
    ----------
    study : Study
    names : sequence of str, optional
        The networks to load (default: all of :meth:`Study.networks`).

    Returns
    -------
    predictors : dict of str to StreamingPredictor
    identities : dict of str to dict
        ``{"weights": {"path", "sha256"}}``, and ``"n_steps"`` for a network used twice.
    """
    paths = study.weights_paths()
    if names is not None:
        unknown = [name for name in names if name not in paths]
        if unknown:
            raise ValueError(f"names = {list(names)!r}: {unknown[0]!r} is not a network of study {study.name!r}; "
                             "its networks: " + ", ".join(repr(n) for n in paths))
        paths = {name: paths[name] for name in names}
    missing = {name: path for name, path in paths.items() if not path.is_file()}
    if missing:
        raise ValueError(f"study {study.name!r} needs weights that are not in data/weights/: "
                         + ", ".join(f"{name} ({path.name})" for name, path in missing.items())
                         + f"; train them with python -m aobook train --system {study.system} (see README.md)")
    out, identities = {}, {}
    slopes = n_slopes(study.config(study.scenarios[0]))
    for name, path in paths.items():
        weights = {"path": path.relative_to(DATA.parent).as_posix() if path.is_relative_to(DATA.parent)
                   else str(path), "sha256": sha256(path)}
        model, _ = load_predictor(path, expected={"n_slopes": slopes})
        stream = StreamingLSTM(model, metadata={"weights": weights})
        identities[name] = {"weights": weights}
        if name.endswith(" x2"):
            stream = IteratedPredictor(stream, n_steps=2)
            identities[name]["n_steps"] = 2
        if stream.latency_frames != study.latency_frames:
            raise ValueError(f"predictor {name!r} predicts {stream.latency_frames} frames ahead; study "
                             f"{study.name!r} has latency_frames = {study.latency_frames}")
        out[name] = stream
    return out, identities


def _loops_and_identities(study):
    """The networks of ``study``, and the identity of each of its predictor loops.

    A network's identity is its weights' SHA-256, a baseline's its tuning constants.
    """
    networks, identities = network_predictors(study)
    return networks, {**identities, **{name: registry.BASELINES[name].identity() for name in study.baselines}}


def _store(study, path=None):
    path = Path(path) if path is not None else study.results_path
    return ResultsFile(path, match={"schema": SCHEMA, "protocol": study.protocol()}, entries="scenarios")


def _valid_loops(entry, scenario, identities):
    """The loops of a stored scenario ``entry`` that still hold for ``scenario`` and these identities."""
    if entry is None or entry.get("definition") != scenario.definition():
        return set()
    stored = entry.get("identities", {})
    return set(_REFERENCE_LOOPS) | {name for name, identity in identities.items()
                                    if name in entry["loops"] and stored.get(name) == jsonable(identity)}


def load_results(study, path=None):
    """The results of ``study`` from ``data/results/STUDY.json``, or None when they do not hold.

    They hold when the file was written for this protocol and every scenario of the
    study has every loop it asks for, made from the same scenario definition, the
    weights on disk now and the baselines' current constants. Loops and scenarios the
    study does not ask for may be there too.
    """
    if isinstance(study, TelemetryStudy):
        return load_telemetry(study, path)
    if isinstance(study, ClosedLoopStudy):
        record = _store(study, path).load()
        if record is None or not all(_closed_loop_valid(record["scenarios"].get(s.name), study, s)
                                     for s in study.scenarios):
            return None
        return record
    try:
        _, identities = _loops_and_identities(study)
    except ValueError:
        return None
    record = _store(study, path).load()
    if record is None:
        return None
    needed = set(_REFERENCE_LOOPS) | set(identities)
    for scenario in study.scenarios:
        if not needed <= _valid_loops(record["scenarios"].get(scenario.name), scenario, identities):
            return None
    return record


def book_results(study, quick, stored=True):
    """A chapter's results of ``study``: the stored file when it holds, else a run.

    The run is the study itself in full mode, and in quick mode :meth:`Study.quick_run`.
    It goes to a scratch file: a chapter never writes to ``data/``. In full mode the
    scratch file starts as a copy of the stored one, so that only the scenarios and loops
    it lacks are computed.

    Parameters
    ----------
    study : Study
    quick : bool
        The book's quick mode (:data:`aobook.QUICK`).
    stored : bool
        In quick mode, use the stored full-scale file too when it holds (the chapters
        that gather every study); a study's own chapter passes False, so that its quick
        mode runs the study's computation.

    Returns
    -------
    record : dict
    source : str
        Where the record came from, for the chapter to print.
    """
    import shutil
    import tempfile

    stored_file = study.results_path
    where = stored_file.relative_to(DATA.parent).as_posix()
    if stored or not quick:
        record = load_results(study)
        if record is not None:
            return record, f"loaded from {where}"
    run = study.quick_run() if quick else study
    save = Path(tempfile.mkdtemp()) / stored_file.name
    if not quick and stored_file.is_file():      # a scratch copy: only what it lacks is computed
        shutil.copyfile(stored_file, save)
    record = reproduce(run, save=save, progress=False)
    how = "computed here" if quick else f"computed here where {where} lacks it"
    return record, f"{how}, {run.n_sequences} sequences of {run.n_frames} frames per scenario"


def _pair(values, reference):
    """Mean per-sequence difference (nm) and its standard error, from two lists of per-sequence means."""
    return list(paired_difference(values, reference))


def _merge_entry(entry, new):
    """A scenario entry with the loops of ``new`` added to (or replacing) those of ``entry``.

    ``new`` was computed on the same test sequences; its zero-delay loop must match the
    stored one, or the stored loops are not comparable with it. The reference loops are
    kept as stored unless they lack per-sequence means. Pairs of a new loop and a stored
    one are computed from their per-sequence means where both have them.
    """
    if entry is None or entry["definition"] != new["definition"]:
        return new
    stored, fresh = entry["loops"]["zero-delay"]["mean_nm"], new["loops"]["zero-delay"]["mean_nm"]
    if abs(stored - fresh) > _RERUN_TOLERANCE * abs(stored):
        raise ValueError(f"the stored zero-delay loop ({stored:.6f} nm) is not what the same test sequences give "
                         f"now ({fresh:.6f} nm): the simulator has changed since the file was written, so its "
                         f"loops cannot be kept; remove the file and rerun the whole study")
    added = [name for name in new["loops"] if name not in _REFERENCE_LOOPS
             or "per_sequence_mean_nm" not in entry["loops"].get(name, {})]
    merged = dict(entry)
    merged["loops"] = {name: loop for name, loop in entry["loops"].items() if name not in added}
    merged["paired"] = {key: value for key, value in entry["paired"].items()
                        if not any(name in added for name in key.split(" - "))}
    merged["loops"].update({name: new["loops"][name] for name in added})
    merged["paired"].update(new["paired"])
    for name in added:
        ours = new["loops"][name].get("per_sequence_mean_nm")
        for other, loop in merged["loops"].items():
            theirs = loop.get("per_sequence_mean_nm")
            if other in new["loops"] or ours is None or theirs is None:
                continue
            merged["paired"][f"{name} - {other}"] = _pair(ours, theirs)
            merged["paired"][f"{other} - {name}"] = _pair(theirs, ours)
    for key in ("identities", "fits"):
        merged[key] = {**entry.get(key, {}), **new[key]}
    if "slope_error_mas" in new:                      # the added loops' slope errors, beside the stored ones'
        merged["slope_error_mas"] = {
            reference: {**entry.get("slope_error_mas", {}).get(reference, {}),
                        **{name: errors[name] for name in added}}
            for reference, errors in new["slope_error_mas"].items()}
    merged["wall_time_s"] = round(entry.get("wall_time_s", 0.0) + new["wall_time_s"], 1)
    return merged


def reproduce(study, save=None, progress=True, command="", scenarios=None):
    """Run the loops of ``study`` that its results file lacks, with its protocol, and store them.

    For every scenario the loops that are missing or stale (another scenario
    definition, other weights, other baseline constants) are computed on the study's
    test sequences (its seed) and added to the file, which keeps every other loop. A
    stored loop without per-sequence means (a file written before they were recorded)
    is computed again beside them, so that every added loop is paired with every loop.

    Parameters
    ----------
    study : Study
    save : str or Path, optional
        Results file (default ``data/results/STUDY.json``), rewritten atomically after
        every scenario under a lock.
    progress : bool
        Show a bar over the scenarios and one per simulation.
    command : str
        The command line that regenerates the whole file, recorded.
    scenarios : sequence of str, optional
        Names of the scenarios to run (default: all). Processes given disjoint subsets
        can run at once: each merges its scenarios into the file under the lock.

    Returns
    -------
    dict
        The record written (every scenario in the file, not only this run's).
    """
    if isinstance(study, TelemetryStudy):
        return reproduce_telemetry(study, save=save, progress=progress, command=command, scenarios=scenarios)
    check_protocol(study.n_sequences, study.n_frames, study.start_frame, study.latency_frames)
    names = [s.name for s in study.scenarios]
    if scenarios is not None:
        unknown = [name for name in scenarios if name not in names]
        if unknown or not scenarios:
            raise ValueError(f"scenarios = {list(scenarios)!r}: give names of {study.name!r}'s scenarios: "
                             + ", ".join(repr(n) for n in names))
    if isinstance(study, ClosedLoopStudy):
        return _reproduce_closed_loop(study, save, progress, command, scenarios)
    wanted = [s for s in study.scenarios if scenarios is None or s.name in scenarios]
    store = _store(study, save)
    networks, identities = _loops_and_identities(study)
    bar = tqdm(wanted, desc=f"reproduce {study.name}", unit="scenario", disable=not progress)
    systems = {}
    record = store.load()
    for scenario in bar:
        entry = store.entries().get(scenario.name)
        valid = _valid_loops(entry, scenario, identities)
        missing = [name for name in study.loops() if name not in valid]
        if valid and not missing:
            continue
        if valid:   # a loop stored without per-sequence means cannot be paired with the added ones: rerun it
            missing += [name for name in study.loops() if name in valid
                        and "per_sequence_mean_nm" not in entry["loops"][name]]
        t0 = time.perf_counter()
        config = study.config(scenario)
        if config not in systems:
            systems[config] = OpenLoopAO(config)
        data = FittingData(config, study, scenario, study.latency_frames, progress=progress)
        fitted = registry.BASELINES.fit([name for name in study.baselines if name in missing], data)
        loops = {**{name: networks[name] for name in study.networks() if name in missing}, **fitted}
        speed, direction = scenario.winds(study.n_sequences, study.n_frames)
        scores = score_predictors(systems[config], scenario.layer_profile(study.r0), loops, study.n_sequences,
                                  study.n_frames, seed=study.seed, start_frame=study.start_frame,
                                  latency_frames=study.latency_frames, progress=progress, wind_speed=speed,
                                  wind_direction=direction, slope_errors=study.slope_errors)
        new = {
            "definition": scenario.definition(), **scores.summary(),
            "identities": jsonable({name: identities[name] for name in loops}),
            "fits": jsonable({name: predictor.metadata for name, predictor in fitted.items()}),
            "wind_speed_per_frame": None if speed is None else speed[0].tolist(),
            "wind_direction_per_frame": None if direction is None else direction[0].tolist(),
            "wall_time_s": round(time.perf_counter() - t0, 1)}

        def change(current, name=scenario.name, new=new):
            current["scenarios"][name] = _merge_entry(current["scenarios"].get(name), new)
            current["study"] = study.to_dict()
            return current
        record = store.update(change, command)
    if record is None:
        raise ValueError(f"study {study.name!r}: no scenario to run")
    return record


# --- the closed-loop study ------------------------------------------------------------------

#: The networks a closed-loop scenario can run inside POLC, by predictor name and latency:
#: the one-frame Mag-10 or the two-frame one, and the Mag-10 trained with the telescope's
#: vibration lines (``python -m aobook train --vibrations``).
_CLOSED_LOOP_NETWORKS = {("LSTM", 1): "mag10", ("LSTM", 2): "mag10-2frame",
                         ("LSTM trained with vibrations", 1): "mag10-vibrations"}


def _scenario_networks(scenario):
    """The scenario's predictors that are networks, each with the name of its weights."""
    return {name: _CLOSED_LOOP_NETWORKS[name, scenario.latency_frames] for name in scenario.predictors
            if (name, scenario.latency_frames) in _CLOSED_LOOP_NETWORKS}


@dataclass(frozen=True)
class ClosedLoopScenario:
    """One closed-loop test: a guide star, a latency, a wind and the true DM's model error.

    Parameters
    ----------
    name : str
    magnitude : float
    latency_frames : int
        L >= 1 (:mod:`aobook.closed_loop`).
    wind_speed, wind_direction : float
        m/s, deg (one layer, r0 of the study).
    dm_gain, misregistration, rotation : float
        The true DM against the controllers' model (:class:`aobook.closed_loop.ClosedLoopAO`):
        its response (1 as calibrated), its shift along x (subapertures) and rotation (deg).
    predictors : tuple of str
        What runs inside POLC: the networks of :data:`_CLOSED_LOOP_NETWORKS` (``"LSTM"``,
        ``data/weights/mag10.pt`` or ``mag10-2frame.pt`` by latency; ``"LSTM trained with
        vibrations"``, ``mag10-vibrations.pt``) and baselines of
        :data:`aobook.baselines.BASELINES`, fitted on open-loop slopes.
    n_sequences : int, optional
        Test sequences, the study's when None.
    integrator_gains, polc_gains : tuple of float, optional
        The gains scanned for this scenario, the study's when None (a coarser scan where
        the WFE is flat near its best gain).
    data_driven : aobook.closed_loop.Identification, optional
        Also run the data-driven controller identified on the loop's own telemetry
        (:func:`aobook.closed_loop.identify`), as ``"data-driven"``.
    vibrations : tuple of aobook.long_runs.Vibration
        Tip-tilt lines of the telescope in every sequence: tuning, telemetry and test
        (the predictors are fitted on open-loop slopes without them).
    kalman_lines : dict, optional
        Also run ``"LQG + lines"``, POLC with the Kalman predictor with vibration lines
        identified on the data-driven controller's telemetry
        (:func:`aobook.closed_loop.telemetry_kalman`): ``{"n_lines": N, "contrasts": (...)}``.
    """

    name: str
    magnitude: float = 10.0
    latency_frames: int = 1
    wind_speed: float = 15.0
    wind_direction: float = 0.0
    dm_gain: float = 1.0
    misregistration: float = 0.0
    rotation: float = 0.0
    predictors: tuple = ("LSTM",) + REFERENCE_BASELINES
    n_sequences: int | None = None
    integrator_gains: tuple | None = None
    polc_gains: tuple | None = None
    data_driven: Identification | None = None
    vibrations: tuple = ()
    kalman_lines: dict | None = None

    def __post_init__(self):
        if self.kalman_lines is not None and self.data_driven is None:
            raise ValueError(f"scenario {self.name!r}: kalman_lines needs data_driven (the telemetry it is "
                             f"identified on)")

    def definition(self):
        """The scenario as its results entry records it (the overrides only where set)."""
        return _definition(self, added=("integrator_gains", "polc_gains", "data_driven", "vibrations", "kalman_lines"))

    def layer_profile(self, r0):
        """The single layer of the test at Fried parameter ``r0`` (m)."""
        return single_layer(r0=r0, wind_speed=self.wind_speed, wind_direction=self.wind_direction)

    def winds(self, n_sequences, n_frames):
        """The profile's constant wind (for the baselines' fitting sets)."""
        return None, None

    def loops(self):
        """The controllers of this scenario."""
        return ("integrator", "POLC", *(f"POLC + {name}" for name in self.predictors),
                *(("data-driven",) if self.data_driven is not None else ()),
                *(("LQG + lines",) if self.kalman_lines is not None else ()))


@dataclass(frozen=True)
class ClosedLoopStudy:
    """The closed-loop study: the integrator at its best gain, POLC and POLC with predictors.

    Every gain is the best of a scan (:data:`aobook.closed_loop.INTEGRATOR_GAINS`,
    :data:`~aobook.closed_loop.POLC_GAINS`) on ``tune_sequences`` sequences of the
    scenario's own conditions and system (model error included), seeded apart from the
    test; the test is ``n_sequences`` unseen sequences with the open-loop zero-delay and
    delayed loops of the same phase.
    """

    name: str
    section: str
    r0: float
    scenarios: tuple
    n_sequences: int = 1000
    n_frames: int = 100
    seed: int = 2026
    start_frame: int = 30
    tune_sequences: int = 30
    tune_seed: int = 9001
    n_fit: int = 600
    integrator_gains: tuple = ()
    polc_gains: tuple = ()
    quick: dict = field(default_factory=dict)

    @property
    def latency_frames(self):
        """The largest latency of the scenarios (what a protocol check must allow)."""
        return max(s.latency_frames for s in self.scenarios)

    @property
    def magnitude(self):
        """The magnitude of the first scenario (the study's headline)."""
        return self.scenarios[0].magnitude

    def loops(self):
        """Every controller some scenario runs."""
        return tuple(dict.fromkeys(name for s in self.scenarios for name in s.loops()))

    #: The named system the study runs on: the default one only, since the true DM of a
    #: model error is built from Gaussian influence functions
    #: (:meth:`aobook.dm.DeformableMirror.misregistered`).
    system = "default"

    def on(self, system):
        """This study, which runs on the default system only: any other is refused."""
        if system != self.system:
            raise ValueError(f"system = {system!r}: the closed-loop study runs on the default system only "
                             f"(its misregistered DM has Gaussian influence functions)")
        return self

    @property
    def results_path(self):
        """The study's results file, ``data/results/closed-loop.json``."""
        return DATA / "results" / f"{self.name}.json"

    def config(self, scenario):
        """The system of a scenario (the controllers' model is calibrated on it)."""
        return SystemConfig(magnitude=scenario.magnitude)

    def to_dict(self):
        return jsonable(dataclasses.asdict(self))

    def protocol(self):
        """The definition without its scenarios and quick mode (matched entry by entry)."""
        out = self.to_dict()
        for key in ("scenarios", "quick"):
            out.pop(key)
        return out

    def weights_paths(self):
        """Weights of every network that a scenario runs."""
        names = [weights for s in self.scenarios for weights in _scenario_networks(s).values()]
        return {name: DATA / "weights" / f"{name}.pt" for name in dict.fromkeys(names)}

    def quick_run(self):
        """The book's quick mode: the named scenarios, 6 sequences, short tuning."""
        changes = {"n_sequences": 6, "tune_sequences": 4, "n_fit": 30, "n_frames": 60, **self.quick}
        names = changes.pop("scenarios", [self.scenarios[0].name])
        telemetry = changes.pop("telemetry_sequences", 40)
        scenarios = tuple(s if s.data_driven is None else dataclasses.replace(
            s, data_driven=dataclasses.replace(s.data_driven, n_sequences=telemetry))
            for s in self.scenarios if s.name in names)
        return dataclasses.replace(self, scenarios=scenarios, quick={}, **changes)


def _closed_loop_entry(study, scenario, networks, progress):
    """Tune and score every controller of one closed-loop scenario; its results entry."""
    from aobook.closed_loop import ClosedLoopAO, score_controllers, tuned_controllers

    t0 = time.perf_counter()
    config = study.config(scenario)
    loop = ClosedLoopAO(config, dm_gain=scenario.dm_gain, misregistration=(scenario.misregistration, 0.0),
                        rotation=scenario.rotation)
    profile = scenario.layer_profile(study.r0)
    data = FittingData(config, study, scenario, scenario.latency_frames, progress=progress)
    own = _scenario_networks(scenario)
    baselines = [name for name in scenario.predictors if name not in own]
    predictors = {**registry.BASELINES.fit(baselines, data), **{name: networks[w] for name, w in own.items()}}
    predictors = {name: predictors[name] for name in scenario.predictors}
    controllers, tuning = tuned_controllers(
        loop, profile, predictors, scenario.latency_frames,
        integrator_gains=scenario.integrator_gains or study.integrator_gains,
        polc_gains=scenario.polc_gains or study.polc_gains, n_sequences=study.tune_sequences, n_frames=study.n_frames,
        seed=study.tune_seed, start_frame=study.start_frame, progress=progress, identification=scenario.data_driven,
        vibrations=scenario.vibrations, kalman_lines=scenario.kalman_lines)
    n_sequences = scenario.n_sequences or study.n_sequences
    scores = score_controllers(loop, profile, controllers, n_sequences, study.n_frames, seed=study.seed,
                               start_frame=study.start_frame, latency_frames=scenario.latency_frames,
                               progress=progress, vibrations=scenario.vibrations)
    identities = {name: registry.BASELINES[name].identity() for name in baselines}
    identities.update({name: networks[w].metadata["weights"] for name, w in own.items()})
    return {"definition": scenario.definition(), **scores.summary(), "tuning": jsonable(tuning),
            "identities": jsonable(identities), "model_error": loop.model_error,
            "fits": jsonable({name: p.metadata for name, p in predictors.items() if name not in own}),
            "wall_time_s": round(time.perf_counter() - t0, 1)}


def _closed_loop_networks(study):
    """The streaming network of each latency the study's scenarios run, or a clear error."""
    missing = [path.name for path in study.weights_paths().values() if not path.is_file()]
    if missing:
        raise ValueError(f"study {study.name!r} needs weights that are not in data/weights/: {', '.join(missing)}; "
                         f"train them with python -m aobook train (see README.md)")
    out = {}
    for name, path in study.weights_paths().items():
        model, _ = load_predictor(path, expected={"n_slopes": n_slopes(SystemConfig())})
        weights = {"path": path.relative_to(DATA.parent).as_posix(), "sha256": sha256(path)}
        out[name] = StreamingLSTM(model, metadata={"weights": weights})
    return out


def _closed_loop_identities(study, scenario):
    """What a stored closed-loop entry must have been made with to be reused."""
    own = _scenario_networks(scenario)
    out = {name: registry.BASELINES[name].identity() for name in scenario.predictors if name not in own}
    for name, weights in own.items():
        path = DATA / "weights" / f"{weights}.pt"
        out[name] = {"path": path.relative_to(DATA.parent).as_posix(), "sha256": sha256(path)}
    return jsonable(out)


def _closed_loop_valid(entry, study, scenario):
    return (entry is not None and entry.get("definition") == scenario.definition()
            and entry.get("identities") == _closed_loop_identities(study, scenario))


def _reproduce_closed_loop(study, save, progress, command, scenarios):
    """:func:`reproduce` for a :class:`ClosedLoopStudy`: each scenario whose entry is missing or stale."""
    store = _store(study, save)
    wanted = [s for s in study.scenarios if scenarios is None or s.name in scenarios]
    networks = _closed_loop_networks(study)
    record = store.load()
    for scenario in tqdm(wanted, desc=f"reproduce {study.name}", unit="scenario", disable=not progress):
        if _closed_loop_valid(store.entries().get(scenario.name), study, scenario):
            continue
        entry = _closed_loop_entry(study, scenario, networks, progress)

        def change(current, name=scenario.name, entry=entry):
            current["scenarios"][name] = entry
            current["study"] = study.to_dict()
            return current
        record = store.update(change, command)
    return record


#: The coarser gain scans of the scenarios beyond the headline ones (the WFE is flat to
#: about 1 nm within 0.1 of the best gain in the full scans).
_COARSE_INTEGRATOR_GAINS = (0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.1, 1.3)
_COARSE_POLC_GAINS = (0.4, 0.7, 1.0)

#: Model errors of the true DM at magnitude 10, latency 1: its response, a lateral shift
#: (subapertures) and a rotation (deg), one at a time, and the pair of the robustness test.
_MODEL_ERRORS = (
    ClosedLoopScenario("DM gain 1.1, shift 0.1", dm_gain=1.1, misregistration=0.1, n_sequences=200,
                       integrator_gains=_COARSE_INTEGRATOR_GAINS, polc_gains=_COARSE_POLC_GAINS),
    *(ClosedLoopScenario(name, predictors=("LSTM",), n_sequences=200, integrator_gains=_COARSE_INTEGRATOR_GAINS,
                         polc_gains=_COARSE_POLC_GAINS, **error)
      for name, error in (("DM gain 0.7", {"dm_gain": 0.7}), ("DM gain 1.3", {"dm_gain": 1.3}),
                          ("shift 0.3", {"misregistration": 0.3}),
                          ("rotation 2 deg", {"rotation": 2.0}))),
)


#: Model errors past the range above, where the linear theory of the loop's modal response
#: puts the limit of stability: a shift of 0.5 subaperture (stable below a gain near 0.9),
#: 0.7 and a rotation of 10 deg (an eigenvalue of the response with a negative real part:
#: no gain is stable).
_DIVERGENCE = tuple(
    ClosedLoopScenario(name, predictors=("LSTM",), n_sequences=200, integrator_gains=_COARSE_INTEGRATOR_GAINS,
                       polc_gains=_COARSE_POLC_GAINS, **error)
    for name, error in (("shift 0.5", {"misregistration": 0.5}), ("shift 0.7", {"misregistration": 0.7}),
                        ("rotation 10 deg", {"rotation": 10.0})))

#: The low gains of a faint guide star.
_FAINT_INTEGRATOR_GAINS = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5)
_FAINT_POLC_GAINS = (0.1, 0.2, 0.4, 0.7)

#: The gains of the rest of the magnitude sweep, bright to faint.
_SWEEP_INTEGRATOR_GAINS = tuple(sorted(set(_FAINT_INTEGRATOR_GAINS) | set(_COARSE_INTEGRATOR_GAINS)))
_SWEEP_POLC_GAINS = tuple(sorted(set(_FAINT_POLC_GAINS) | set(_COARSE_POLC_GAINS)))

#: The operator's gain against the guide star: the integrator and POLC alone at the
#: magnitudes of the book's sweep (5 to 14) that the scenarios with predictors leave out,
#: at both latencies.
_GAIN_SCANS = tuple(ClosedLoopScenario(f"magnitude {m:g}, latency {k}, no predictor", magnitude=m, latency_frames=k,
                                       predictors=(), n_sequences=100, integrator_gains=_FAINT_INTEGRATOR_GAINS,
                                       polc_gains=_FAINT_POLC_GAINS)
                    for m in (14.0,) for k in (1, 2)) + tuple(
    ClosedLoopScenario(f"magnitude {m:g}, latency {k}, no predictor", magnitude=m, latency_frames=k, predictors=(),
                       n_sequences=100, integrator_gains=_SWEEP_INTEGRATOR_GAINS, polc_gains=_SWEEP_POLC_GAINS)
    for m in (5.0, 7.0, 8.0, 9.0, 11.0, 13.0) for k in (1, 2))

#: LQG: POLC with the modal Kalman predictor at the test's magnitude. For a DM without
#: dynamics the LQG controller with the DM's commands in its state is this (the separation
#: principle: the Kalman filter's estimate of the turbulence, predicted L frames ahead, then
#: the command that fits it), so it runs as POLC + kalman.
_LQG = (ClosedLoopScenario("magnitude 10, latency 1, LQG", predictors=("kalman",)),)

#: The telescope's vibration lines (:data:`aobook.telemetry.TELESCOPE_VIBRATIONS`, 15 and
#: 45 Hz) in the closed loop: the integrator, POLC with the predictors fitted without them
#: (LQG among them) and with the LSTM trained with them, and the data-driven controller and
#: LQG with the lines' states (:data:`aobook.telemetry.KALMAN_LINES`) identified with them in
#: their telemetry.
_VIBRATIONS = (ClosedLoopScenario("vibrations, magnitude 10, latency 1", n_sequences=200,
                                  predictors=("LSTM", *REFERENCE_BASELINES, "kalman", "LSTM trained with vibrations"),
                                  integrator_gains=_COARSE_INTEGRATOR_GAINS, polc_gains=_COARSE_POLC_GAINS,
                                  data_driven=Identification(), vibrations=TELESCOPE_VIBRATIONS,
                                  kalman_lines=KALMAN_LINES),)


#: The data-driven controller (:class:`aobook.controllers.DataDrivenController`), each scenario
#: beside the integrator and POLC of the same test sequences as the scenario of the same
#: conditions without it (its POLC + predictor loops pair with this one's per sequence).
_DATA_DRIVEN = (
    ClosedLoopScenario("magnitude 10, latency 1, data-driven", predictors=(), data_driven=Identification()),
    ClosedLoopScenario("magnitude 10, latency 2, data-driven", latency_frames=2, predictors=(),
                       integrator_gains=_COARSE_INTEGRATOR_GAINS, polc_gains=_COARSE_POLC_GAINS,
                       data_driven=Identification()),
    *(ClosedLoopScenario(f"magnitude {m:g}, latency 1, data-driven", magnitude=m, predictors=(), n_sequences=200,
                         integrator_gains=_COARSE_INTEGRATOR_GAINS, polc_gains=_COARSE_POLC_GAINS,
                         data_driven=Identification()) for m in (6.0, 12.0)),
    *(dataclasses.replace(s, name=f"{s.name}, data-driven", predictors=(), data_driven=Identification())
      for s in _MODEL_ERRORS),
)


def _closed_loop_study():
    return ClosedLoopStudy(
        "closed-loop", "5", r0=0.16, integrator_gains=INTEGRATOR_GAINS, polc_gains=POLC_GAINS,
        scenarios=(ClosedLoopScenario("magnitude 10, latency 1"),
                   ClosedLoopScenario("magnitude 10, latency 2", latency_frames=2,
                                      integrator_gains=_COARSE_INTEGRATOR_GAINS, polc_gains=_COARSE_POLC_GAINS))
        + tuple(ClosedLoopScenario(f"magnitude {m:g}, latency {k}", magnitude=m, latency_frames=k, n_sequences=200,
                                   integrator_gains=_COARSE_INTEGRATOR_GAINS, polc_gains=_COARSE_POLC_GAINS)
                for m in (6.0, 12.0) for k in (1, 2)) + _MODEL_ERRORS + _GAIN_SCANS + _DATA_DRIVEN + _DIVERGENCE
        + _LQG + _VIBRATIONS,
        quick={"scenarios": ("magnitude 10, latency 1", "magnitude 10, latency 1, data-driven"),
               "integrator_gains": (0.5, 0.9, 1.3), "polc_gains": (0.7, 1.0)})


#: The closed-loop study, beyond the paper (its section 5 names closed loop as its limit).
CLOSED_LOOP = _closed_loop_study()


#: The conditions study's boiling: rates (per-frame coefficient of every Fourier mode)
#: and boiling times (s, of the outer-scale mode, smaller eddies faster); and the values
#: of each training condition it moves away from, one at a time, from the training
#: atmosphere: one frozen-flow layer of r0 = 0.16 m and L0 = 25 m at 15 m/s.
CONDITION_BOILING = (0.999, 0.99, 0.97, 0.95)
CONDITION_BOILING_TIMES = (10.0, 1.0)
CONDITION_WINDS = (5.0, 10.0, 20.0, 25.0)
CONDITION_R0 = (0.08, 0.12, 0.22, 0.30)
CONDITION_L0 = (10.0, 50.0, 100.0)

#: The conditions a telescope meets beyond the paper's tests, which its section 1 claims the
#: LSTM is robust to: boiling turbulence, and the wind, seeing and outer scale moved one at a
#: time out of the training set's (the guide star's magnitude is ``guide-star-snr``'s sweep,
#: the profile ``multi-layer``'s).
CONDITIONS = Study(
    "conditions", "1", magnitude=10.0, r0=0.16, start_frame=20, n_sequences=300, n_fit=300,
    generalists=GENERALISTS,
    scenarios=(Scenario("frozen flow"),)
    + tuple(Scenario(f"boiling {alpha:g}", boiling=alpha) for alpha in CONDITION_BOILING)
    + tuple(Scenario(f"boiling time {tau:g} s", boiling_time=tau) for tau in CONDITION_BOILING_TIMES)
    + tuple(Scenario(f"wind {v:g} m/s", wind_speed=v) for v in CONDITION_WINDS)
    + tuple(Scenario(f"r0 {r0:g} m", r0=r0) for r0 in CONDITION_R0)
    + tuple(Scenario(f"L0 {L0:g} m", L0=L0) for L0 in CONDITION_L0),
    baselines=REFERENCE_BASELINES,
    quick={"n_sequences": 8, "n_frames": 40, "n_fit": 30,
           "scenarios": ("frozen flow", "boiling 0.95", "wind 25 m/s", "r0 0.08 m")})


#: The winds (m/s) and Fried parameters (m) of the conditions grid: every pair, so that the
#: two mismatches that change the slopes most are seen together.
GRID_WINDS = (5.0, 10.0, 15.0, 20.0, 25.0)
GRID_R0 = (0.08, 0.12, 0.16, 0.22, 0.30)

#: The wind and the seeing moved together on a grid around the training atmosphere (one
#: frozen-flow layer, L0 = 25 m, magnitude 10): where each predictor gains or loses
#: against the zero-delay loop, cell by cell.
CONDITIONS_GRID = Study(
    "conditions-grid", "1", magnitude=10.0, r0=0.16, start_frame=20, n_sequences=150, n_fit=200,
    generalists=GENERALISTS,
    scenarios=tuple(Scenario(f"wind {v:g} m/s, r0 {r0:g} m", wind_speed=v, r0=r0) for v in GRID_WINDS
                    for r0 in GRID_R0),
    baselines=REFERENCE_BASELINES,
    quick={"n_sequences": 6, "n_frames": 40, "n_fit": 30,
           "scenarios": ("wind 5 m/s, r0 0.08 m", "wind 25 m/s, r0 0.3 m")})


def all_studies():
    """Every study ``python -m aobook reproduce`` runs: the paper's (:data:`STUDIES`), closed loop, the
    conditions, telemetry."""
    return {**STUDIES, CLOSED_LOOP.name: CLOSED_LOOP, CONDITIONS.name: CONDITIONS,
            CONDITIONS_GRID.name: CONDITIONS_GRID, TELEMETRY.name: TELEMETRY}
