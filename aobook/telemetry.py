"""The telemetry study: how many seconds of a telescope's own telemetry each predictor needs.

A network trained once in simulation needs no telemetry; a linear filter, a Kalman
filter or a frozen-flow predictor learn the atmosphere from the slopes the telescope
records. This study runs both kinds over long continuous runs
(:class:`aobook.long_runs.LongRun`: 60 s at 150 Hz by default, one frozen-flow layer that
never shows the pupil the same screen twice) and scores every loop on the same frames,
the run's second half:

- **telemetry LMMSE, T s**: the ridge LMMSE filter fitted on the first ``T`` seconds of
  the run itself, its history and ridge chosen for each ``T`` on separate tuning runs;
- **Kalman, T s**: the modal AR(2) Kalman predictor identified on the first ``T`` seconds,
  its noise from the sensor model (:func:`aobook.wfs.slope_noise_covariance`);
- **Kalman + lines, T s** (where a scenario asks for it): the same with a resonant AR(2)
  state for each vibration line found in a mode's spectrum, the lines' least contrast
  chosen on the tuning runs;
- **sliding LMMSE**: refitted every N s on the last W s as it runs
  (:class:`aobook.predictors.SlidingLinearPredictor`), N, W, history and ridge tuned;
- **RLS**: exponentially forgotten least squares from persistence, never reset
  (:class:`aobook.predictors.AdaptivePredictor`), forgetting factor and ridge tuned;
- **frozen flow**: the wind measured online (:class:`aobook.predictors.FrozenFlowPredictor`),
  lag and forgetting time tuned;
- the networks (Mag-10 and the generalist) as they are, their state carried over the
  whole run; the wind-known and wind-blind linear filters of the other chapters
  (fitted on simulated sequences) as the horizontal lines.

Every tuning reads its own runs (``tune_seed``), never a test run; every predictor is
scored on the test runs' frames from ``score_from_s`` on. Runs are batched; each run has
its own fitted filters, as each night has its own telemetry.

``python -m aobook reproduce telemetry`` writes ``data/results/telemetry.json``.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from aobook.baselines import reference_predictors, wind_blind_spec
from aobook.config import SystemConfig
from aobook.datasets import generate_slopes, time_reversed
from aobook.long_runs import LongRun, Vibration
from aobook.loop import OpenLoopAO, delayed
from aobook.predictors import (AdaptivePredictor, FrozenFlowPredictor, KalmanPredictor, LinearPredictor,
                               SlidingLinearPredictor, StreamingLSTM, load_predictor, predict_sequences)
from aobook.predictors.linear import lagged_rows, normal_equations, persistence, ridge_solve
from aobook.provenance import sha256
from aobook.results import DATA, ResultsFile, jsonable
from aobook.wfs import slope_noise_covariance

__all__ = ["TELEMETRY", "TELESCOPE_VIBRATIONS", "TelemetryScenario", "TelemetryStudy", "load_telemetry",
           "reproduce_telemetry"]

#: Version of the results layout.
SCHEMA = 1


@dataclass(frozen=True)
class TelemetryScenario:
    """One telescope condition of the telemetry study: a guide star and the wind over the run.

    Parameters
    ----------
    name : str
    magnitude : float
        Guide-star magnitude.
    wind_speed, wind_direction : (float, float)
        Speed (m/s) and direction (deg) at the start and at the end of the run.
    change : {"drift", "step"}
        How the wind goes from one to the other: linearly over the run, or at once at
        the middle of the run. Equal ends give a constant wind either way.
    vibrations : tuple of aobook.long_runs.Vibration
        Tip-tilt lines of the telescope (none by default).
    kalman_lines : dict
        Also the Kalman filters with vibration lines (``"Kalman + lines, T s"``):
        ``{"n_lines": N, "contrasts": (...)}``, the lines looked for per mode and the
        line contrasts (:meth:`~aobook.predictors.KalmanPredictor.fit`) the tuning runs
        choose from for each ``T`` (none by default).
    networks : tuple of str
        Weights ``data/weights/NAME.pt`` run in this scenario beside the study's
        networks (none by default).
    """

    name: str
    magnitude: float = 10.0
    wind_speed: tuple = (15.0, 15.0)
    wind_direction: tuple = (0.0, 0.0)
    change: str = "drift"
    vibrations: tuple = ()
    kalman_lines: dict = field(default_factory=dict)
    networks: tuple = ()

    def __post_init__(self):
        if self.change not in ("drift", "step"):
            raise ValueError(f"change = {self.change!r}; allowed: 'drift', 'step'")
        if self.kalman_lines and (set(self.kalman_lines) != {"n_lines", "contrasts"}
                                  or self.kalman_lines["n_lines"] < 1 or not self.kalman_lines["contrasts"]):
            raise ValueError(f"kalman_lines = {self.kalman_lines!r}: give n_lines >= 1 and one or more contrasts")

    @property
    def constant(self):
        """Whether the wind is the same over the whole run (a wind-known filter exists)."""
        return self.wind_speed[0] == self.wind_speed[1] and self.wind_direction[0] == self.wind_direction[1]

    def winds(self, n_frames):
        """Per-frame speed (m/s) and direction (deg), each of shape (n_frames,)."""
        def schedule(ends):
            if self.change == "drift":
                return np.linspace(ends[0], ends[1], n_frames)
            return np.where(np.arange(n_frames) < n_frames // 2, ends[0], ends[1]).astype(float)
        return schedule(self.wind_speed), schedule(self.wind_direction)

    def definition(self):
        """The scenario as it reads back from JSON (what a stored entry is matched on).

        A scenario without vibrations, Kalman lines or networks of its own leaves the key
        out, as it was defined before they existed, so that its stored entry still matches.
        """
        out = jsonable(dataclasses.asdict(self))
        for key in ("vibrations", "kalman_lines", "networks"):
            if not out[key]:
                out.pop(key)
        return out


@dataclass(frozen=True)
class TelemetryStudy:
    """Long runs, the predictors fitted on their telemetry, and the ones that need none.

    Parameters
    ----------
    name, section : str
    scenarios : tuple of TelemetryScenario
    n_runs : int
        Test runs per scenario.
    duration_s, score_from_s : float
        Length of a run and first second of the scores.
    fit_seconds : tuple of float
        The telemetry ``T`` of the fitted filters (each <= ``score_from_s``).
    tune_runs : int
        Runs each tuning reads, per scenario.
    seed, tune_seed : int
        Seeds of the test and of the tuning runs (scenario ``k`` adds ``1000 k``).
    r0, L0 : float
        Turbulence (m).
    networks : tuple of str
        Weights ``data/weights/NAME.pt`` run as they are.
    n_fit : int
        Simulated sequences (60 frames) of the wind-known and wind-blind filters' fitting sets.
    histories, ridges : tuple
        Candidates of the telemetry LMMSE filters.
    sliding : dict
        Candidates of the sliding LMMSE: ``window_s``, ``refit_s``, ``histories``, ``ridges``.
    rls : dict
        Candidates of the RLS filter: ``forgetting``, ``ridges``; its ``n_history``.
    frozen_flow : dict
        Candidates of the frozen-flow predictor: ``lags`` and ``forgetting`` (frames).
    bin_s : float
        Width of the bins of the stored WFE curves (s).
    quick : dict
        The book's quick mode: changes to the above.
    """

    name: str = "telemetry"
    section: str = "1"
    scenarios: tuple = ()
    n_runs: int = 8
    duration_s: float = 60.0
    score_from_s: float = 30.0
    fit_seconds: tuple = (0.5, 1.0, 3.0, 10.0, 30.0)
    tune_runs: int = 2
    seed: int = 4040
    tune_seed: int = 9400
    r0: float = 0.16
    L0: float = 25.0
    latency_frames: int = 1
    networks: tuple = ("mag10", "generalist")
    n_fit: int = 1500
    histories: tuple = (1, 2, 3, 5, 8)
    ridges: tuple = (1e-6, 1e-4, 1e-2, 1e-1, 1.0)
    sliding: dict = field(default_factory=lambda: {"window_s": (3.0, 10.0, 30.0), "refit_s": (1.0, 5.0),
                                                   "histories": (2, 5), "ridges": (1e-4, 1e-2)})
    rls: dict = field(default_factory=lambda: {"n_history": 2, "forgetting": (0.999, 0.9998, 0.99995),
                                               "ridges": (1e2, 1e3, 1e4)})
    frozen_flow: dict = field(default_factory=lambda: {"lags": (2, 4, 6, 8), "forgetting": (20.0, 50.0, 100.0,
                                                                                           300.0)})
    bin_s: float = 0.2
    quick: dict = field(default_factory=dict)

    #: The named system the study runs on (the default one only).
    system = "default"

    def __post_init__(self):
        if self.n_runs < 2:
            raise ValueError(f"n_runs = {self.n_runs!r} must be >= 2 (a standard error needs two runs)")
        if not 0 < self.score_from_s < self.duration_s:
            raise ValueError(f"score_from_s = {self.score_from_s!r} must lie inside the run (0 to "
                             f"duration_s = {self.duration_s!r} s)")
        if not self.fit_seconds or not all(0 < t <= self.score_from_s for t in self.fit_seconds):
            raise ValueError(f"fit_seconds = {self.fit_seconds!r}: each T must be in (0, score_from_s = "
                             f"{self.score_from_s!r}] s, so that the scored frames are never fitted")
        if max(self.sliding["window_s"]) > self.score_from_s:
            raise ValueError(f"sliding window_s = {self.sliding['window_s']!r} must be <= score_from_s")

    @property
    def frame_rate(self):
        """Frames per second of the system (Hz)."""
        return SystemConfig().frame_rate

    @property
    def n_sequences(self):
        """The test runs, the sequences of this study (``n_runs``)."""
        return self.n_runs

    @property
    def n_frames(self):
        """Frames per run."""
        return int(round(self.duration_s * self.frame_rate))

    @property
    def start_frame(self):
        """First scored frame."""
        return int(round(self.score_from_s * self.frame_rate))

    def frames(self, seconds):
        """Frames in ``seconds`` at the frame rate."""
        return int(round(seconds * self.frame_rate))

    def on(self, system):
        """This study, which runs on the default system only: any other is refused."""
        if system != self.system:
            raise ValueError(f"system = {system!r}: the telemetry study runs on the default system only")
        return self

    @property
    def results_path(self):
        """``data/results/telemetry.json``."""
        return DATA / "results" / f"{self.name}.json"

    def weights_paths(self, scenario=None):
        """Weights file of each network: ``data/weights/NAME.pt``; with a scenario, its own networks too."""
        names = self.networks + (() if scenario is None else tuple(scenario.networks))
        return {name: DATA / "weights" / f"{name}.pt" for name in dict.fromkeys(names)}

    def to_dict(self):
        """The definition as it reads back from JSON."""
        return jsonable(dataclasses.asdict(self))

    def protocol(self):
        """The definition without its scenarios and quick mode (matched scenario by scenario)."""
        out = self.to_dict()
        for key in ("scenarios", "quick"):
            out.pop(key)
        return out

    def loops(self):
        """Every loop a scenario scores, in the order of its results (the wind-known filter at constant wind only)."""
        return ("zero-delay", "delayed", *self.networks, "wind-known linear", "wind-blind linear",
                *(f"{kind} {t:g} s" for t in self.fit_seconds for kind in ("telemetry LMMSE", "Kalman")),
                "sliding LMMSE", "RLS", "frozen flow")

    def quick_run(self):
        """The book's quick mode: its first scenario, two short runs."""
        changes = {"n_runs": 2, "tune_runs": 1, "duration_s": 8.0, "score_from_s": 4.0, "n_fit": 60,
                   "fit_seconds": (0.5, 1.0, 3.0),
                   "sliding": {"window_s": (3.0,), "refit_s": (1.0,), "histories": (2,), "ridges": (1e-2,)},
                   "rls": {"n_history": 2, "forgetting": (0.9998,), "ridges": (1e3,)},
                   "frozen_flow": {"lags": (2, 4), "forgetting": (50.0,)}, **self.quick}
        names = changes.pop("scenarios", [self.scenarios[0].name])
        return dataclasses.replace(self, scenarios=tuple(s for s in self.scenarios if s.name in names), quick={},
                                   **changes)


