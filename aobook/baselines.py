"""The predictors that are not networks, as one registry: what each is, how it is fitted, how it is drawn.

A baseline is one :class:`Baseline` entry of :data:`BASELINES`: its name (the loop's
name in every results file and figure), a description, its named tuning constants, the
function that fits it for one test scenario, and its plot style. The studies, the
command line and :mod:`aobook.plotting` read the registry; none of them lists the
baselines itself. Adding one is a new predictor class in :mod:`aobook.predictors` (the
:class:`~aobook.predictors.base.StreamingPredictor` protocol) and one
:meth:`Registry.register` call here.

Every fit reads its data from one :class:`FittingData`, the fitting sets of a scenario,
each simulated once on demand and never from a test seed:

- :meth:`FittingData.scenario_set`: sequences of the scenario's own atmosphere and wind
  schedule (what knowing the atmosphere buys);
- :meth:`FittingData.wind_blind_set`: the network's random-wind recipe
  (:func:`wind_blind_spec`), with time-reversed copies;
- :meth:`FittingData.noise_covariance`: the slope noise of the scenario's sensor, from the
  sensor model (the Kalman filter's measurement model);
- :func:`wind_bank` simulates one set per wind sector.

:func:`reference_predictors` fits the two reference lines of one wind, for the command
line's ``evaluate`` and the training chapters.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np
from tqdm import tqdm

from aobook.atmosphere import phase_frames
from aobook.datasets import TrainingSetSpec, generate_slopes, time_reversed
from aobook.loop import simulate
from aobook.predictors import (AdaptivePredictor, FrozenFlowPredictor, KalmanPredictor, LinearPredictor,
                               PredictorBank, wind_sectors)
from aobook.results import jsonable
from aobook.wfs import n_slopes as wfs_n_slopes
from aobook.wfs import slope_noise_covariance

__all__ = ["BASELINES", "Baseline", "FittingData", "REFERENCE_BASELINES", "Registry", "reference_predictors",
           "wind_bank", "wind_blind_spec", "wind_known_spec"]

#: Offset of a scenario's fitting set's seed from its study's test seed, so that the
#: fitting sequences are never the test's.
SCENARIO_SET_SEED_OFFSET = 7001

#: Offset of the seed of the phase frames that measure a scenario's slope noise.
NOISE_SET_SEED_OFFSET = 7002


def wind_known_spec(wind_speed, wind_direction, n_sequences=1500, n_frames=60, seed=7001, r0=0.16, L0=25.0):
    """The fitting set of a wind-known filter: every sequence at the test's own wind.

    Parameters
    ----------
    wind_speed : float
        m/s.
    wind_direction : float
        deg.
    n_sequences, n_frames : int
        Size of the fitting set (1,500 sequences of 60 frames).
    seed : int
        Seed of the set (never a test seed).
    r0, L0 : float
        Turbulence (m).

    Returns
    -------
    aobook.datasets.TrainingSetSpec
    """
    return TrainingSetSpec(n_sequences=n_sequences, n_frames=n_frames, wind_speed_range=(wind_speed, wind_speed),
                           wind_direction_range=(wind_direction, wind_direction), r0=r0, L0=L0, seed=seed)


def wind_blind_spec(n_sequences=1500, n_frames=60, seed=7002, r0=0.16, L0=25.0):
    """The fitting set of a wind-blind filter: the network's random-wind recipe.

    Wind speed uniform in 10-15 m/s and direction in 0-360 deg, as the paper's training
    set (:class:`aobook.datasets.TrainingSetSpec`); the fit adds the time-reversed copies.
    """
    return TrainingSetSpec(n_sequences=n_sequences, n_frames=n_frames, r0=r0, L0=L0, seed=seed)


def reference_predictors(config, wind_speed, wind_direction, latency_frames=1, n_sequences=1500, n_frames=60,
                         cache=True, progress=False):
    """The wind-known and wind-blind linear predictors of one constant wind.

    Both are chosen by :meth:`~aobook.predictors.LinearPredictor.select` (history 1-8,
    ridge 1e-6 to 1e-2) on sequences simulated with ``config`` (same WFS, noise and
    magnitude as the test): the wind-known one on ``n_sequences`` at the test's wind,
    the wind-blind one on ``n_sequences`` of the random-wind recipe and their time
    reversals. The slopes are cached like training sets
    (:func:`aobook.datasets.generate_slopes`).

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The test's system.
    wind_speed, wind_direction : float
        The test's wind (m/s, deg).
    latency_frames : int
        Horizon in frames.
    n_sequences, n_frames : int
        Size of each fitting set (1,500 of 60 frames).
    cache : bool or path
        Passed to :func:`aobook.datasets.generate_slopes`.
    progress : bool
        Show progress bars.

    Returns
    -------
    dict
        ``{"wind-known linear": LinearPredictor, "wind-blind linear": LinearPredictor}``,
        each with its fitting set in ``metadata["fitting_set"]``.
    """
    out = {}
    for name, spec, reverse in (
            ("wind-known linear", wind_known_spec(wind_speed, wind_direction, n_sequences, n_frames), False),
            ("wind-blind linear", wind_blind_spec(n_sequences, n_frames), True)):
        slopes = np.asarray(generate_slopes(config, spec, cache=cache, progress=progress))
        if reverse:
            slopes = time_reversed(slopes)
        model = LinearPredictor.select(slopes, latency_frames=latency_frames)
        model.metadata["fitting_set"] = {**spec.__dict__, "time_reversed_copies": reverse}
        out[name] = model
    return out


def wind_bank(config, n_speeds=2, n_directions=12, n_sequences=200, n_frames=60, n_history=8, ridge=1e-4,
              latency_frames=1, speed_range=(10.0, 15.0), seed=7100, r0=0.16, L0=25.0, forgetting=0.9,
              weighting="soft", temperature=0.2, cache=True, progress=False):
    """Fit one linear filter per wind sector and bank them.

    Each member is a :class:`~aobook.predictors.LinearPredictor` fitted by ridge least
    squares on ``n_sequences`` simulated sequences of ``config``'s WFS with winds drawn
    uniformly within its sector (:func:`~aobook.predictors.wind_sectors`; seed
    ``seed + index``), cached like training sets (:func:`aobook.datasets.generate_slopes`).

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The system the bank is fitted for (WFS, noise, magnitude).
    n_speeds, n_directions : int
        The grid: 2 x 12 sectors of 2.5 m/s and 30 deg by default.
    n_sequences, n_frames : int
        Fitting set of each member.
    n_history, ridge, latency_frames
        As for :meth:`~aobook.predictors.LinearPredictor.fit`.
    speed_range : tuple of float
        The speeds the grid covers (m/s), the network's training range by default.
    seed : int
        Seed of the first member's set.
    r0, L0 : float
        Turbulence of the fitting sets (m).
    forgetting, weighting, temperature
        As for :class:`~aobook.predictors.PredictorBank`. The defaults are the best of
        ``tools/tune_predictors.py``'s scan at magnitude 10
        (``data/results/predictor-tuning.json``).
    cache : bool or path
        Passed to :func:`aobook.datasets.generate_slopes`.
    progress : bool
        Show a bar over the members.

    Returns
    -------
    PredictorBank
        ``metadata["sectors"]`` lists each member's sector and fitting set.
    """
    sectors = wind_sectors(n_speeds, n_directions, speed_range)
    members = {}
    for index, sector in enumerate(tqdm(sectors, desc="wind bank", unit="filter", disable=not progress)):
        spec = TrainingSetSpec(n_sequences=n_sequences, n_frames=n_frames, wind_speed_range=sector["speed_range"],
                               wind_direction_range=sector["direction_range"], r0=r0, L0=L0, seed=seed + index)
        slopes = np.asarray(generate_slopes(config, spec, cache=cache, progress=False))
        name = f"{sector['speed']:g} m/s, {sector['direction']:g} deg"
        members[name] = LinearPredictor.fit(slopes, n_history, latency_frames, ridge)
        sector["fitting_set"] = dict(spec.__dict__)
    return PredictorBank(members, forgetting=forgetting, weighting=weighting, temperature=temperature,
                         metadata={"sectors": sectors, "n_history": n_history, "ridge": ridge})


class FittingData:
    """The fitting sets of one test scenario, each simulated once, when a baseline first asks.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The scenario's system (WFS, noise, magnitude).
    study : aobook.studies.Study
        Its study: ``n_fit`` sequences per set, ``n_frames``, ``r0`` and the test seed
        that the fitting seeds are offset from.
    scenario : aobook.studies.Scenario
    latency_frames : int
        Horizon of the fitted filters.
    progress : bool
        Show progress bars.
    """

    def __init__(self, config, study, scenario, latency_frames, progress=False):
        self.config, self.study, self.scenario = config, study, scenario
        self.latency_frames, self.progress = int(latency_frames), progress

    @cached_property
    def scenario_set(self):
        """``(slopes, description)``: ``study.n_fit`` sequences of the scenario's own atmosphere and winds."""
        study, scenario = self.study, self.scenario
        seed = study.seed + SCENARIO_SET_SEED_OFFSET
        speed, direction = scenario.winds(study.n_fit, study.n_frames)
        fit = simulate(self.config, scenario.layer_profile(study.r0), study.n_fit, study.n_frames, seed=seed,
                       latencies=(), progress=self.progress, wind_speed=speed, wind_direction=direction)
        return fit.slopes, {"scenario": dataclasses.asdict(scenario), "n_sequences": study.n_fit,
                            "n_frames": study.n_frames, "seed": seed}

    @cached_property
    def noise_covariance(self):
        """``(covariance, description)``: the slope noise of the scenario's sensor (arcsec^2, (n_slopes, n_slopes)).

        From the sensor model (:func:`aobook.wfs.slope_noise_covariance`): 10 x 100
        phase frames of the scenario's atmosphere, measured by its WFS and by the
        noise-free twin. What a Kalman filter's measurement model needs.
        """
        seed = self.study.seed + NOISE_SET_SEED_OFFSET
        profile = self.scenario.layer_profile(self.study.r0)
        speed, direction = self.scenario.winds(10, 100)
        phase = phase_frames(profile, self.config, 10, 100, seed=seed, wind_speed=speed, wind_direction=direction)
        return slope_noise_covariance(self.config, phase, seed=seed), {"n_frames": 1000, "seed": seed}

    @cached_property
    def wind_blind_set(self):
        """``(slopes, description)``: ``study.n_fit`` sequences of the random-wind recipe and their reversals."""
        spec = wind_blind_spec(n_sequences=self.study.n_fit)
        slopes = np.asarray(generate_slopes(self.config, spec, progress=self.progress))
        return time_reversed(slopes), {**dataclasses.asdict(spec), "time_reversed_copies": True}


