#!/usr/bin/env python3
"""Probe: does a gated mixture of linear history filters beside the LSTM lower its error
at a faint guide star?

At magnitude 11 every network of the book stays near the wind-blind linear filter in the
loop, while the wind bank and the wind-known filter average the noise over 8 frames. This
probe trains two networks on the same set, seed and recipe (the ``wind`` regime with the
relative loss, 10 epochs): the LSTM of the book (residual output) and the same LSTM with
``n_experts`` linear filters of the last ``n_history`` frames added to its output, mixed by
a softmax gate read from the last LSTM's state. It scores both, the wind-blind LMMSE filter
fitted on the same training set and persistence by their one-frame prediction MSE on
unseen sequences, against the measured slopes and against the same sequences' noise-free
slopes (the same turbulence, the noise-free WFS)::

    OMP_NUM_THREADS=1 python tools/linear_experts_probe.py --magnitude 11 --sequences 8000 \\
        --out /tmp/linear-experts

The networks checkpoint every epoch into ``--out`` and a rerun resumes them. This is a
probe at small scale, not a registered predictor: it has no streaming form and is not
scored in the loop.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from aobook.config import system_config
from aobook.datasets import TrainingSetSpec, generate_slopes, training_arrays, training_winds
from aobook.predictors import LSTMPredictor
from aobook.predictors.linear import LinearPredictor
from aobook.training import TrainingRegime, train


class LinearExperts(LSTMPredictor):
    """The book's residual LSTM plus a gated mixture of linear filters of the last frames.

    ``s_{t+1} = s_t + (FC(h_t) + sum_m g_m(h_t) W_m [z_t, ..., z_{t-K+1}]) * output_scale``
    with ``z = s / input_scale``, ``g = softmax(G h_t)``; the filters ``W_m`` start at zero,
    the gate at random (so that the filters' gradients differ).
    """

    def __init__(self, n_experts=8, n_history=8, **kwargs):
        super().__init__(residual=True, **kwargs)
        self.n_experts, self.n_history = int(n_experts), int(n_history)
        self.gate = nn.Linear(self.hidden[-1], self.n_experts)
        with torch.no_grad():
            self.gate.weight.normal_(0.0, self.hidden[-1] ** -0.5, generator=torch.Generator().manual_seed(7))
            self.gate.bias.zero_()
        self.experts = nn.Parameter(torch.zeros(self.n_history * self.n_slopes, self.n_experts * self.n_slopes))

    def forward(self, x, generator=None, return_features=False):
        out, features = super().forward(x, generator=generator, return_features=True)
        z = x / self.input_scale
        batch, n_time, n_slopes = x.shape
        padded = nn.functional.pad(z, (0, 0, self.n_history - 1, 0))
        history = torch.cat([padded[:, self.n_history - 1 - lag:self.n_history - 1 - lag + n_time]
                             for lag in range(self.n_history)], dim=-1)
        filtered = (history @ self.experts).view(batch, n_time, self.n_experts, n_slopes)
        mixed = torch.einsum("btm,btms->bts", torch.softmax(self.gate(features), dim=-1), filtered)
        out = out + mixed * self.output_scale
        return (out, features) if return_features else out


def one_frame_errors(predictions, truth, start_frame):
    """Per sequence, the MSE of ``predictions[:, t]`` against ``truth[:, t + 1]`` from ``start_frame``."""
    return ((predictions[:, start_frame:-1] - truth[:, start_frame + 1:]) ** 2).mean(axis=(1, 2))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--magnitude", type=float, default=11.0)
    parser.add_argument("--sequences", type=int, default=8000, help="training sequences (before reversal)")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--experts", type=int, default=8)
    parser.add_argument("--history", type=int, default=8, help="frames each linear filter reads")
    parser.add_argument("--test-sequences", type=int, default=300)
    parser.add_argument("--start-frame", type=int, default=20, help="first scored frame of the 100")
    parser.add_argument("--out", default="/tmp/linear-experts", help="checkpoints and the result")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    config = system_config("default", magnitude=args.magnitude)
    spec = TrainingSetSpec(n_sequences=args.sequences, seed=1)
    slopes = generate_slopes(config, spec)
    regime = TrainingRegime(**{**TrainingRegime.preset("wind").to_dict(), "epochs": args.epochs,
                               "relative_loss": True})
    inputs, targets = training_arrays(slopes, latency_frames=1, step_targets=False)
    test_spec = TrainingSetSpec(n_sequences=args.test_sequences, n_frames=100, seed=2026)
    measured = np.asarray(generate_slopes(config, test_spec))
    noise_free = np.asarray(generate_slopes(system_config("default", magnitude=args.magnitude, noise=False),
                                            test_spec))
    predictions = {"persistence": measured}
    linear = LinearPredictor.select(np.asarray(slopes))
    linear.reset(len(measured))
    predictions["wind-blind linear"] = np.stack([linear.step(measured[:, t]) for t in range(measured.shape[1])], 1)
    for name, model in (("lstm", LSTMPredictor(residual=True)),
                        (f"lstm + {args.experts} linear experts",
                         LinearExperts(n_experts=args.experts, n_history=args.history))):
        train(model, inputs, targets, regime=regime, seed=1, groups=np.tile(np.arange(len(slopes)), 2),
              checkpoint=out / f"{name.replace(' ', '-')}.checkpoint", winds=training_winds(spec))
        with torch.no_grad():
            predictions[name] = model(torch.as_tensor(measured.copy(), dtype=torch.float32)).numpy()
    record = {"magnitude": args.magnitude, "sequences": args.sequences, "epochs": args.epochs,
              "noise_variance_arcsec2": float(np.mean((measured - noise_free) ** 2)), "rows": {}}
    for against, truth in (("measured", measured), ("noise-free", noise_free)):
        errors = {name: one_frame_errors(p, truth, args.start_frame) for name, p in predictions.items()}
        for name, e in errors.items():
            d = e - errors["lstm"]
            row = {"mse": float(e.mean()), "se": float(e.std() / np.sqrt(len(e))),
                   "over_persistence": float(e.mean() / errors["persistence"].mean()),
                   "minus_lstm": float(d.mean()), "minus_lstm_se": float(d.std() / np.sqrt(len(d)))}
            record["rows"][f"{name}, against the {against} slopes"] = row
            print(f"{name:28s} {against:10s} {row['mse']:.4e} +- {row['se']:.1e} arcsec^2, "
                  f"{row['over_persistence']:.3f} of persistence, minus lstm {row['minus_lstm']:+.3e} "
                  f"+- {row['minus_lstm_se']:.1e}")
    (out / "result.json").write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