#: The vibrations of the telemetry study: two tip-tilt lines of the kind reported on CANARY
#: and SPHERE, 10 mas RMS at 15 Hz along x and 5 mas at 45 Hz along y, wandering 0.5 Hz.
TELESCOPE_VIBRATIONS = (Vibration(15.0, 10.0, 0.0), Vibration(45.0, 5.0, 90.0))

#: The Kalman filters with lines of the vibration scenario: up to two lines per mode, the
#: least contrast of a line chosen on the tuning run from these.
KALMAN_LINES = {"n_lines": 2, "contrasts": (4.0, 10.0, 30.0)}

#: The telemetry study: at magnitudes 10 and 6 at the paper's 15 m/s, a wind that drifts
#: in speed and direction over the minute, one whose speed steps half-way through it (both
#: within the networks' training range of 10-15 m/s), and a telescope that shakes (with the
#: Mag-10 network trained with its lines beside the shipped one).
TELEMETRY = TelemetryStudy(scenarios=(
    TelemetryScenario("15 m/s, magnitude 10"),
    TelemetryScenario("15 m/s, magnitude 6", magnitude=6.0),
    TelemetryScenario("drift, magnitude 10", wind_speed=(10.0, 15.0), wind_direction=(0.0, 30.0)),
    TelemetryScenario("step, magnitude 10", wind_speed=(10.0, 15.0), change="step"),
    TelemetryScenario("vibrations, magnitude 10", vibrations=TELESCOPE_VIBRATIONS, kalman_lines=KALMAN_LINES,
                      networks=("mag10-vibrations",))),
    quick={"scenarios": ("15 m/s, magnitude 10",)})


