"""Command line of aobook: ``python -m aobook <command>``.

Commands
--------
simulate
    Run the open-loop system (``--system default``, the paper's Table 1, or ``paper``, the
    preset of :meth:`aobook.config.SystemConfig.paper`) and print the mean RMS WFE of the
    zero-delay, one-frame and two-frame delayed loops with their standard errors over
    sequences, then the bandwidth error.
lstm-info
    Print the LSTM predictor's parameter counts (Keras and torch conventions) and its
    FLOP table (the paper's Table 2) for given LSTM sizes.
train
    Generate (or reuse the cached) training slopes, train an LSTM predictor with a
    regime (``--regime wind``, aobook's recipe and the default, ``cpu`` or ``paper``),
    resumably, and save its weights and metadata.
compare-recipes
    Train the paper's network with each training recipe (none, unit-RMS scaling, the
    change output, the auxiliary wind loss) for the same epochs on the same data, and
    score each by test MSE, in the loop beside the linear predictors, and by a linear
    probe of the wind from its hidden state.
data-efficiency
    Train the LSTM and fit the LMMSE filter on nested subsets (100 to 10,000 sequences)
    of the shipped network's training set, and score them, the shipped network and
    persistence by prediction MSE on the same unseen sequences.
calibration
    Rerun the headline scenarios of the studies with a 1 rad calibration poke, a small
    poke like the paper's simulator's (Soapy's 10 nm), beside aobook's 20 rad.
compare-regimes
    Train the paper's network with the paper's regime and with cheaper variants (batch
    512, loss on every step, 12 epochs) on a small training set, and compare their
    prediction MSE on unseen sequences: what the CPU regime costs in accuracy.
reproduce
    Run one of the paper's studies (``aobook.studies.STUDIES``), or the closed-loop
    study (``aobook.studies.CLOSED_LOOP``), with its protocol,
    resumably, beside the linear predictors, and write ``data/results/STUDY.json``.
closed-loop
    Run the closed loop at one magnitude and latency: the integrator at its best gain (or
    ``--gain``), pseudo-open-loop control (POLC) and POLC with the shipped LSTM and the
    linear predictors, each gain tuned on sequences apart from the test, beside the
    open-loop zero-delay and delayed loops of the same phase; ``--dm-gain-error``,
    ``--misregistration`` and ``--rotation`` give the true DM a model error;
    ``--telemetry N`` adds the data-driven controller identified on N sequences of the
    loop's own telemetry.
evaluate
    Run shipped weights in the predictive loop on unseen test sequences and print the
    mean RMS WFE of the zero-delay, delayed, predictive, wind-known linear and
    wind-blind linear loops, then sigma_pred, sigma_BW and their ratio; optionally save
    them as JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

__all__ = ["main"]

#: The command-line flags of the test protocol's parameters, for error messages.
_PROTOCOL_FLAGS = {"n_sequences": "--sequences", "n_frames": "--frames", "start_frame": "--discard"}


def _simulate(args):
    import numpy as np

    from aobook.atmosphere import single_layer
    from aobook.config import system_config
    from aobook.evaluation import check_protocol
    from aobook.loop import bandwidth_error, mean_wfe, simulate
    from aobook.metrics import standard_error

    check_protocol(args.sequences, args.frames, args.discard, latency_frames=2, names=_PROTOCOL_FLAGS)
    config = system_config(args.system, magnitude=args.magnitude, frame_rate=args.frame_rate,
                           noise=not args.noise_free)
    profile = single_layer(r0=args.r0, L0=args.L0, wind_speed=args.wind_speed,
                           wind_direction=args.wind_direction, boiling=args.boiling)
    boiling = "" if args.boiling is None else f", boiling {args.boiling:g} per frame"
    print(f"aobook simulate: {args.system} system, magnitude {args.magnitude:g}, wind {args.wind_speed:g} m/s"
          f"{boiling}, r0 {args.r0:g} m, {args.sequences} sequences of {args.frames} frames, seed {args.seed}; "
          f"means over frames {args.discard} to {args.frames - 1}", flush=True)
    result = simulate(config, profile, args.sequences, args.frames, seed=args.seed, latencies=(0, 1, 2))
    start = args.discard
    labels = {0: "zero-delay (latency 0)", 1: "delayed (latency 1 frame)", 2: "delayed (latency 2 frames)"}
    for k, label in labels.items():
        wfe = result.wfe[f"latency {k}"]
        sem = standard_error(np.nanmean(wfe[:, start:], axis=1))
        print(f"mean RMS WFE, {label}: {mean_wfe(wfe, start):.1f} nm "
              f"(standard error {sem:.1f} over {args.sequences} sequences)")
    bw = bandwidth_error(result.wfe["latency 1"], result.wfe["latency 0"], start)
    print(f"bandwidth error sqrt(WFE_1^2 - WFE_0^2): {bw:.1f} nm")
    return 0


def _lstm_info(args):
    from aobook.predictors import format_lstm_info

    print(format_lstm_info(args.hidden, n_slopes=args.n_slopes, frame_rate=args.frame_rate))
    return 0


def _train(args):
    import json

    import numpy as np

    from aobook.config import system_config
    from aobook.datasets import (
        SIMULATOR_VERSION,
        TrainingSetSpec,
        generate_slopes,
        training_arrays,
        training_winds,
    )
    from aobook.predictors import LSTMPredictor, save_predictor
    from aobook.telemetry import TELESCOPE_VIBRATIONS
    from aobook.training import TrainingRegime, train

    changes = {} if args.threshold is None else {"threshold": args.threshold}
    config = system_config(args.system, magnitude=args.magnitude, noise=not args.noise_free, **changes)
    ranges = {name: None if getattr(args, name) is None else tuple(getattr(args, name))
              for name in ("r0_range", "magnitude_range", "boiling_range")}
    vibrations = TELESCOPE_VIBRATIONS if args.vibrations else ()
    spec = TrainingSetSpec(n_sequences=args.sequences, seed=args.seed,
                           wind_speed_range=tuple(args.wind_speed_range), vibrations=vibrations, **ranges,
                           layers_range=None if args.layers_range is None else tuple(args.layers_range),
                           one_direction_share=args.one_direction_share, speed_change_share=args.speed_change_share)
    regime = TrainingRegime.preset(args.regime)
    overrides = {key: getattr(args, key) for key in ("epochs", "batch_size", "loss_on", "lr_patience")
                 if getattr(args, key) is not None}
    if args.relative_loss:
        overrides["relative_loss"] = True
    if overrides:
        regime = TrainingRegime(**{**regime.to_dict(), **overrides})
    slopes = generate_slopes(config, spec, device=args.device)
    inputs, targets = training_arrays(slopes, latency_frames=args.latency,
                                      step_targets=regime.loss_on == "all" and args.latency > 1)
    groups = np.tile(np.arange(len(slopes)), 2)  # a sequence and its reversal stay together
    model = LSTMPredictor(hidden=tuple(args.hidden), n_slopes=slopes.shape[-1], latency_frames=args.latency,
                          residual=regime.residual)
    checkpoint = args.checkpoint or f"{args.out}.checkpoint"
    result = train(model, inputs, targets, regime=regime, seed=args.seed, groups=groups,
                   checkpoint=checkpoint, device=args.device, winds=training_winds(spec))
    metadata = {"config": {"system": config.to_dict(), "training_set": spec.to_dict(),
                           "simulator_version": SIMULATOR_VERSION,
                           "augmentation": "time reversal", "latency_frames": args.latency},
                **result.metadata(),
                "command": "python -m aobook train " + " ".join(args.argv)}
    record = save_predictor(args.out, model, metadata)
    print(json.dumps({k: record[k] for k in ("train_mse", "val_mse", "wall_time_s", "epochs_run")}))
    return 0


def _compare_regimes(args):
    from aobook.recipes import compare_regimes

    compare_regimes(args.save, n_sequences=args.sequences, n_test=args.test_sequences, epochs=args.epochs,
                    hidden=tuple(args.hidden), start_frame=args.start_frame, seed=args.seed,
                    command="python -m aobook compare-regimes " + " ".join(args.argv))
    return 0


def _compare_recipes(args):
    from aobook.recipes import compare_recipes

    compare_recipes(args.save, names=args.recipes, n_sequences=args.sequences, n_test=args.test_sequences,
                    epochs=args.epochs, hidden=tuple(args.hidden), n_loop=args.loop_sequences,
                    n_fit=args.fit_sequences, seed=args.seed,
                    command="python -m aobook compare-recipes " + " ".join(args.argv))
    return 0


def _data_efficiency(args):
    from aobook.recipes import data_efficiency

    data_efficiency(args.save, sizes=args.sizes, weights=args.weights, min_samples=args.min_samples,
                    n_test=args.test_sequences, command="python -m aobook data-efficiency " + " ".join(args.argv))
    return 0


def _calibration(args):
    from aobook.calibration import calibration_comparison

    calibration_comparison(args.save, pokes=tuple(args.pokes), n_sequences=args.sequences,
                           command="python -m aobook calibration " + " ".join(args.argv))
    return 0


def _reproduce(args):
    from aobook.evaluation import check_protocol
    from aobook.studies import all_studies, reproduce
    from aobook.telemetry import TelemetryStudy

    known = all_studies()

    if args.all == (args.study is not None):
        raise ValueError(f"give one study or --all; studies: {', '.join(known)}")
    if args.all and args.scenario:
        raise ValueError("--scenario needs one study, not --all")
    if args.scenario:
        allowed = [s.name for s in known[args.study].scenarios] if args.study in known else []
        unknown = [name for name in args.scenario if name not in allowed]
        if allowed and unknown:
            raise ValueError(f"--scenario {unknown[0]!r} is not a scenario of {args.study!r}; allowed: "
                             + ", ".join(repr(n) for n in allowed))
    names = list(known) if args.all else [args.study]
    if not set(names) <= set(known):
        raise ValueError(f"study {args.study!r} unknown; allowed: {', '.join(known)}")
    failed = []
    for name in names:
        study = known[name]
        if args.sequences is not None:
            check_protocol(args.sequences, study.n_frames, study.start_frame, study.latency_frames,
                           names=_PROTOCOL_FLAGS)
            size = "n_runs" if isinstance(study, TelemetryStudy) else "n_sequences"
            study = dataclasses.replace(study, **{size: args.sequences})
        save = args.save if args.save and not args.all else None
        try:
            study = study.on(args.system)
            # the whole study's command, without --scenario: a part computes its scenarios exactly as
            # the whole run does (same seeds), so that command regenerates the file the parts wrote
            command = "python -m aobook reproduce " + " ".join(_without_option(args.argv, "--scenario"))
            record = reproduce(study, save=save, command=command, scenarios=args.scenario)
        except ValueError as err:
            if not args.all:
                raise
            print(f"{name}: not run: {err}", file=sys.stderr)
            failed.append(name)
            continue
        for scenario, result in record["scenarios"].items():
            means = ", ".join(f"{k} {v['mean_nm']:.1f}" for k, v in result["loops"].items())
            print(f"{name}, {scenario}: means from frame {result['start_frame']}: {means} nm")
    if failed:
        print(f"not run: {', '.join(failed)}", file=sys.stderr)
        return 2
    return 0


def _evaluate(args):
    import time

    from aobook.atmosphere import single_layer
    from aobook.config import system_config
    from aobook.evaluation import check_protocol, score_predictors
    from aobook.baselines import reference_predictors
    from aobook.predictors import load_predictor
    from aobook.provenance import git_commit, sha256, write_json
    from aobook.wfs import n_slopes

    config = system_config(args.system, magnitude=args.magnitude)
    model, meta = load_predictor(args.weights, expected={"n_slopes": n_slopes(config)})
    latency = model.latency_frames
    check_protocol(args.sequences, args.frames, args.discard, latency, names=_PROTOCOL_FLAGS)
    t0 = time.perf_counter()
    predictors = {"predictive": model}
    if not args.no_linear:
        predictors.update(reference_predictors(config, args.wind_speed, args.wind_direction, latency,
                                               n_sequences=args.fit_sequences, progress=True))
    scores = score_predictors(config, single_layer(wind_speed=args.wind_speed, wind_direction=args.wind_direction),
                              predictors, args.sequences, args.frames, seed=args.seed, start_frame=args.discard,
                              latency_frames=latency, progress=True)
    summary = scores.summary()
    lines = [(name, scores.mean(name), scores.sem(name)) for name in ("zero-delay", "delayed", *predictors)]
    for name, mean, sem in lines:
        print(f"mean RMS WFE after frame {args.discard}, {name}: {mean:.1f} +- {sem:.1f} nm")
    sigma_pred, sigma_bw = scores.sigma("predictive"), scores.sigma("delayed")
    print(f"sigma_pred: {sigma_pred:.1f} nm")
    print(f"sigma_BW: {sigma_bw:.1f} nm")
    print(f"sigma_pred / sigma_BW: {sigma_pred / sigma_bw:.3f}")
    record = {"weights": str(args.weights), "weights_sha256": sha256(args.weights),
              "weights_regime": meta.get("regime", {}).get("name"),
              "system": args.system, "magnitude": args.magnitude, "wind_speed": args.wind_speed,
              "wind_direction": args.wind_direction,
              "seed": args.seed, **summary,
              "fits": {name: p.metadata for name, p in predictors.items() if name != "predictive"},
              "wall_time_s": round(time.perf_counter() - t0, 1),
              "command": "python -m aobook evaluate " + " ".join(args.argv), "commit": git_commit()}
    for reference in ("delayed", "zero-delay", *(() if args.no_linear else ("wind-blind linear",))):
        diff, sem = scores.paired("predictive", reference)
        print(f"predictive - {reference}, per sequence: {diff:+.2f} +- {sem:.2f} nm")
    if args.save:
        write_json(args.save, record)
    return 0


def _closed_loop(args):
    import time

    from aobook.atmosphere import single_layer
    from aobook.baselines import reference_predictors
    from aobook.closed_loop import ClosedLoopAO, Identification, score_controllers, tuned_controllers
    from aobook.config import SystemConfig
    from aobook.controllers import check_gain
    from aobook.evaluation import check_protocol
    from aobook.predictors import IteratedPredictor, StreamingLSTM, load_predictor
    from aobook.provenance import git_commit, write_json
    from aobook.wfs import n_slopes

    if args.gain is not None:
        check_gain(args.gain, "--gain")
    if args.latency < 1:
        raise ValueError(f"--latency = {args.latency} must be >= 1: a closed loop cannot apply a command "
                         f"during the frame it is measured in")
    check_protocol(args.sequences, args.frames, args.discard, args.latency, names=_PROTOCOL_FLAGS)
    check_protocol(args.tune_sequences, args.frames, args.discard, args.latency,
                   names={**_PROTOCOL_FLAGS, "n_sequences": "--tune-sequences"})
    if not args.calibration_poke > 0:
        raise ValueError(f"--calibration-poke = {args.calibration_poke} must be > 0 (rad at 500 nm)")
    if args.telemetry < 0:
        raise ValueError(f"--telemetry = {args.telemetry} must be >= 0 (0: no data-driven controller)")
    if not args.probe_rms > 0:
        raise ValueError(f"--probe-rms = {args.probe_rms} must be > 0 (command units)")
    identification = (Identification(n_sequences=args.telemetry, probe_rms=args.probe_rms) if args.telemetry
                      else None)
    if not -1 < args.dm_gain_error:
        raise ValueError(f"--dm-gain-error = {args.dm_gain_error} must be > -1 (the true DM response is "
                         f"1 + this times the model's)")
    t0 = time.perf_counter()
    config = SystemConfig(magnitude=args.magnitude, calibration_poke=args.calibration_poke)
    loop = ClosedLoopAO(config, dm_gain=1 + args.dm_gain_error, misregistration=(args.misregistration, 0.0),
                        rotation=args.rotation)
    profile = single_layer(wind_speed=args.wind_speed, wind_direction=args.wind_direction)
    weights = args.weights or ("data/weights/mag10.pt" if args.latency == 1 else "data/weights/mag10-2frame.pt")
    model, _ = load_predictor(weights, expected={"n_slopes": n_slopes(config)})
    network = StreamingLSTM(model, metadata={"weights": str(weights)})
    if network.latency_frames != args.latency:
        if args.latency % network.latency_frames:
            raise ValueError(f"--weights {weights} predicts {network.latency_frames} frames ahead, which does not "
                             f"divide --latency {args.latency}")
        network = IteratedPredictor(network, n_steps=args.latency // network.latency_frames)
    predictors = {"LSTM": network}
    if not args.no_linear:
        predictors.update(reference_predictors(config, args.wind_speed, args.wind_direction, args.latency,
                                               n_sequences=args.fit_sequences, progress=True))
    print(f"aobook closed-loop: magnitude {args.magnitude:g}, latency {args.latency} frame(s), wind "
          f"{args.wind_speed:g} m/s, calibration poke {args.calibration_poke:g} rad, true DM: gain "
          f"{1 + args.dm_gain_error:g}, shift {args.misregistration:g} subaperture, rotation {args.rotation:g} deg; "
          f"gains tuned on {args.tune_sequences} sequences (seed {args.tune_seed}); {args.sequences} test "
          f"sequences of {args.frames} frames (seed {args.seed}), means from frame {args.discard}", flush=True)
    controllers, tuning = tuned_controllers(loop, profile, predictors, args.latency, integrator_gain=args.gain,
                                            n_sequences=args.tune_sequences, n_frames=args.frames,
                                            seed=args.tune_seed, start_frame=args.discard, progress=True,
                                            identification=identification)
    scores = score_controllers(loop, profile, controllers, args.sequences, args.frames, seed=args.seed,
                               start_frame=args.discard, latency_frames=args.latency, progress=True)
    labels = {"zero-delay": "zero-delay (open loop)", "delayed": f"delayed (open loop, {args.latency} frame(s))"}
    labels.update({name: f"{name} (gain {tuning[name]['gain']:g})" for name in controllers})
    for name, label in labels.items():
        print(f"{label}: {scores.mean(name):.1f} ± {scores.sem(name):.1f} nm")
    for name in controllers:
        if name != "integrator":
            diff, sem = scores.paired(name, "integrator")
            print(f"{name} - integrator, per sequence: {diff:+.2f} ± {sem:.2f} nm")
    if "data-driven" in tuning:
        identified = tuning["data-driven"]["identification"]
        print(f"data-driven: identified on {identified['identification_n_sequences']} probed sequences (probe "
              f"{identified['identification_probe_rms']:g} per mode; the probed integrator "
              f"{identified['telemetry_wfe_nm']:.1f} nm); DM response as the sensor sees it "
              f"{identified['dm_response']:.3f} of the calibrated one")
    if args.save:
        write_json(args.save, {**scores.summary(), "tuning": tuning, "model_error": loop.model_error,
                               "config": config.to_dict(), "wall_time_s": round(time.perf_counter() - t0, 1),
                               "command": "python -m aobook closed-loop " + " ".join(args.argv),
                               "commit": git_commit()})
    return 0


def _defaults(argv, command, module, function):
    """The default of each parameter of ``module.function``, read only when ``command`` runs.

    The command line takes an experiment's defaults from its function, so that they are
    written once; the module is imported only for the command that needs it.
    """
    if argv[:1] != [command]:
        return {}
    import importlib
    import inspect

    parameters = inspect.signature(getattr(importlib.import_module(module), function)).parameters
    return {name: _Values(p.default) if isinstance(p.default, tuple) else p.default
            for name, p in parameters.items() if p.default is not inspect.Parameter.empty}


class _Values(list):
    """A default list of values, shown in ``--help`` as the command line would take them."""

    def __str__(self):
        return " ".join(str(v) for v in self)


def _studies_epilog():
    """The studies ``reproduce`` accepts, each with its scenarios and what it scores."""
    from aobook.studies import all_studies

    lines = ["studies and their scenarios (--scenario NAME):"]
    for name, study in all_studies().items():
        lines.append(f"  {name} (paper section {study.section}; {', '.join(study.loops())})")
        lines.extend(f"      {scenario.name!r}" for scenario in study.scenarios)
    return "\n".join(lines)


def _system_names():
    """The named systems of ``--system`` (:data:`aobook.config.SYSTEMS`)."""
    from aobook.config import SYSTEMS

    return list(SYSTEMS)


def _default_probe_rms():
    from aobook.closed_loop import Identification

    return Identification().probe_rms


def _build_parser(argv=()):
    """The parser; ``argv`` decides whether the studies are read for ``reproduce --help``."""
    parser = argparse.ArgumentParser(prog="python -m aobook", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="WFE of the zero-delay and delayed loops")
    sim.add_argument("--system", default="default", choices=_system_names(),
                     help="the system: default (the paper's Table 1, the book's system) or paper (the preset "
                          "that tests Soapy's code defaults, SystemConfig.paper; see aobook.presets) (default)")
    sim.add_argument("--magnitude", type=float, default=10.0, help="guide-star magnitude (10)")
    sim.add_argument("--wind-speed", type=float, default=15.0, help="wind speed in m/s (15)")
    sim.add_argument("--wind-direction", type=float, default=0.0, help="wind direction in deg (0)")
    sim.add_argument("--boiling", type=float, default=None,
                     help="boiling rate: the per-frame autoregressive coefficient in (0, 1] of every Fourier "
                          "mode of the layer (aobook.atmosphere.BoilingScreens); default frozen flow")
    sim.add_argument("--r0", type=float, default=0.16, help="Fried parameter in m at 500 nm (0.16)")
    sim.add_argument("--L0", type=float, default=25.0, help="outer scale in m (25)")
    sim.add_argument("--frame-rate", type=float, default=150.0, help="frame rate in Hz (150)")
    sim.add_argument("--sequences", type=int, default=50, help="number of sequences (50)")
    sim.add_argument("--frames", type=int, default=100, help="frames per sequence (100)")
    sim.add_argument("--discard", type=int, default=2, help="first frames left out of the means (2)")
    sim.add_argument("--noise-free", action="store_true", help="no photon or read noise")
    sim.add_argument("--seed", type=int, default=0, help="seed of the run (0)")
    sim.set_defaults(func=_simulate)
    info = sub.add_parser("lstm-info", help="parameter counts and FLOP table of an LSTM predictor")
    info.add_argument("--hidden", type=int, nargs="+", default=[247, 226],
                      help="output size of each stacked LSTM cell (247 226)")
    info.add_argument("--n-slopes", type=int, default=72, help="slopes per frame (72)")
    info.add_argument("--frame-rate", type=float, default=150.0, help="frame rate in Hz (150)")
    info.set_defaults(func=_lstm_info)
    tr = sub.add_parser("train", help="train an LSTM predictor and save its weights")
    tr.add_argument("--magnitude", type=float, default=10.0, help="guide-star magnitude of the training set (10)")
    tr.add_argument("--noise-free", action="store_true", help="train without WFS noise")
    tr.add_argument("--system", default="default", choices=_system_names(),
                    help="the system the training slopes are simulated with: default or paper (default)")
    tr.add_argument("--threshold", type=float, default=None,
                    help="TCoG threshold instead of the system's (0.1 in the default system, 0 in paper)")
    tr.add_argument("--sequences", type=int, default=100_000,
                    help="training sequences before the reversal augmentation (100000, the paper's)")
    tr.add_argument("--regime", default="wind",
                    help="training regime: wind (aobook's recipe), cpu or paper (wind)")
    tr.add_argument("--epochs", type=int, default=None, help="override the regime's number of epochs")
    tr.add_argument("--batch-size", type=int, default=None, help="override the regime's batch size")
    tr.add_argument("--loss-on", choices=("last", "all"), default=None,
                    help="override the regime's loss: last output or every time step")
    tr.add_argument("--lr-patience", type=int, default=None,
                    help="override the epochs without improvement before the learning rate drops")
    tr.add_argument("--wind-speed-range", type=float, nargs=2, default=[10.0, 15.0], metavar=("LO", "HI"),
                    help="wind speeds of the training set, uniform, m/s (10 15)")
    tr.add_argument("--r0-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="draw each chunk's r0 in this range, m (default: 0.16 for all)")
    tr.add_argument("--magnitude-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="draw each chunk's guide-star magnitude in this range (default: --magnitude for all)")
    tr.add_argument("--boiling-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="draw each chunk's boiling rate per frame in this range, 1 = frozen (default: frozen)")
    tr.add_argument("--layers-range", type=int, nargs=2, default=None, metavar=("LO", "HI"),
                    help="draw each chunk's number of layers in this range, each layer with its own wind (one)")
    tr.add_argument("--one-direction-share", type=float, default=0.0,
                    help="fraction of the several-layer chunks whose layers share one direction (0)")
    tr.add_argument("--speed-change-share", type=float, default=0.0,
                    help="fraction of the chunks whose wind speed changes once within each sequence (0)")
    tr.add_argument("--vibrations", action="store_true",
                    help="add the telescope's tip-tilt lines of the telemetry and closed-loop studies to every "
                         "sequence (15 Hz, 10 mas along x; 45 Hz, 5 mas along y)")
    tr.add_argument("--relative-loss", action="store_true",
                    help="weigh each sequence's error by its own persistence error (TrainingRegime.relative_loss)")
    tr.add_argument("--hidden", type=int, nargs="+", default=[247, 226], help="LSTM sizes (247 226)")
    tr.add_argument("--latency", type=int, default=1, help="frames predicted ahead: 1 or 2 (1)")
    tr.add_argument("--seed", type=int, default=1, help="seed of the data and the training (1)")
    tr.add_argument("--device", default="cpu", help="torch device, e.g. cuda (cpu)")
    tr.add_argument("--out", default="data/weights/mag10.pt", help="weights file (data/weights/mag10.pt)")
    tr.add_argument("--checkpoint", default=None, help="checkpoint file (OUT.checkpoint)")
    tr.set_defaults(func=_train)
    d = _defaults(argv, "compare-regimes", "aobook.recipes", "compare_regimes")
    cr = sub.add_parser("compare-regimes", help="what the CPU training regime costs, at small scale")
    cr.add_argument("--sequences", type=int, default=d.get("n_sequences"),
                    help="training sequences before reversal (%(default)s)")
    cr.add_argument("--test-sequences", type=int, default=d.get("n_test"), help="unseen test sequences (%(default)s)")
    cr.add_argument("--epochs", type=int, default=d.get("epochs"), help="epochs of the cheaper variants (%(default)s)")
    cr.add_argument("--hidden", type=int, nargs="+", default=d.get("hidden"), help="LSTM sizes (%(default)s)")
    cr.add_argument("--start-frame", type=int, default=d.get("start_frame"),
                    help="first frame of the test MSE (%(default)s)")
    cr.add_argument("--seed", type=int, default=d.get("seed"), help="seed of the data and the trainings (%(default)s)")
    cr.add_argument("--save", default="data/results/regime-comparison.json", help="JSON output")
    cr.set_defaults(func=_compare_regimes)
    d = _defaults(argv, "compare-recipes", "aobook.recipes", "compare_recipes")
    rc = sub.add_parser("compare-recipes", help="what makes the LSTM learn the wind, each lever at one budget")
    rc.add_argument("--recipes", nargs="+", default=d.get("names"),
                    help="recipes to train, each adding levers: cpu, scaled, scaled+change, wind (%(default)s)")
    rc.add_argument("--sequences", type=int, default=d.get("n_sequences"),
                    help="training sequences before reversal (%(default)s)")
    rc.add_argument("--test-sequences", type=int, default=d.get("n_test"),
                    help="unseen 30-frame test sequences (%(default)s)")
    rc.add_argument("--epochs", type=int, default=d.get("epochs"), help="epochs of every recipe (%(default)s)")
    rc.add_argument("--hidden", type=int, nargs="+", default=d.get("hidden"), help="LSTM sizes (%(default)s)")
    rc.add_argument("--loop-sequences", type=int, default=d.get("n_loop"),
                    help="100-frame loop test sequences per wind (%(default)s)")
    rc.add_argument("--fit-sequences", type=int, default=d.get("n_fit"),
                    help="60-frame sequences each linear reference of the loop is fitted on (%(default)s)")
    rc.add_argument("--seed", type=int, default=d.get("seed"), help="seed of the data and the trainings (%(default)s)")
    rc.add_argument("--save", default="data/results/recipe-comparison.json", help="JSON output")
    rc.set_defaults(func=_compare_recipes)
    d = _defaults(argv, "data-efficiency", "aobook.recipes", "data_efficiency")
    de = sub.add_parser("data-efficiency", help="prediction error against training sequences, LSTM and LMMSE")
    de.add_argument("--sizes", type=int, nargs="+", default=d.get("sizes"),
                    help="training sequences before reversal, nested subsets of the shipped set (%(default)s)")
    de.add_argument("--weights", default=None, help="the shipped network and its set (data/weights/mag10.pt)")
    de.add_argument("--min-samples", type=int, default=d.get("min_samples"),
                    help="gradient samples each network gets at least (%(default)s)")
    de.add_argument("--test-sequences", type=int, default=d.get("n_test"),
                    help="unseen 30-frame test sequences (%(default)s)")
    de.add_argument("--save", default="data/results/data-efficiency.json", help="JSON output")
    de.set_defaults(func=_data_efficiency)
    d = _defaults(argv, "calibration", "aobook.calibration", "calibration_comparison")
    ca = sub.add_parser("calibration", help="the headline WFEs with a 20 rad and a 1 rad calibration poke")
    ca.add_argument("--pokes", type=float, nargs="+", default=d.get("pokes"),
                    help="poke amplitudes in rad at 500 nm (%(default)s; 1 rad stands for Soapy's 10 nm)")
    ca.add_argument("--sequences", type=int, default=d.get("n_sequences"),
                    help="test sequences per scenario and poke (%(default)s)")
    ca.add_argument("--save", default="data/results/calibration.json", help="JSON output")
    ca.set_defaults(func=_calibration)
    rp = sub.add_parser("reproduce", help="one of the paper's studies at full scale, resumable",
                        epilog=_studies_epilog() if argv[:1] == ["reproduce"] else None,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    rp.add_argument("study", nargs="?", default=None, help="study name (listed below)")
    rp.add_argument("--all", action="store_true", help="every study")
    rp.add_argument("--system", default="default", choices=_system_names(),
                    help="the system: default, or paper (its networks data/weights/paper-NAME.pt, its "
                         "results data/results/paper/STUDY.json) (default)")
    rp.add_argument("--sequences", type=int, default=None,
                    help="test sequences per scenario instead of the study's (recorded)")
    rp.add_argument("--scenario", action="append", default=None,
                    help="run only this scenario (repeatable); processes given different scenarios "
                         "can run at once and share the results file")
    rp.add_argument("--save", default=None, help="results file (data/results/STUDY.json)")
    rp.set_defaults(func=_reproduce)
    cl = sub.add_parser("closed-loop", help="integrator, POLC and POLC with predictors, in closed loop")
    cl.add_argument("--magnitude", type=float, default=10.0, help="guide-star magnitude (10)")
    cl.add_argument("--latency", type=int, default=1, help="frames from a measurement to its command, >= 1 (1)")
    cl.add_argument("--gain", type=float, default=None,
                    help="integrator gain in (0, 2] instead of the best of the tuning scan")
    cl.add_argument("--calibration-poke", type=float, default=20.0,
                    help="poke of the interaction matrix in rad at 500 nm (20)")
    cl.add_argument("--dm-gain-error", type=float, default=0.0,
                    help="the true DM responds 1 + this times the model's (0; 0.1 is a 10%% error)")
    cl.add_argument("--misregistration", type=float, default=0.0,
                    help="lateral shift of the true DM along x, in subapertures (0)")
    cl.add_argument("--rotation", type=float, default=0.0, help="rotation of the true DM in deg (0)")
    cl.add_argument("--wind-speed", type=float, default=15.0, help="wind speed in m/s (15)")
    cl.add_argument("--wind-direction", type=float, default=0.0, help="wind direction in deg (0)")
    cl.add_argument("--weights", default=None,
                    help="the LSTM inside POLC (data/weights/mag10.pt at latency 1, mag10-2frame.pt at 2)")
    cl.add_argument("--no-linear", action="store_true", help="skip POLC with the linear predictors")
    cl.add_argument("--fit-sequences", type=int, default=600,
                    help="60-frame open-loop sequences each linear predictor is fitted on (600)")
    cl.add_argument("--telemetry", type=int, default=0,
                    help="closed-loop telemetry sequences the data-driven controller is identified on "
                         "(0: none; 300 as the closed-loop study)")
    cl.add_argument("--probe-rms", type=float, default=_default_probe_rms(),
                    help="RMS of the probe in the commands while telemetry is taken, per controlled mode, "
                         "in command units (%(default)s)")
    cl.add_argument("--sequences", type=int, default=50, help="test sequences (50)")
    cl.add_argument("--tune-sequences", type=int, default=20, help="sequences every gain is tuned on (20)")
    cl.add_argument("--frames", type=int, default=100, help="frames per sequence (100)")
    cl.add_argument("--discard", type=int, default=30, help="first frame of the means (30)")
    cl.add_argument("--seed", type=int, default=2026, help="seed of the test sequences (2026)")
    cl.add_argument("--tune-seed", type=int, default=9001, help="seed of the tuning sequences (9001)")
    cl.add_argument("--save", default=None, help="write the scores and the tuning scans to this JSON file")
    cl.set_defaults(func=_closed_loop)
    ev = sub.add_parser("evaluate", help="WFE of the predictive loop with saved weights")
    ev.add_argument("--weights", default="data/weights/mag10.pt", help="weights file")
    ev.add_argument("--system", default="default", choices=_system_names(),
                    help="the system of the test: default or paper; give weights trained on it (default)")
    ev.add_argument("--magnitude", type=float, default=10.0, help="guide-star magnitude (10)")
    ev.add_argument("--wind-speed", type=float, default=15.0, help="wind speed in m/s (15)")
    ev.add_argument("--wind-direction", type=float, default=0.0, help="wind direction in deg (0)")
    ev.add_argument("--sequences", type=int, default=1000, help="test sequences (1000, the paper's)")
    ev.add_argument("--frames", type=int, default=100, help="frames per sequence (100)")
    ev.add_argument("--discard", type=int, default=30,
                    help="first frame of the means (30, the paper's cut-off for sigma_pred)")
    ev.add_argument("--no-linear", action="store_true",
                    help="skip the wind-known and wind-blind linear reference loops")
    ev.add_argument("--fit-sequences", type=int, default=1500,
                    help="60-frame sequences each linear reference is fitted on (1500)")
    ev.add_argument("--seed", type=int, default=2026, help="seed of the test set, unseen in training (2026)")
    ev.add_argument("--save", default=None, help="write the figures to this JSON file")
    ev.set_defaults(func=_evaluate)
    return parser


def _without_option(argv, option):
    """``argv`` without every ``option VALUE`` and ``option=VALUE``."""
    out, skip = [], False
    for token in argv:
        if skip:
            skip = False
        elif token == option:
            skip = True
        elif not token.startswith(option + "="):
            out.append(token)
    return out


def main(argv=None):
    """Entry point; returns the exit status.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (``sys.argv[1:]`` by default).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _build_parser(argv).parse_args(argv)
    args.argv = argv[1:]
    try:
        return args.func(args)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
