"""Training recipes measured side by side at one budget: what makes the LSTM learn the wind.

:func:`compare_recipes` trains the paper's network once per recipe on the same training
sequences, for the same epochs, and scores each on the same unseen sequences three
ways:

- the prediction MSE over frames 12-29 of 30-frame test sequences (arcsec^2);
- in the loop, at given winds, against the zero-delay and delayed loops and the
  wind-known and wind-blind linear predictors (:mod:`aobook.evaluation`);
- a linear probe of the wind vector from the last LSTM's output at frames 15-28,
  fitted on half of the test sequences and scored on the other half: how much of the
  wind the hidden state carries, whether or not the recipe asked for it.

Results are written after every recipe, so an interrupted comparison resumes with the
next one (``python -m aobook compare-recipes``; ``data/results/recipe-comparison.json``).

:func:`data_efficiency` asks the other question a reader choosing a predictor has: how
much training data each one needs. It trains the ``wind`` recipe and fits the ridge
LMMSE filter on nested subsets of the shipped network's training set, and scores all
of them, the shipped network and persistence on the same unseen sequences
(``python -m aobook data-efficiency``; ``data/results/data-efficiency.json``).

:func:`compare_regimes` measures what the cheaper CPU training regimes cost against the
paper's regime, at small scale (``python -m aobook compare-regimes``;
``data/results/regime-comparison.json``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from aobook.atmosphere import single_layer
from aobook.config import SystemConfig
from aobook.datasets import (TrainingSetSpec, cache_dir, generate_slopes, time_reversed, training_arrays,
                             training_winds)
from aobook.metrics import persistence_mse, prediction_mse
from aobook.evaluation import score_predictors
from aobook.loop import OpenLoopAO
from aobook.baselines import reference_predictors
from aobook.predictors import LinearPredictor, LSTMPredictor, load_predictor, predict_sequences
from aobook.provenance import sha256, write_json
from aobook.results import ResultsFile
from aobook.training import TrainingRegime, train
from aobook.wfs import n_slopes

__all__ = ["DEFAULT_RECIPES", "RECIPES", "compare_recipes", "compare_regimes", "data_efficiency", "recipe",
           "wind_probe"]

#: The recipes compared, in order: each adds one lever to the one before it.
RECIPES = ("cpu", "scaled", "scaled+change", "wind")
#: The recipes the shipped comparison runs (``python -m aobook compare-recipes``).
DEFAULT_RECIPES = ("cpu", "scaled+change", "wind")


def recipe(name, epochs):
    """The regime of a recipe of :data:`RECIPES`, trained for ``epochs``.

    - ``"cpu"``: the previous shipped regime (loss on every step, arcsec units);
    - ``"scaled"``: inputs and outputs at unit RMS, the loss on frames 12-29;
    - ``"scaled+change"``: and the output as a change from the last slopes;
    - ``"wind"``: and the auxiliary wind loss (:meth:`TrainingRegime.wind`).
    """
    wind = TrainingRegime.wind()
    regimes = {
        "cpu": TrainingRegime.cpu(),
        "scaled": dataclasses.replace(wind, name="scaled", residual=False, wind_weight=0.0),
        "scaled+change": dataclasses.replace(wind, name="scaled+change", wind_weight=0.0),
        "wind": wind,
    }
    if name not in regimes:
        raise ValueError(f"recipe {name!r} unknown; allowed: {', '.join(RECIPES)}")
    return dataclasses.replace(regimes[name], epochs=int(epochs))


def wind_probe(model, slopes, winds, first_frame=15, ridge=1e-2):
    """How well a ridge regression reads the wind vector off the last LSTM's output.

    The hidden output at every time step from ``first_frame`` on is one sample labelled
    with its sequence's wind; the probe is fitted on the samples of the first half of the
    sequences and scored on those of the second half, so that it never scores a sequence
    it was fitted on.

    Parameters
    ----------
    model : LSTMPredictor
    slopes : numpy.ndarray, shape (n, time, n_slopes)
        Test sequences (arcsec), at least 4.
    winds : numpy.ndarray, shape (n, 2)
        Their wind vectors (m/s).
    first_frame : int
        First time step whose hidden output is read (the state needs a few frames).
    ridge : float
        Ridge relative to the mean diagonal of the features' Gram matrix.

    Returns
    -------
    dict
        ``rms_m_s`` (RMS error per component on the scoring half, m/s), ``r2`` (the
        fraction of the wind vector's variance explained; 0 or less for a state that
        holds no wind) and ``rms_wind_m_s`` (the RMS of the wind components themselves).
    """
    slopes = np.asarray(slopes)
    if len(slopes) < 4:
        raise ValueError(f"a wind probe needs at least 4 test sequences, got {len(slopes)}")
    if not 0 <= first_frame < slopes.shape[1]:
        raise ValueError(f"first_frame = {first_frame} must be in [0, {slopes.shape[1] - 1}]")
    model.eval()
    with torch.no_grad():
        _, features = model(torch.as_tensor(np.array(slopes, np.float32)), return_features=True)
    x = features[:, first_frame:].double().numpy()
    n, k, h = x.shape
    x = np.concatenate([x, np.ones((n, k, 1))], axis=2)
    y = np.repeat(np.asarray(winds, np.float64)[:, None], k, axis=1)
    half = n // 2
    fit_x, fit_y = x[:half].reshape(-1, h + 1), y[:half].reshape(-1, 2)
    score_x, score_y = x[half:].reshape(-1, h + 1), y[half:].reshape(-1, 2)
    gram = fit_x.T @ fit_x
    penalty = ridge * np.trace(gram[:-1, :-1]) / h
    w = np.linalg.solve(gram + penalty * np.diag(np.r_[np.ones(h), 0.0]), fit_x.T @ fit_y)
    err = score_x @ w - score_y
    centred = score_y - score_y.mean(axis=0)
    return {"rms_m_s": float(np.sqrt(np.mean(err**2))), "r2": float(1 - np.sum(err**2) / np.sum(centred**2)),
            "rms_wind_m_s": float(np.sqrt(np.mean(score_y**2)))}


def compare_recipes(save, names=DEFAULT_RECIPES, n_sequences=2500, n_test=500, epochs=16, hidden=(247, 226),
                    winds=((15.0, 0.0), (15.0, 45.0)), n_loop=200, n_fit=1500, seed=2020, test_seed=2026, command="",
                    progress=True):
    """Train the paper's network with each recipe on the same data and score them.

    Parameters
    ----------
    save : str or Path
        Results file, rewritten atomically after every recipe; recipes already in it with
        the same scale are not retrained.
    names : sequence of str
        Recipes of :data:`RECIPES`.
    n_sequences, n_test : int
        Training sequences (before reversal) and unseen 30-frame test sequences, from one
        magnitude-10 random-wind set of ``n_sequences + n_test`` sequences.
    epochs : int
        Epochs of every recipe (the same budget).
    hidden : tuple of int
        LSTM sizes (the paper's 247/226).
    winds : sequence of (float, float)
        Loop scenarios, (m/s, deg).
    n_loop : int
        Loop test sequences of 100 frames per scenario (means after frame 30).
    n_fit : int
        Sequences of 60 frames each linear reference of the loop is fitted on
        (:func:`aobook.baselines.reference_predictors`).
    seed, test_seed : int
        Seed of the data and the trainings; seed of the loop test sequences.
    command : str
        The command line, recorded.
    progress : bool
        Show progress bars.

    Returns
    -------
    dict
        The record written to ``save``.
    """
    config = SystemConfig(magnitude=10.0)
    spec = TrainingSetSpec(n_sequences=n_sequences + n_test, seed=seed)
    scale = {"training_sequences": n_sequences, "samples_after_reversal": 2 * n_sequences, "test_sequences": n_test,
             "epochs": epochs, "hidden": list(hidden), "magnitude": config.magnitude, "seed": seed,
             "loop": {"winds": [list(w) for w in winds], "sequences": n_loop, "frames": 100, "start_frame": 30,
                      "seed": test_seed, "fit_sequences": n_fit},
             "test_mse": "mean over frames 12-29 and slopes of the test sequences, arcsec^2"}
    store = ResultsFile(save, match={"scale": scale}, entries="recipes")
    slopes = np.asarray(generate_slopes(config, spec, progress=progress))
    all_winds = training_winds(spec, augment=False)
    pool, test, test_winds = slopes[:n_sequences], slopes[n_sequences:], all_winds[n_sequences:]
    inputs, targets = training_arrays(pool)
    pool_winds = np.concatenate([all_winds[:n_sequences], -all_winds[:n_sequences]])
    groups = np.tile(np.arange(n_sequences), 2)
    persistence = {"persistence_test_mse": persistence_mse(test)}
    system = OpenLoopAO(config)
    references = {}
    for speed, direction in winds:
        references[(speed, direction)] = reference_predictors(config, speed, direction, n_sequences=n_fit)

    record = store.load()
    for name in names:
        if name in store.entries():
            continue
        regime = recipe(name, epochs)
        model = LSTMPredictor(tuple(hidden), residual=regime.residual, seed=seed)
        t0 = time.perf_counter()
        result = train(model, inputs, targets, regime, seed=seed, groups=groups, progress=progress,
                       winds=pool_winds if regime.wind_weight > 0 else None)
        wall = time.perf_counter() - t0
        row = {"regime": regime.to_dict(), "wall_s": wall, "val_mse": result.val_mse,
               "test_mse": prediction_mse(predict_sequences(model, test), test),
               "val_curve": [h["val_mse"] for h in result.history],
               "wind_probe": wind_probe(model, test[:, :-1], test_winds), "loop": []}
        loop_references = {}
        for (speed, direction), refs in references.items():
            scores = score_predictors(system, single_layer(wind_speed=speed, wind_direction=direction),
                                      {"lstm": model, **refs}, n_loop, 100, seed=test_seed, start_frame=30)
            diff, sem = scores.paired("lstm", "wind-blind linear")
            row["loop"].append({"wind_speed": speed, "wind_direction": direction,
                                "means_nm": {k: scores.mean(k) for k in scores.wfe},
                                "sigma_over_sigma_bw": scores.sigma("lstm") / scores.sigma("delayed"),
                                "lstm_minus_wind_blind_nm": [diff, sem]})
            loop_references[f"{speed:g} m/s {direction:g} deg"] = {
                k: scores.mean(k) for k in ("zero-delay", "delayed", "wind-known linear", "wind-blind linear")}

        def change(current, name=name, row=row, loop_references=loop_references):
            current["recipes"][name] = row
            current["baselines"] = persistence
            current["loop_references"] = {**current.get("loop_references", {}), **loop_references}
            return current
        record = store.update(change, command)
        if progress:
            print(json.dumps({"recipe": name, "test_mse": row["test_mse"], "wall_s": round(wall),
                              "sigma_ratio": [round(r["sigma_over_sigma_bw"], 3) for r in row["loop"]]}),
                  flush=True)
    return record if record is not None else store.load()


def data_efficiency(save, sizes=(100, 300, 1000, 3000, 10000), weights=None, min_samples=24_000, min_epochs=12,
                    n_test=2000, test_seed=4545, command="", progress=True):
    """Prediction error against the number of training sequences, for the LSTM and for LMMSE.

    Each size ``n`` takes the first ``n`` sequences of the shipped network's training set
    (its metadata names the set) and their time reversals. On them the ``wind`` recipe
    trains the network's sizes for ``max(min_epochs, ceil(min_samples / training
    samples))`` epochs, so that a small set still gets ``min_samples`` gradient samples,
    and :meth:`LinearPredictor.select` fits the ridge LMMSE filter. Every predictor,
    the shipped network (the full set) and persistence are scored by the one-frame
    prediction MSE over frames 12-29 of the same ``n_test`` unseen 30-frame sequences.

    Parameters
    ----------
    save : str or Path
        Results file, rewritten atomically after every size; sizes already in it, for the
        same scale and weights, are not run again.
    sizes : sequence of int
        Training sequences before reversal, each at least 10 and below the full set.
    weights : str or Path, optional
        The shipped network (default ``data/weights/mag10.pt``).
    min_samples, min_epochs : int
        The training budget of each size (above).
    n_test, test_seed : int
        Unseen test sequences and their seed (the training set's magnitude and winds).
    command : str
        The command line, recorded.
    progress : bool
        Show progress bars.

    Returns
    -------
    dict
        The record written: ``sizes[str(n)]`` holds ``lstm`` and ``lmmse`` rows (test MSE
        in arcsec^2, wall time, epochs); ``full_set`` the shipped network's and LMMSE's.
    """
    from aobook.studies import DATA

    weights = Path(weights) if weights is not None else DATA / "weights" / "mag10.pt"
    shipped, meta = load_predictor(weights, expected={"n_slopes": n_slopes(SystemConfig(magnitude=10.0))})
    config = SystemConfig(**meta["config"]["system"])
    spec = TrainingSetSpec.from_dict(meta["config"]["training_set"])
    sizes = sorted({int(n) for n in sizes})
    if not sizes or sizes[0] < 10 or sizes[-1] >= spec.n_sequences:
        raise ValueError(f"sizes = {sizes!r} must be integers in [10, {spec.n_sequences}) (the full set is the "
                         f"shipped network's)")
    if int(n_test) < 1:
        raise ValueError(f"n_test = {n_test!r} must be >= 1: a mean over zero sequences is empty")
    scale = {"weights": {"path": str(weights.name), "sha256": sha256(weights)},
             "training_set": dataclasses.asdict(spec),
             "config": config.to_dict(), "min_samples": int(min_samples), "min_epochs": int(min_epochs),
             "recipe": "wind", "hidden": list(shipped.hidden), "n_test": int(n_test), "test_seed": int(test_seed),
             "test_mse": "one-frame prediction MSE over frames 12-29 of 30-frame sequences, arcsec^2"}
    scale = json.loads(json.dumps(scale))                      # as a file holds it, to compare with one
    store = ResultsFile(save, match={"scale": scale}, entries="sizes")
    record = store.load()
    test = np.asarray(generate_slopes(config, dataclasses.replace(spec, n_sequences=int(n_test), seed=int(test_seed)),
                                      progress=progress))

    def test_mse(predictor):
        return prediction_mse(predict_sequences(predictor, test), test)

    pool = generate_slopes(config, spec, progress=progress)
    winds = training_winds(spec, augment=False)
    if record is None or "full_set" not in record:
        t0 = time.perf_counter()
        full = LinearPredictor.select(time_reversed(pool))
        full_set = {
            "n_sequences": spec.n_sequences, "persistence": persistence_mse(test),
            "lstm": {"test_mse": test_mse(shipped), "epochs": meta.get("epochs_run"),
                     "wall_s": meta["history"][-1]["wall_time_s"] if meta.get("history") else None},
            "lmmse": {"test_mse": test_mse(full), "wall_s": time.perf_counter() - t0,
                      "n_history": full.n_history, "ridge": full.metadata.get("ridge")}}
        record = store.update(lambda current: {**current, "full_set": full_set}, command)
    folder = cache_dir() / "data-efficiency"
    folder.mkdir(parents=True, exist_ok=True)
    trained_share = 1.0 - recipe("wind", min_epochs).val_fraction        # of the samples, the rest validates
    for n in sizes:
        if str(n) in record["sizes"]:
            continue
        subset = np.asarray(pool[:n])
        t0 = time.perf_counter()
        lmmse = LinearPredictor.select(time_reversed(subset))
        row = {"lmmse": {"test_mse": test_mse(lmmse), "wall_s": time.perf_counter() - t0,
                         "n_history": lmmse.n_history, "ridge": lmmse.metadata.get("ridge")}}
        inputs, targets = training_arrays(subset)
        regime = recipe("wind", epochs=max(int(min_epochs), math.ceil(min_samples / (trained_share * len(inputs)))))
        model = LSTMPredictor(tuple(shipped.hidden), residual=regime.residual, seed=spec.seed)
        result = train(model, inputs, targets, regime, seed=spec.seed, groups=np.tile(np.arange(n), 2),
                       winds=np.concatenate([winds[:n], -winds[:n]]), progress=progress,
                       checkpoint=folder / f"{weights.stem}-{n}-{scale['weights']['sha256'][:12]}.checkpoint")
        row["lstm"] = {"test_mse": test_mse(model), "wall_s": result.wall_time_s, "epochs": regime.epochs,
                       "val_mse": result.val_mse, "samples_per_epoch": int(len(inputs))}
        record = store.add(str(n), row, command)          # the command of the run that completed it so far
        if progress:
            print(json.dumps({"n_sequences": n, "lstm": row["lstm"]["test_mse"], "lmmse": row["lmmse"]["test_mse"]}),
                  flush=True)
    return record


def compare_regimes(save, n_sequences=2500, n_test=500, epochs=12, hidden=(247, 226), start_frame=12, seed=2020,
                    command=""):
    """The paper's training regime against cheaper variants, by prediction MSE on unseen sequences.

    The paper's regime (batch 128, loss on the last step, its epochs) and four variants
    (batch 512 or 128, loss on every step or the last, ``epochs`` epochs) train the
    same network on the same ``n_sequences`` magnitude-10 sequences (and their
    reversals), and each is scored on ``n_test`` unseen ones.

    Parameters
    ----------
    save : str or Path
        JSON output, written atomically at the end.
    n_sequences, n_test : int
        Training sequences before reversal, and test sequences.
    epochs : int
        Epochs of the cheaper variants.
    hidden : tuple of int
        LSTM sizes.
    start_frame : int
        First frame of the test MSE.
    seed : int
        Seed of the data and of every training.
    command : str
        The command line, recorded.

    Returns
    -------
    dict
        The record written.
    """
    config = SystemConfig(magnitude=10.0)
    spec = TrainingSetSpec(n_sequences=n_sequences + n_test, seed=seed)
    slopes = np.asarray(generate_slopes(config, spec))
    pool, test = slopes[:n_sequences], slopes[n_sequences:]
    inputs, targets = training_arrays(pool)
    groups = np.tile(np.arange(len(pool)), 2)
    regimes = [TrainingRegime.paper()] + [
        TrainingRegime(name=name, epochs=epochs, batch_size=batch, loss_on=loss, lr_patience=3)
        for name, batch, loss in [("b512-all", 512, "all"), ("b512-last", 512, "last"),
                                  ("b128-all", 128, "all"), ("b128-last", 128, "last")]]
    record = {"command": command,
              "scale": {"training_sequences": n_sequences, "samples_after_reversal": len(inputs),
                        "test_sequences": n_test, "hidden": list(hidden), "magnitude": config.magnitude,
                        "seed": seed, "test_mse": f"mean over frames {start_frame}-29 and slopes, arcsec^2"},
              "baselines": {"zero": prediction_mse(np.zeros_like(test), test, start_frame),
                            "persistence": persistence_mse(test, start_frame)},
              "regimes": []}
    for regime in regimes:
        model = LSTMPredictor(tuple(hidden), seed=seed)
        t0 = time.perf_counter()
        result = train(model, inputs, targets, regime, seed=seed, groups=groups, progress=False)
        predicted = predict_sequences(model, test)
        row = {"regime": regime.to_dict(), "val_mse": result.val_mse, "train_mse": result.train_mse,
               "test_mse_t29": prediction_mse(predicted, test, test.shape[1] - 1),
               "test_mse": prediction_mse(predicted, test, start_frame),
               "wall_s": time.perf_counter() - t0, "val_curve": [h["val_mse"] for h in result.history]}
        record["regimes"].append(row)
        print(json.dumps({k: row[k] for k in ("val_mse", "test_mse", "wall_s")} | {"regime": regime.name}),
              flush=True)
    write_json(save, record)
    return record