def _score_window_mse(predictions, slopes, start):
    """MSE (arcsec^2) of predictions against the measured slopes on the scored frames."""
    return float(np.nanmean((predictions[:, start:] - slopes[:, start:]) ** 2))


def _fitted_on_first(slopes, n_frames, histories, ridges, latency):
    """Per run, the LMMSE weights of every (history, ridge) fitted on its first ``n_frames``.

    The normal equations are those of the longest history (its targets for every
    candidate, as :meth:`~aobook.predictors.LinearPredictor.select` does); the ridge
    shrinks towards persistence and no constant is fitted (:func:`~aobook.predictors.linear.ridge_solve`).

    Returns
    -------
    dict of (int, float) to list of numpy.ndarray
        Each candidate's weights, one array per run.
    """
    n_max = max(histories)
    n_slopes = slopes.shape[-1]
    out = {}
    for run in slopes:
        gram, cross, _ = normal_equations(run[None, :n_frames], n_max, latency)
        for n in histories:
            cols = np.r_[np.arange(n * n_slopes), n_max * n_slopes]
            for ridge in ridges:
                out.setdefault((n, ridge), []).append(ridge_solve(gram[np.ix_(cols, cols)], cross[cols], ridge,
                                                             towards=persistence(n, n_slopes), constant=False))
    return out