@dataclass(frozen=True)
class Baseline:
    """One predictor that is not a network, as the studies fit and show it.

    Parameters
    ----------
    name : str
        Its loop's name in results files, tables and figures.
    description : str
        What it knows and what it is fitted on, one line.
    fit : callable
        ``fit(data, **constants) -> StreamingPredictor`` for a :class:`FittingData`.
        The result's ``metadata`` gets ``fitting_set`` (what it was fitted on) and
        ``fit_s`` (seconds of the fit, simulation excluded where it is shared).
    constants : dict
        Its tuning constants, passed to ``fit`` and recorded with its results: a stored
        loop is reused only while they are unchanged.
    style : dict
        ``color``, ``linestyle`` and ``label`` for matplotlib.
    knows_atmosphere : bool
        Whether its fit sees the test's own atmosphere (its wind, seeing, boiling), as the
        wind-known filter's does; the comparisons of a network that does not know it are
        with the baselines that do not either (:meth:`Registry.not_knowing_atmosphere`).
    """

    name: str
    description: str
    fit: Callable
    constants: dict = field(default_factory=dict)
    style: dict = field(default_factory=dict)
    knows_atmosphere: bool = False

    def fitted(self, data):
        """Fit it for one scenario (its ``fit`` with its ``constants``)."""
        return self.fit(data, **self.constants)

    def identity(self):
        """What a results file records of it, to tell a stored loop that is still valid."""
        return {"description": self.description, "constants": jsonable(self.constants)}


