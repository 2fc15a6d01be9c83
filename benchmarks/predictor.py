"""Benchmark of the slope predictors: streaming latency per frame and training throughput.

Prints ratios, asserts nothing. Run from the repository root::

    python benchmarks/predictor.py                    # 247/226, torch's thread count
    python benchmarks/predictor.py --threads 1 --batches 50
    python benchmarks/predictor.py --skip-training

Streaming: microseconds per frame at batch 1 on the CPU for the fused
:class:`aobook.predictors.StreamingLSTM` (its matrix products through torch or NumPy,
and its torch backend), for ``torch.lstm_cell`` and for ``torch.nn.LSTM`` called once
per frame with its state carried over, and for the predictors that are not networks, all
in the same run: the linear (LMMSE or EOF) filter :class:`aobook.predictors.LinearPredictor` at the history lengths its
validation split usually picks, the :class:`aobook.predictors.AdaptivePredictor` that
learns on the sequence (its solve amortised), a 24-filter
:class:`aobook.predictors.PredictorBank`, the modal :class:`aobook.predictors.KalmanPredictor`,
the :class:`aobook.predictors.FrozenFlowPredictor` and the
:class:`aobook.predictors.SlidingLinearPredictor` of the telemetry study; against the 6.67 ms frame period at 150 Hz.

Controllers: microseconds per frame at batch 1 of the closed-loop controllers of
:mod:`aobook.controllers` on the default system's matrices, against the integrator
measured in the same run: POLC, POLC with the fused LSTM, and the data-driven controller
(a random identified model of the study's size, 6 frames of pseudo-open-loop modes).

Training: samples per second (best and median of chunks of batches) of forward,
backward and Adam step on random data of the paper's shape (29 frames of 72 slopes), at
batch 128 and 512, with the loss on the last output and on every step; the FLOP/s this
achieves, counting a training step as 3 times the paper's forward FLOP (Table 2 per
frame, times 29 frames; backward ~ 2 x forward); and the time of one epoch and of a
whole regime at the paper's size (200,000 samples, 90% trained on, 10% validated).

On a machine shared with other jobs, compare ``--threads 1`` with ``--threads 2``: torch's
OpenMP threads degrade badly when the cores are oversubscribed, so one thread is often
faster there; the load average printed with the results says how busy the machine was.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from aobook.config import SystemConfig
from aobook.controllers import POLC, DataDrivenController, Integrator, controlled_modes
from aobook.loop import OpenLoopAO
from aobook.predictors import (
    AdaptivePredictor,
    FrozenFlowPredictor,
    KalmanPredictor,
    LinearPredictor,
    LSTMPredictor,
    PredictorBank,
    SlidingLinearPredictor,
    StreamingLSTM,
    flop_table,
    step_time_us,
)
from aobook.training import TrainingRegime

FRAME_PERIOD_US = 1e6 / 150.0


def per_call_us(fn, n_calls, n_warmup=200, repeat_calls=250):
    """Best mean time of ``fn()`` in microseconds over repeats of ``repeat_calls`` calls.

    ``n_calls`` calls in all; the best repeat is the machine's uncontended speed.
    """
    for _ in range(n_warmup):
        fn()
    best = float("inf")
    for _ in range(max(1, n_calls // repeat_calls)):
        t0 = time.perf_counter()
        for _ in range(repeat_calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeat_calls * 1e6)
    return best


def streaming(model, n_frames):
    """Per-frame latency of each streaming implementation at batch 1, in microseconds."""
    rng = np.random.default_rng(0)
    x = (0.2 * rng.standard_normal((1, model.n_slopes))).astype(np.float32)
    results = {}
    for label, kwargs in [("StreamingLSTM numpy (default)", {}),
                          ("StreamingLSTM numpy, torch.mm products", {"matmul": "torch"}),
                          ("StreamingLSTM torch backend (CPU)", {"backend": "torch"})]:
        results[label] = step_time_us(StreamingLSTM(model, **kwargs), n_frames, n_repeats=max(1, n_frames // 250),
                                      n_warmup=200)

    xt = torch.as_tensor(x)
    with torch.inference_mode():
        weights = [(m.weight_ih_l0, m.weight_hh_l0, m.bias_ih_l0, m.bias_hh_l0) for m in model.lstms]
        cell_state = [(torch.zeros(1, h), torch.zeros(1, h)) for h in model.hidden]

        def lstm_cell_step():
            h = xt
            for k, w in enumerate(weights):
                cell_state[k] = torch.lstm_cell(h, cell_state[k], *w)
                h = cell_state[k][0]
            return model.fc(h)
        results["torch.lstm_cell + nn.Linear"] = per_call_us(lstm_cell_step, n_frames)

        x3 = xt[:, None]
        module_state = [None] * len(model.lstms)

        def nn_lstm_step():
            out = x3
            for k, lstm in enumerate(model.lstms):
                out, module_state[k] = lstm(out, module_state[k])
            return model.fc(out)
        results["nn.LSTM modules, one call per frame"] = per_call_us(nn_lstm_step, max(250, n_frames // 4))
    flop = {}

    def random_filter(n_history):
        return LinearPredictor(0.01 * rng.standard_normal((n_history * model.n_slopes + 1, model.n_slopes)),
                               n_history)
    others = {f"LinearPredictor (ridge, EOF), {n} frames": random_filter(n) for n in (3, 8)}
    for n_history in (1, 2):
        others[f"AdaptivePredictor, {n_history} frame(s), solve per 5"] = AdaptivePredictor(
            model.n_slopes, n_history=n_history)
    # as the studies run it (aobook.baselines.wind_bank's defaults): 8 frames, a soft mix
    others["PredictorBank, 24 filters of 8 frames, soft mix"] = PredictorBank(
        {k: random_filter(8) for k in range(24)}, weighting="soft", temperature=0.2)
    # the telemetry yardsticks: a modal Kalman filter on every mode, the frozen-flow predictor of the
    # system, the sliding-window filter as the telemetry study tunes it (its refit amortised)
    n = model.n_slopes
    others["KalmanPredictor, AR(2) on 72 modes"] = KalmanPredictor(
        np.linalg.qr(rng.standard_normal((n, n)))[0], np.zeros(n), np.full(n, 1.5), np.full(n, -0.6),
        np.full(n, 1e-4), np.full(n, 1e-4))
    # with two line states per mode (the telemetry study's n_lines = 2): 6 states per mode
    others["KalmanPredictor, AR(2) and 2 lines on 72 modes"] = KalmanPredictor(
        np.linalg.qr(rng.standard_normal((n, n)))[0], np.zeros(n), np.full(n, 1.5), np.full(n, -0.6),
        np.full(n, 1e-4), np.full(n, 1e-4), lines=(np.full((n, 2), 1.0), np.full((n, 2), -0.98), np.full((n, 2), 1e-5)))
    others["FrozenFlowPredictor, lag 2"] = FrozenFlowPredictor.from_config(SystemConfig(), lag_frames=2)
    for n_history, window_s in ((2, 3), (5, 30)):          # refitted every second
        others[f"SlidingLinearPredictor, {n_history} frames, {window_s} s window"] = SlidingLinearPredictor(
            n, n_history=n_history, window_frames=150 * window_s, refit_every=150)
    for label, predictor in others.items():
        # the adaptive filter's cost changes as it learns: step_time_us times it from a warm state
        results[label] = step_time_us(predictor, n_frames, n_repeats=max(1, n_frames // 250), n_warmup=200)
        flop[label] = predictor.flop_per_frame()
    return results, flop


def controllers(model, n_frames):
    """Per-frame latency of each closed-loop controller at batch 1, in microseconds, and its FLOP."""
    rng = np.random.default_rng(1)
    system = OpenLoopAO(SystemConfig())
    k = controlled_modes(system.control).shape[1]
    identified = DataDrivenController(system.control, -np.eye(k) + 0.01 * rng.standard_normal((k, k)),
                                      0.01 * rng.standard_normal((6 * k, k)), gain=0.8)
    each = {"Integrator": Integrator(system.control, 0.5),
            "POLC": POLC(system.interaction, system.control, 0.8),
            "POLC + StreamingLSTM": POLC(system.interaction, system.control, 0.8, predictor=StreamingLSTM(model)),
            f"DataDrivenController, {k} modes, 6 frames": identified}
    return ({label: step_time_us(c, n_frames, n_repeats=max(1, n_frames // 250), n_warmup=200)
             for label, c in each.items()}, {label: c.flop_per_frame() for label, c in each.items()})


def training_throughput(hidden, n_time, batch_size, loss_on, n_batches, chunk=10, seed=0):
    """Training samples per second (forward, backward, Adam) on random data.

    The batches are timed in chunks of ``chunk``; returns the best and the median chunk
    rate, so that a machine shared with other jobs shows both its uncontended speed
    (best) and what a long run there may see (median).
    """
    model = LSTMPredictor(hidden, seed=seed).train()
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3, eps=1e-7)
    gen = torch.Generator().manual_seed(seed)
    x = 0.2 * torch.randn(batch_size, n_time + 1, model.n_slopes, generator=gen)
    inputs, step_targets = x[:, :-1], x[:, 1:]

    def one_batch():
        out = model(inputs, generator=gen)
        if loss_on == "all":
            loss = torch.mean((out - step_targets) ** 2)
        else:
            loss = torch.mean((out[:, -1] - step_targets[:, -1]) ** 2)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
    for _ in range(3):
        one_batch()
    rates = []
    for _ in range(max(1, n_batches // chunk)):
        t0 = time.perf_counter()
        for _ in range(chunk):
            one_batch()
        rates.append(chunk * batch_size / (time.perf_counter() - t0))
    return max(rates), float(np.median(rates))


def eval_throughput(hidden, n_time, n_samples=4096, seed=0):
    """Validation (forward only, no gradients) samples per second."""
    model = LSTMPredictor(hidden, seed=seed).eval()
    x = 0.2 * torch.randn(n_samples, n_time, model.n_slopes, generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        model(x[:256])
        t0 = time.perf_counter()
        model(x)
    return n_samples / (time.perf_counter() - t0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[247, 226], help="LSTM sizes")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch threads")
    parser.add_argument("--frames", type=int, default=3000, help="streaming frames per timing")
    parser.add_argument("--batches", type=int, default=100, help="training batches per timing")
    parser.add_argument("--chunk", type=int, default=10, help="batches per timed chunk")
    parser.add_argument("--time-steps", type=int, default=29, help="input frames per training sample")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[128, 512])
    parser.add_argument("--samples", type=int, default=200_000, help="paper-sized training set")
    parser.add_argument("--skip-training", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    hidden = tuple(args.hidden)
    flop_frame = flop_table(hidden)[-1].flop
    print(f"LSTM {hidden}, torch {torch.__version__}, {args.threads} torch thread(s); "
          f"{flop_frame:,} FLOP per frame (paper's convention); load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (timings are best of repeats)")

    model = LSTMPredictor(hidden).eval()
    print(f"\nStreaming inference, batch 1, CPU (frame period {FRAME_PERIOD_US:,.0f} us at 150 Hz)")
    results, linear_flop = streaming(model, args.frames)
    fused = min(results["StreamingLSTM numpy (default)"], results["StreamingLSTM numpy, torch.mm products"])
    module = results["nn.LSTM modules, one call per frame"]
    print(f"{'implementation':<46}{'FLOP/frame':>11}{'us/frame':>10}{'of frame':>10}{'GFLOP/s':>9}{'vs nn.LSTM':>12}")
    for label, us in results.items():
        flop = linear_flop.get(label, flop_frame)
        print(f"{label:<46}{flop:>11,}{us:>10.1f}{us / FRAME_PERIOD_US:>10.2%}{flop / us / 1e3:>9.1f}"
              f"{module / us:>11.1f}x")
    print(f"fastest fused step: {fused:.1f} us per frame = {FRAME_PERIOD_US / fused:,.0f} x faster than the frame "
          f"period; nn.LSTM per call {module:.1f} us = {module / fused:.1f} x the fused step")

    print("\nClosed-loop controllers, batch 1, CPU, the default system's matrices")
    times, flop = controllers(model, args.frames)
    peer = times["Integrator"]
    print(f"{'controller':<46}{'FLOP/frame':>11}{'us/frame':>10}{'of frame':>10}{'vs integrator':>15}")
    for label, us in times.items():
        print(f"{label:<46}{flop[label]:>11,}{us:>10.1f}{us / FRAME_PERIOD_US:>10.2%}{us / peer:>14.1f}x")

    if args.skip_training:
        return
    n_train = int(round(args.samples * 0.9))
    n_val = args.samples - n_train
    train_flop = 3 * flop_frame * args.time_steps
    val_rate = eval_throughput(hidden, args.time_steps)
    print(f"\nTraining throughput, random data of shape (batch, {args.time_steps}, 72), "
          f"{args.batches} batches per timing; training FLOP per sample = 3 x {args.time_steps} x "
          f"{flop_frame:,} = {train_flop:,}")
    print(f"validation (forward only): {val_rate:,.0f} samples/s, {n_val:,} samples in {n_val / val_rate:.0f} s")
    print(f"{'batch':>6}{'loss on':>9}{'samples/s best':>16}{'median':>8}{'GFLOP/s':>9}"
          f"{'epoch of ' + format(n_train, ','):>19}")
    epoch_s = {}
    for batch_size in args.batch_sizes:
        for loss_on in ("last", "all"):
            best, median = training_throughput(hidden, args.time_steps, batch_size, loss_on, args.batches,
                                               args.chunk)
            epoch_s[batch_size, loss_on] = n_train / best + n_val / val_rate
            print(f"{batch_size:>6}{loss_on:>9}{best:>16,.0f}{median:>8,.0f}{best * train_flop / 1e9:>9.1f}"
                  f"{epoch_s[batch_size, loss_on] / 60:>15.1f} min", flush=True)
    for regime in (TrainingRegime.paper(), TrainingRegime.cpu(), TrainingRegime.wind()):
        key = (regime.batch_size, regime.loss_on)
        if key not in epoch_s:
            continue
        n = min(args.samples, regime.max_samples or args.samples)
        total = epoch_s[key] * n / args.samples * regime.epochs
        print(f"regime {regime.name!r}: {n:,} samples, batch {regime.batch_size}, loss on {regime.loss_on}, "
              f"{regime.epochs} epochs: about {total / 3600:.1f} h (at the best rate)")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