def _kalman_per_run(runs, n_fit, noise, basis, latency, **lines):
    """Each run's Kalman filter, fitted on its first ``n_fit`` frames, and its predictions over the whole run.

    ``lines`` goes to :meth:`~aobook.predictors.KalmanPredictor.fit` (``n_lines``,
    ``line_contrast``).

    Returns
    -------
    models : list of aobook.predictors.KalmanPredictor
    predictions : numpy.ndarray, the shape of ``runs``
    """
    models = [KalmanPredictor.fit(run[None, :n_fit], noise, latency_frames=latency, remove_mean=False, modes=basis,
                                  **lines) for run in runs]
    return models, np.concatenate([predict_sequences(k, run[None]) for k, run in zip(models, runs)])


def _tuned_lines(tune, n_fit, noise, basis, latency, start, n_lines, contrasts):
    """The line contrast of the Kalman filter with lines that predicts the tuning runs best.

    Each candidate is fitted on the first ``n_fit`` frames of each tuning run and scored
    on the run's frames from ``start`` on (MSE against the measured slopes).

    Returns
    -------
    table : list of dict
        ``line_contrast``, ``mse`` (arcsec^2) and the number of lines found per tuning run.
    chosen : float
        The best contrast.
    """
    table = []
    for contrast in contrasts:
        models, prediction = _kalman_per_run(tune, n_fit, noise, basis, latency, n_lines=n_lines,
                                             line_contrast=contrast)
        table.append({"line_contrast": contrast, "mse": _score_window_mse(prediction, tune, start),
                      "n_lines_found": [len(k.metadata["lines"]) for k in models]})
    return table, min(table, key=lambda row: row["mse"])["line_contrast"]