class Registry:
    """Baselines by name, in the order they were registered."""

    def __init__(self):
        self._entries = {}

    def register(self, baseline):
        """Add ``baseline``; a name that is taken is refused. Returns it."""
        if baseline.name in self._entries:
            raise ValueError(f"a baseline named {baseline.name!r} is already registered")
        self._entries[baseline.name] = baseline
        return baseline

    def __getitem__(self, name):
        if name not in self._entries:
            raise KeyError(f"unknown baseline {name!r}; registered: " + ", ".join(repr(n) for n in self._entries))
        return self._entries[name]

    def __contains__(self, name):
        return name in self._entries

    def __iter__(self):
        return iter(self._entries)

    def __len__(self):
        return len(self._entries)

    def items(self):
        """``(name, Baseline)`` pairs in registration order."""
        return self._entries.items()

    def not_knowing_atmosphere(self):
        """Names of the baselines whose fit does not see the test's atmosphere, in registration order."""
        return tuple(name for name, baseline in self._entries.items() if not baseline.knows_atmosphere)

    def copy(self):
        """A new registry with the same entries, to register more without changing this one."""
        other = Registry()
        other._entries = dict(self._entries)
        return other

    def fit(self, names, data):
        """Fit the named baselines for one scenario, in the order given.

        Returns
        -------
        dict of str to StreamingPredictor
        """
        return {name: self[name].fitted(data) for name in names}


