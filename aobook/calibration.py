"""The headline WFEs with the interaction matrix poked small and large: what the calibration explains.

Soapy, the paper's simulator, calibrates with a small poke (its ``iMatValue``, 10 nm or
0.126 rad at 500 nm, which 1 rad stands for within 1%: ``benchmarks/soapy_loop.py``);
aobook pokes 20 rad (``SystemConfig.calibration_poke``). The thresholded centre of
gravity over-reads the small shifts of an undersampled spot, so a small poke
over-estimates the WFS's gain and the loops under-correct. :func:`calibration_comparison`
reruns the headline scenarios of the studies (:data:`CALIBRATION_SCENARIOS`) at each
poke (``python -m aobook calibration``; the ``reproduction`` chapter).
"""

from __future__ import annotations

import time

from tqdm import tqdm

from aobook.evaluation import check_protocol, score_predictors
from aobook.results import ResultsFile
from aobook.studies import STUDIES, network_predictors

__all__ = ["CALIBRATION_SCENARIOS", "calibration_comparison"]

#: The headline scenarios :func:`calibration_comparison` recomputes: (study, scenario).
CALIBRATION_SCENARIOS = (("training-regime", "15 m/s, 0 deg"), ("guide-star-snr", "magnitude 6"),
                         ("guide-star-snr", "magnitude 10"), ("multi-layer", "1 layer"),
                         ("two-frame-latency", "15 m/s, 0 deg"))


def calibration_comparison(save, pokes=(20.0, 1.0), n_sequences=200, command="", progress=True):
    """The headline WFEs with the interaction matrix poked at each amplitude of ``pokes``.

    For each scenario of :data:`CALIBRATION_SCENARIOS` and each poke this runs the
    study's protocol (its seed, frames, cut-off, latency and networks, no baselines)
    on ``n_sequences`` sequences: the same phase and slopes at every poke, only the
    control matrix differs.

    Parameters
    ----------
    save : str or Path
        Results file (:class:`aobook.results.ResultsFile`), rewritten atomically after
        every scenario and poke; runs already in it for the same definition and weights
        are not run again.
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
    networks, identity = {}, {}
    for name, _ in CALIBRATION_SCENARIOS:
        networks[name], study_identity = network_predictors(STUDIES[name], STUDIES[name].predictors)
        identity.update({loop: value["weights"] for loop, value in study_identity.items()})
    definition = {"scenarios": [list(pair) for pair in CALIBRATION_SCENARIOS], "pokes": [float(p) for p in pokes],
                  "n_sequences": int(n_sequences),
                  "studies": {name: {**STUDIES[name].protocol(), "predictors": list(STUDIES[name].predictors),
                                     "scenarios": [s.definition() for s in STUDIES[name].scenarios
                                                   if (name, s.name) in CALIBRATION_SCENARIOS]}
                              for name, _ in CALIBRATION_SCENARIOS}}
    store = ResultsFile(save, match={"definition": definition, "weights": identity}, entries="runs")
    jobs = [(name, scenario, poke) for name, scenario in CALIBRATION_SCENARIOS for poke in pokes]
    record = store.load()
    for name, scenario_name, poke in tqdm(jobs, desc="calibration", unit="run", disable=not progress):
        key = f"{name} / {scenario_name} / poke {poke:g}"
        if key in store.entries():
            continue
        study = STUDIES[name]
        scenario = next(s for s in study.scenarios if s.name == scenario_name)
        config = study.config(scenario).replace(calibration_poke=float(poke))
        t0 = time.perf_counter()
        speed, direction = scenario.winds(n_sequences, study.n_frames)
        scores = score_predictors(config, scenario.layer_profile(study.r0), networks[name], n_sequences,
                                  study.n_frames, seed=study.seed, start_frame=study.start_frame,
                                  latency_frames=study.latency_frames, progress=progress, wind_speed=speed,
                                  wind_direction=direction)
        record = store.add(key, {**scores.summary(), "calibration_poke": float(poke),
                                 "wall_time_s": round(time.perf_counter() - t0, 1)}, command)
    return record if record is not None else store.load()