def _predict_from(slopes, weights, n_history, latency, start):
    """Applied slopes of each run with its own weights on frames ``start`` on; NaN before."""
    out = np.full(slopes.shape, np.nan, np.float32)
    for r, w in enumerate(weights):
        x, _ = lagged_rows(np.asarray(slopes[r:r + 1], dtype=np.float64), n_history, latency, start)
        out[r, start:] = x @ w
    return out


def _stream(predictor, slopes, every=None):
    """``predict_sequences`` over whole runs; with ``every``, also the frozen-flow wind every ``every`` frames."""
    if every is None:
        return predict_sequences(predictor, slopes), None
    latency = predictor.latency_frames
    pred = np.full(slopes.shape, np.nan, np.float32)
    predictor.reset(len(slopes))
    winds = []
    for t in range(slopes.shape[1] - latency):
        pred[:, t + latency] = predictor.step(slopes[:, t])
        if (t + 1) % every == 0:
            winds.append(np.stack([predictor.wind_speed, predictor.wind_direction], axis=-1))
    return pred, np.stack(winds, axis=1)             # (n_runs, n_bins, 2)


def _identity(name, path):
    """What a stored scenario records of a network's weights, or a clear error when they are missing."""
    if not path.is_file():
        raise ValueError(f"the telemetry study needs {path.name} in data/weights/ for {name!r}; "
                         "train it with python -m aobook train (see README.md)")
    return {"path": f"data/weights/{path.name}", "sha256": sha256(path)}


def _identities(study, scenario):
    """The weights a scenario's stored entry must have been made with: the study's networks and its own."""
    return {name: _identity(name, path) for name, path in study.weights_paths(scenario).items()}