def _selected_on(fitting_set):
    """A fit by :meth:`LinearPredictor.select` on one of :class:`FittingData`'s sets, by its name."""
    def fit(data, **constants):
        slopes, description = getattr(data, fitting_set)
        t0 = time.perf_counter()
        predictor = LinearPredictor.select(slopes, latency_frames=data.latency_frames, **constants)
        predictor.metadata.update(fit_s=time.perf_counter() - t0, fitting_set=description)
        return predictor
    return fit


def _fit_adaptive(data, n_history, ridge):
    """The adaptive filter, starting from the wind-blind least-squares fit of its own history.

    ``tools/tune_predictors.py``'s scan chose two frames and a ridge of 1e4
    (``data/results/predictor-tuning.json``; the ``linear-predictors`` chapter shows it).
    """
    slopes, fitting_set = data.wind_blind_set
    t0 = time.perf_counter()
    prior = LinearPredictor.fit(slopes, n_history=n_history, latency_frames=data.latency_frames)
    predictor = AdaptivePredictor(prior.n_slopes, n_history=n_history, latency_frames=data.latency_frames,
                                  prior=prior.weights, ridge=ridge, metadata={"prior": dict(prior.metadata)})
    predictor.metadata.update(fit_s=time.perf_counter() - t0, fitting_set=fitting_set)
    return predictor


def _fit_wind_bank(data, sequences_per_sector_divisor, sector_frames, rows_per_weight, max_history):
    """The wind bank on the network's training range, ``n_fit // divisor`` sequences per sector.

    Each filter reads as many frames as leave ``rows_per_weight`` fitting rows per
    weight, up to ``max_history``: a small set (a chapter's quick run) would otherwise
    fit each sector's filter to its noise.
    """
    per_sector = max(2, data.study.n_fit // sequences_per_sector_divisor)
    n_slopes = wfs_n_slopes(data.config)
    rows = per_sector * (sector_frames - data.latency_frames)
    n_history = int(np.clip(rows // (rows_per_weight * n_slopes), 1, max_history))
    t0 = time.perf_counter()
    bank = wind_bank(data.config, n_sequences=per_sector, n_frames=sector_frames, n_history=n_history,
                     latency_frames=data.latency_frames, progress=data.progress)
    bank.metadata["fitting_set"] = {"sectors": len(bank.members), "n_sequences_per_sector": per_sector,
                                    "n_frames": sector_frames}
    bank.metadata["fit_s"] = time.perf_counter() - t0     # with any simulation not cached
    return bank


def _fit_kalman(data, n_transient, max_root):
    """The modal Kalman predictor, identified on the scenario's own telemetry.

    One AR(2) model per KL mode of :attr:`FittingData.scenario_set` (every mode), its
    measurement noise from the sensor model (:attr:`FittingData.noise_covariance`): the
    telemetry a telescope records of the conditions it is in, so its fit sees the
    test's atmosphere, as the wind-known filter's does.
    """
    slopes, fitting_set = data.scenario_set
    noise, noise_set = data.noise_covariance
    t0 = time.perf_counter()
    predictor = KalmanPredictor.fit(slopes, noise, latency_frames=data.latency_frames, n_transient=n_transient,
                                    max_root=max_root)
    predictor.metadata.update(fit_s=time.perf_counter() - t0, fitting_set=fitting_set, noise_set=noise_set)
    return predictor


def _fit_frozen_flow(data, lags, forgetting):
    """The frozen-flow predictor, its lag and forgetting time tuned on the random-wind recipe.

    It measures the wind on each test sequence as it runs
    (:class:`~aobook.predictors.FrozenFlowPredictor`); :meth:`~aobook.predictors.FrozenFlowPredictor.tune`
    chooses its two constants by prediction error on :attr:`FittingData.wind_blind_set`,
    which holds no test wind.
    """
    slopes, fitting_set = data.wind_blind_set
    t0 = time.perf_counter()
    predictor = FrozenFlowPredictor.tune(slopes, data.config, latency_frames=data.latency_frames, lags=lags,
                                         forgetting=forgetting)
    predictor.metadata.update(fit_s=time.perf_counter() - t0, fitting_set=fitting_set)
    return predictor


#: Every baseline the studies can run, in the order tables and figures list them.
BASELINES = Registry()
BASELINES.register(Baseline(
    "wind-known linear", "ridge LMMSE filter fitted on the scenario's own atmosphere and wind schedule",
    _selected_on("scenario_set"), style={"color": "#CC79A7", "linestyle": ":", "label": "linear, wind-known"},
    knows_atmosphere=True))
BASELINES.register(Baseline(
    "wind-blind linear", "ridge LMMSE filter fitted on the network's random-wind recipe",
    _selected_on("wind_blind_set"), style={"color": "#56B4E9", "linestyle": "-.", "label": "linear, wind-blind"}))
BASELINES.register(Baseline(
    "wind-blind EOF", "EOF filter (truncated SVD) fitted on the network's random-wind recipe",
    _selected_on("wind_blind_set"), constants={"n_modes": (50, 100, 200, 400)},
    style={"color": "#882255", "linestyle": "-.", "label": "EOF, wind-blind"}))
BASELINES.register(Baseline(
    "adaptive", "forgetting-factor least squares learnt on each test sequence, from the wind-blind filter",
    _fit_adaptive, constants={"n_history": 2, "ridge": 1e4},
    style={"color": "#DDCC77", "linestyle": "--", "label": "adaptive linear"}))
BASELINES.register(Baseline(
    "wind bank", "24 wind-sector filters (2 speeds x 12 directions, 8 frames) mixed by their recent errors",
    _fit_wind_bank, constants={"sequences_per_sector_divisor": 3, "sector_frames": 60, "rows_per_weight": 4,
                               "max_history": 8},
    style={"color": "#000000", "linestyle": "-", "label": "wind bank"}))
BASELINES.register(Baseline(
    "kalman", "modal Kalman predictor, an AR(2) per KL mode identified on the scenario's own telemetry",
    _fit_kalman, constants={"n_transient": 200, "max_root": 0.999},
    style={"color": "#117733", "linestyle": "--", "label": "Kalman (AR(2) per mode)"}, knows_atmosphere=True))
BASELINES.register(Baseline(
    "frozen flow", "slope maps shifted by the wind measured online from their cross-correlation",
    _fit_frozen_flow, constants={"lags": (2, 4, 6, 8), "forgetting": (20.0, 50.0, 100.0)},
    style={"color": "#999933", "linestyle": ":", "label": "frozen flow (wind measured)"}))

#: The two lines every predictor is judged between (``DESIGN.md``): what knowing the
#: atmosphere is worth, and what a predictor that does not know it must beat.
REFERENCE_BASELINES = ("wind-known linear", "wind-blind linear")