def _entry(study, index, scenario, networks, progress):
    """Run one scenario: tuning runs, test runs, every predictor, the scores."""
    t0 = time.perf_counter()
    L, start, n_frames = study.latency_frames, study.start_frame, study.n_frames
    config = SystemConfig(magnitude=scenario.magnitude)
    system = OpenLoopAO(config)
    speed, direction = scenario.winds(n_frames)
    runs = {kind: LongRun(config, n, n_frames, speed[None], direction[None], study.r0, study.L0,
                          seed=seed + 1000 * index, vibrations=scenario.vibrations)
            for kind, n, seed in (("tune", study.tune_runs, study.tune_seed), ("test", study.n_runs, study.seed))}
    for run in runs.values():
        if run.clearance_px() < 0:
            raise ValueError(f"scenario {scenario.name!r}: the run crosses its own track on the screen")
    tune = runs["tune"].measure(system.wfs, progress=progress)
    slopes = runs["test"].measure(system.wfs, progress=progress)
    noise = slope_noise_covariance(config, runs["tune"].phase(0, 500)[0], seed=study.tune_seed + 1000 * index)
    selection, fits, applied = {}, {}, {"zero-delay": slopes, "delayed": delayed(slopes, L)}
    flop = {}
    for name, predictor in networks.items():
        applied[name] = predict_sequences(predictor, slopes)
        flop[name] = int(predictor.flop_per_frame())
    # the linear filters fitted on simulated sequences (the other chapters' reference lines)
    blind = np.asarray(generate_slopes(config, wind_blind_spec(n_sequences=study.n_fit)))
    if scenario.constant:
        references = reference_predictors(config, scenario.wind_speed[0], scenario.wind_direction[0], L,
                                          n_sequences=study.n_fit)
    else:
        references = {"wind-blind linear": LinearPredictor.select(time_reversed(blind), latency_frames=L)}
    # the Kalman filters' modal basis: the KL modes of simulated slopes of the system (a
    # property of the telescope, as the noise covariance is), not of the few seconds fitted
    flat = blind.reshape(-1, blind.shape[-1]).astype(np.float64)
    values, vectors = np.linalg.eigh(flat.T @ flat / len(flat))
    basis = vectors[:, np.argsort(values)[::-1]]
    for name, predictor in references.items():
        applied[name] = predict_sequences(predictor, slopes)
        fits[name] = {k: predictor.metadata[k] for k in ("n_history", "ridge")}
        flop[name] = int(predictor.flop_per_frame())
    bar = tqdm(study.fit_seconds, desc="telemetry fits", unit="T", disable=not progress)
    for seconds in bar:
        n_fit = study.frames(seconds)
        table = [{"n_history": n, "ridge": r, "mse": _score_window_mse(_predict_from(tune, w, n, L, start), tune,
                                                                        start)}
                 for (n, r), w in _fitted_on_first(tune, n_fit, study.histories, study.ridges, L).items()]
        best = min(table, key=lambda row: row["mse"])
        name = f"telemetry LMMSE {seconds:g} s"
        selection[name] = table
        weights = _fitted_on_first(slopes, n_fit, (best["n_history"],), (best["ridge"],), L)
        chosen = weights[(best["n_history"], best["ridge"])]
        applied[name] = _predict_from(slopes, chosen, best["n_history"], L, start)
        fits[name] = {"n_history": best["n_history"], "ridge": best["ridge"], "fit_frames": n_fit}
        flop[name] = LinearPredictor(chosen[0], best["n_history"], L).flop_per_frame()
        name = f"Kalman {seconds:g} s"
        kalman, applied[name] = _kalman_per_run(slopes, n_fit, noise, basis, L)
        fits[name] = {"fit_frames": n_fit, **{key: [k.metadata[key] for k in kalman]
                                              for key in ("n_modes_without_turbulence", "n_modes_projected")}}
        flop[name] = int(kalman[0].flop_per_frame())
        if scenario.kalman_lines:
            name = f"Kalman + lines {seconds:g} s"
            selection[name], chosen = _tuned_lines(tune, n_fit, noise, basis, L, start, **scenario.kalman_lines)
            resonant, applied[name] = _kalman_per_run(slopes, n_fit, noise, basis, L,
                                                      n_lines=scenario.kalman_lines["n_lines"], line_contrast=chosen)
            fits[name] = {"fit_frames": n_fit, "line_contrast": chosen,
                          "lines": [[{key: round(line[key], 6) for key in ("mode", "frequency", "variance", "radius")}
                                     for line in k.metadata["lines"]] for k in resonant]}
            flop[name] = int(max(k.flop_per_frame() for k in resonant))
    # the sliding LMMSE, RLS and frozen flow: tuned on the tuning runs, then run over the test runs
    candidates = {
        "sliding LMMSE": [dict(window_frames=study.frames(w), refit_every=study.frames(n), n_history=h, ridge=r)
                          for w in study.sliding["window_s"] for n in study.sliding["refit_s"]
                          for h in study.sliding["histories"] for r in study.sliding["ridges"]
                          if study.frames(w) >= study.frames(n)],
        "RLS": [dict(forgetting=f, ridge=r, n_history=study.rls["n_history"]) for f in study.rls["forgetting"]
                for r in study.rls["ridges"]],
        "frozen flow": [dict(lag_frames=k, forgetting_frames=tau) for k in study.frozen_flow["lags"]
                        for tau in study.frozen_flow["forgetting"]]}
    makers = {"sliding LMMSE": lambda c: SlidingLinearPredictor(slopes.shape[-1], latency_frames=L, **c),
              "RLS": lambda c: AdaptivePredictor(slopes.shape[-1], latency_frames=L, **c),
              "frozen flow": lambda c: FrozenFlowPredictor.from_config(config, latency_frames=L, **c)}
    every = study.frames(study.bin_s)
    winds = None
    for name, rows in candidates.items():
        table = []
        for c in tqdm(rows, desc=f"tuning {name}", unit="candidate", disable=not progress):
            prediction, _ = _stream(makers[name](c), tune)
            table.append({**c, "mse": _score_window_mse(prediction, tune, start)})
        best = min(table, key=lambda row: row["mse"])
        chosen = {k: v for k, v in best.items() if k != "mse"}
        selection[name] = table
        predictor = makers[name](chosen)
        applied[name], recorded = _stream(predictor, slopes, every if name == "frozen flow" else None)
        if recorded is not None:
            winds = recorded
        fits[name] = chosen
        flop[name] = int(predictor.flop_per_frame())
    wfe = runs["test"].score(system, applied, progress=progress)
    bins = n_frames // every
    loops = {}
    for name, values in wfe.items():
        per_run = np.mean(values[:, start:], axis=1)
        binned = _binned(values, every, bins)
        loops[name] = {"mean_nm": float(per_run.mean()),
                       "sem_nm": float(per_run.std(ddof=1) / math.sqrt(len(per_run))),
                       "per_run_mean_nm": per_run.tolist(),
                       "binned_nm": [round(float(v), 3) if np.isfinite(v) else None for v in binned.mean(axis=0)]}
    true_speed = speed[every - 1::every][:bins]
    true_direction = direction[every - 1::every][:bins]
    return {"definition": scenario.definition(), "start_frame": start, "n_frames": n_frames,
            "loops": loops, "selection": jsonable(selection), "fits": jsonable(fits), "flop_per_frame": flop,
            "frozen_flow_wind": {"bin_s": study.bin_s, "true_speed": true_speed.tolist(),
                                 "true_direction": true_direction.tolist(),
                                 "speed": np.round(winds[..., 0], 3).tolist(),
                                 "direction": np.round(winds[..., 1], 2).tolist()},
            "screen": {"n_screen": runs["test"].n_screen, "direction": list(runs["test"].direction),
                       "clearance_px": runs["test"].clearance_px()},
            "wall_time_s": round(time.perf_counter() - t0, 1)}


def _binned(values, every, bins):
    """Means over bins of ``every`` frames, (n_runs, bins); NaN where a loop applies nothing yet."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values[:, :bins * every].reshape(len(values), bins, every), axis=2)


def _store(study, path=None):
    return ResultsFile(Path(path) if path is not None else study.results_path,
                       match={"schema": SCHEMA, "protocol": study.protocol()}, entries="scenarios")


def reproduce_telemetry(study, save=None, progress=True, command="python -m aobook reproduce telemetry",
                        scenarios=None):
    """Run the scenarios the results file lacks (or holds for other weights) and add them to it.

    Parameters
    ----------
    study : TelemetryStudy
    save : path, optional
        The results file (default ``data/results/telemetry.json``).
    progress : bool
    command : str
        Recorded in the file.
    scenarios : sequence of str, optional
        Names of the scenarios to run (default all).

    Returns
    -------
    dict
        The record written.
    """
    names = [s.name for s in study.scenarios]
    if scenarios is not None and (not scenarios or not set(scenarios) <= set(names)):
        raise ValueError(f"scenarios = {list(scenarios or [])!r}: give names of the telemetry study's scenarios: "
                         + ", ".join(repr(n) for n in names))
    store = _store(study, save)
    record = store.load()
    for index, scenario in enumerate(study.scenarios):
        if scenarios is not None and scenario.name not in scenarios:
            continue
        identities = _identities(study, scenario)
        stored = store.entries().get(scenario.name)
        if stored and stored.get("definition") == scenario.definition() and stored.get("identities") == identities:
            continue
        networks = {name: StreamingLSTM(load_predictor(path, expected={"latency_frames": study.latency_frames})[0])
                    for name, path in study.weights_paths(scenario).items()}
        entry = {**_entry(study, index, scenario, networks, progress), "identities": identities}

        def change(current, name=scenario.name, entry=entry):
            current["scenarios"][name] = entry
            current["study"] = study.to_dict()
            return current
        record = store.update(change, command)
    if record is None:
        raise ValueError("the telemetry study has no scenario to run")
    return record


def load_telemetry(study=TELEMETRY, path=None):
    """The stored results of ``study``, or None unless every scenario is there for these weights."""
    record = _store(study, path).load()
    if record is None:
        return None
    for scenario in study.scenarios:
        try:
            identities = _identities(study, scenario)
        except ValueError:
            return None
        stored = record["scenarios"].get(scenario.name)
        if not stored or stored.get("definition") != scenario.definition() or stored.get("identities") != identities:
            return None
    return record
