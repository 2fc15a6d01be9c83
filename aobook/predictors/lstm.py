"""The LSTM slope predictor of Liu et al. (MNRAS): the network and its costs.

The network (paper, section 3.2 and its figure of the unrolled network) is a stack of
one or two LSTM cells followed by a fully connected (FC) layer back to the 72 slopes of
the 7x7 Shack-Hartmann WFS (36 active subapertures, x and y). Slopes are in arcsec and
float32 throughout. At every time step ``t`` the network reads the measured slopes
``s_t`` and outputs a prediction of ``s_{t + latency_frames}``.

Contents
--------
- :class:`LSTMPredictor`: the torch module, for training (every-step outputs).
- :func:`count_parameters`, :func:`flop_table`, :func:`format_lstm_info`: the paper's
  parameter count (761,000) and FLOP table (Table 2), in both bias conventions.

The cell equations, in the gate order torch uses (input, forget, cell, output)::

    i_t = sigmoid(W_ii x_t + W_hi h_{t-1} + b_i)
    f_t = sigmoid(W_if x_t + W_hf h_{t-1} + b_f)
    g_t = tanh   (W_ig x_t + W_hg h_{t-1} + b_g)
    o_t = sigmoid(W_io x_t + W_ho h_{t-1} + b_o)
    c_t = f_t * c_{t-1} + i_t * g_t
    h_t = o_t * tanh(c_t)

References
----------
Liu, Osborn, Dubbeldam, Wilson, Myers (2019), MNRAS, *Wavefront prediction using
artificial neural networks for open-loop adaptive optics*.
Hochreiter & Schmidhuber (1997), Neural Computation 9, 1735.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

__all__ = [
    "FlopRow",
    "LSTMPredictor",
    "count_parameters",
    "dense_flop",
    "flop_table",
    "format_lstm_info",
    "lstm_flop",
]


def _check_hidden(hidden):
    hidden = tuple(int(h) for h in hidden)
    if not hidden or any(h < 1 for h in hidden):
        raise ValueError(f"hidden = {hidden!r} must be one or more positive LSTM sizes")
    return hidden


# --- the network ------------------------------------------------------------------


class LSTMPredictor(nn.Module):
    """Stacked LSTM cells and a final fully connected layer (Liu et al., section 3.2).

    Parameters
    ----------
    hidden : sequence of int
        Output size of each stacked LSTM cell, first to last, e.g. ``(247, 226)`` for
        the paper's Mag-10 network. The paper searched 1 or 2 cells of 100-250 units.
    n_slopes : int
        Slopes per frame, input and output size (72: 36 subapertures, x and y).
    latency_frames : int
        How far ahead the network predicts: 1 predicts ``s_{t+1}`` from ``s_1..s_t``,
        2 predicts ``s_{t+2}`` (the paper's single-step two-frame predictor).
    dropout : float
        Dropout probability applied to the output of each LSTM cell during training
        (0.1, the paper's "10% dropout for each LSTM cell"). The paper cites Gal &
        Ghahramani (2016) without saying which connections it drops; here each LSTM's
        output sequence is dropped element-wise, with no recurrent dropout.
    init_std : float or None
        Standard deviation of the Gaussian initialisation of every weight matrix. The
        default ``None`` uses ``1 / sqrt(fan_in)``: ``fan_in = n_in + hidden`` for the
        LSTM gates (their pre-activation sums over the concatenated ``[x_t, h_{t-1}]``)
        and ``fan_in = hidden[-1]`` for the FC layer. Biases start at zero except the
        forget-gate bias, which starts at 1 (Keras' ``unit_forget_bias``).
    seed : int
        Seed of the initialisation (a private ``torch.Generator``, never the global one).
    residual : bool
        ``False`` (the paper): the FC layer outputs the prediction. ``True``: it outputs
        the change from the last measured slopes, ``s_{t+L} = s_t + FC(h_t)``, so that
        an untrained network is the delayed loop rather than zero correction.
    device : str or torch.device, optional
        Where the parameters live (default CPU). Nothing here assumes CUDA.
    dtype : torch.dtype
        Parameter dtype (float32).

    Notes
    -----
    Bias convention: each LSTM is a ``torch.nn.LSTM``, which holds two biases per gate
    (``bias_ih`` and ``bias_hh``). Only ``bias_ih`` is trained; ``bias_hh`` is frozen at
    zero (``requires_grad=False``), so the network has one bias per gate as in Keras.
    The trainable parameters therefore number ``count_parameters(hidden, "keras")``
    (761,000 for 247/226) and all parameters ``count_parameters(hidden, "torch")``
    (762,892). See :meth:`n_parameters`.

    Scaling: the buffers ``input_scale`` and ``output_scale`` (arcsec, one per slope,
    ones by default; see :meth:`set_scales`) are not trained and not counted as
    parameters. The network reads ``s_t / input_scale`` and its FC output is multiplied
    by ``output_scale``, so that with scales set to the training set's RMS the LSTMs see
    and produce unit-RMS numbers whatever the slopes' units.

    ``forward`` returns a prediction at every time step, so that both the paper's loss
    on the last output and a loss on every step can be used.
    """

    def __init__(self, hidden=(247, 226), n_slopes=72, latency_frames=1, dropout=0.1,
                 init_std=None, seed=0, residual=False, device=None, dtype=torch.float32):
        super().__init__()
        self.hidden = _check_hidden(hidden)
        if int(n_slopes) < 1:
            raise ValueError(f"n_slopes = {n_slopes!r} must be a positive integer")
        if int(latency_frames) < 1:
            raise ValueError(f"latency_frames = {latency_frames!r} must be an integer >= 1")
        if not 0.0 <= float(dropout) < 1.0:
            raise ValueError(f"dropout = {dropout!r} must be in [0, 1)")
        if init_std is not None and not float(init_std) > 0.0:
            raise ValueError(f"init_std = {init_std!r} must be > 0 or None")
        self.n_slopes = int(n_slopes)
        self.latency_frames = int(latency_frames)
        self.dropout = float(dropout)
        self.init_std = None if init_std is None else float(init_std)
        self.seed = int(seed)
        self.residual = bool(residual)
        self.register_buffer("input_scale", torch.ones(self.n_slopes, dtype=dtype))
        self.register_buffer("output_scale", torch.ones(self.n_slopes, dtype=dtype))
        n_in = (self.n_slopes,) + self.hidden[:-1]
        self.lstms = nn.ModuleList(nn.LSTM(i, h, batch_first=True, dtype=dtype)
                                   for i, h in zip(n_in, self.hidden))
        self.fc = nn.Linear(self.hidden[-1], self.n_slopes, dtype=dtype)
        self._initialise()
        if device is not None:
            self.to(device)

    def _initialise(self):
        generator = torch.Generator().manual_seed(self.seed)
        with torch.no_grad():
            for lstm in self.lstms:
                h = lstm.hidden_size
                std = self.init_std or 1.0 / math.sqrt(lstm.input_size + h)
                nn.init.normal_(lstm.weight_ih_l0, 0.0, std, generator=generator)
                nn.init.normal_(lstm.weight_hh_l0, 0.0, std, generator=generator)
                lstm.bias_ih_l0.zero_()
                lstm.bias_ih_l0[h:2 * h] = 1.0
                lstm.bias_hh_l0.zero_()
                lstm.bias_hh_l0.requires_grad_(False)
            std = self.init_std or 1.0 / math.sqrt(self.fc.in_features)
            nn.init.normal_(self.fc.weight, 0.0, std, generator=generator)
            self.fc.bias.zero_()

    def forward(self, x, generator=None, return_features=False):
        """Predict ``s_{t + latency_frames}`` at every time step.

        Parameters
        ----------
        x : torch.Tensor, shape (batch, time, n_slopes)
            Measured slopes in arcsec; the LSTM states start at zero.
        generator : torch.Generator, optional
            Source of the dropout masks in training mode (on the parameters' device);
            ``None`` uses torch's global generator. Ignored in eval mode.
        return_features : bool
            Also return the last LSTM's output (after dropout), the input of the FC
            layer, e.g. for a training-only auxiliary head or a probe.

        Returns
        -------
        torch.Tensor, shape (batch, time, n_slopes)
            ``out[:, t]`` is the prediction of ``s_{t + latency_frames}`` made from
            ``x[:, :t + 1]``, in arcsec.
        torch.Tensor, shape (batch, time, hidden[-1])
            The last LSTM's output, only when ``return_features``.
        """
        if x.dim() != 3 or x.shape[-1] != self.n_slopes:
            raise ValueError(f"x has shape {tuple(x.shape)}; expected (batch, time, {self.n_slopes})")
        features = x / self.input_scale
        for lstm in self.lstms:
            features, _ = lstm(features)
            if self.training and self.dropout > 0.0:
                keep = 1.0 - self.dropout
                mask = torch.empty_like(features).bernoulli_(keep, generator=generator)
                features = features * mask / keep
        out = self.fc(features) * self.output_scale
        if self.residual:
            out = out + x
        return (out, features) if return_features else out

    def set_scales(self, inputs, targets):
        """Set ``input_scale`` and ``output_scale`` to the RMS of training data, per slope.

        Parameters
        ----------
        inputs : torch.Tensor, shape (N, time, n_slopes)
            Training inputs in arcsec.
        targets : torch.Tensor, shape (N, time, n_slopes)
            The per-step targets of ``inputs`` (arcsec); with ``residual`` the output
            scale is the RMS of ``targets - inputs``, the change the FC layer predicts.
        """
        with torch.no_grad():
            x = inputs.reshape(-1, self.n_slopes).double()
            y = targets.reshape(-1, self.n_slopes).double()
            if self.residual:
                y = y - x
            for name, value in (("input_scale", x), ("output_scale", y)):
                rms = torch.sqrt(torch.mean(value**2, dim=0))
                if not bool(torch.all(rms > 0)):
                    raise ValueError(f"{name}: some slopes are zero in every training sample; "
                                     f"cannot scale them to unit RMS")
                getattr(self, name).copy_(rms.to(self.input_scale.dtype))

    def n_parameters(self, convention="keras"):
        """Count this module's parameters.

        Parameters
        ----------
        convention : {"keras", "torch"}
            ``"keras"`` counts the trainable parameters (one bias per gate), ``"torch"``
            every parameter including the frozen ``bias_hh``.
        """
        if convention == "keras":
            return sum(p.numel() for p in self.parameters() if p.requires_grad)
        if convention == "torch":
            return sum(p.numel() for p in self.parameters())
        raise ValueError(f"convention = {convention!r}; allowed: 'keras', 'torch'")

    def architecture(self):
        """The constructor arguments that define the weights' shapes and meaning."""
        return {"hidden": list(self.hidden), "n_slopes": self.n_slopes,
                "latency_frames": self.latency_frames, "dropout": self.dropout,
                "residual": self.residual}


# --- parameter and FLOP counts ----------------------------------------------------


def count_parameters(hidden, n_slopes=72, convention="keras"):
    """Parameters of stacked LSTM cells plus the FC layer, counted without building them.

    Each LSTM of input size ``i`` and output size ``h`` has four gates, each with an
    ``h x i`` input matrix, an ``h x h`` recurrent matrix and a bias: Keras counts
    ``4 * (h * (i + h) + h)``; torch adds a second bias per gate, ``4 * h`` more. The FC
    layer has ``h_last * n_slopes + n_slopes``.

    Parameters
    ----------
    hidden : sequence of int
        LSTM output sizes, e.g. ``(247, 226)``.
    n_slopes : int
        Slopes per frame (72).
    convention : {"keras", "torch"}
        One bias per gate (Keras, the paper's 761,000 for 247/226) or two (torch's
        default, 762,892 for 247/226).

    Returns
    -------
    int
    """
    if convention not in ("keras", "torch"):
        raise ValueError(f"convention = {convention!r}; allowed: 'keras', 'torch'")
    hidden = _check_hidden(hidden)
    n_bias = 2 if convention == "torch" else 1
    total = 0
    for i, h in zip((n_slopes,) + hidden[:-1], hidden):
        total += 4 * (h * (i + h) + n_bias * h)
    return total + hidden[-1] * n_slopes + n_slopes


def lstm_flop(n_in, n_out):
    """FLOP of one LSTM step in the paper's convention: ``8 * n_out * (n_in + n_out)``.

    Four gates, each an ``n_out x (n_in + n_out)`` matrix-vector product, counted as
    2 FLOP (one multiply, one add) per multiply-accumulate. Biases, activations and the
    element-wise products are not counted (they add ``~12 * n_out``, under 1%).
    """
    return 2 * 4 * n_out * (n_in + n_out)


def dense_flop(n_in, n_out):
    """FLOP of the FC layer in the paper's convention: ``2 * n_in * n_out`` (bias not counted)."""
    return 2 * n_in * n_out


@dataclass(frozen=True)
class FlopRow:
    """One row of the paper's Table 2: module, input and output sizes, FLOP per frame."""

    module: str
    n_in: int
    n_out: int
    flop: int


def flop_table(hidden, n_slopes=72):
    """The FLOP per frame of each module, as in the paper's Table 2.

    The convention that reproduces Table 2 exactly is 2 FLOP per multiply-accumulate of
    the weight matrices, nothing else: :func:`lstm_flop` for each LSTM and
    :func:`dense_flop` for the FC layer. For 247/226 and 72 slopes this gives 630,344,
    855,184 and 32,544, total 1,518,072 FLOP per frame, i.e. 2.3e8 FLOP/s at 150 Hz.
    The same convention also gives the paper's Table 3 loads (2.1e8 for 247/203, 0.9e8
    for 162/114) and 0.9e8 for the two-frame network (122/171).

    Parameters
    ----------
    hidden : sequence of int
        LSTM output sizes.
    n_slopes : int
        Slopes per frame (72).

    Returns
    -------
    list of FlopRow
        One row per LSTM ("First LSTM", "Second LSTM", ...), the FC row and a last
        "Total" row (``n_in`` of the input, ``n_out`` of the output).
    """
    hidden = _check_hidden(hidden)
    ordinals = ("First", "Second", "Third", "Fourth")
    rows = []
    for k, (i, h) in enumerate(zip((n_slopes,) + hidden[:-1], hidden)):
        name = f"{ordinals[k]} LSTM" if k < len(ordinals) else f"LSTM {k + 1}"
        rows.append(FlopRow(name, i, h, lstm_flop(i, h)))
    rows.append(FlopRow("FC", hidden[-1], n_slopes, dense_flop(hidden[-1], n_slopes)))
    rows.append(FlopRow("Total", n_slopes, n_slopes, sum(r.flop for r in rows)))
    return rows


def format_lstm_info(hidden, n_slopes=72, frame_rate=150.0):
    """Text of ``python -m aobook lstm-info``: parameter counts and the FLOP table.

    Parameters
    ----------
    hidden : sequence of int
        LSTM output sizes, e.g. ``(247, 226)``.
    n_slopes : int
        Slopes per frame (72).
    frame_rate : float
        Loop frame rate in Hz (150), for the FLOP/s line.

    Returns
    -------
    str
        Numbers with thousands separators, as the paper writes them (630,344).
    """
    hidden = _check_hidden(hidden)
    rows = flop_table(hidden, n_slopes)
    total = rows[-1].flop
    lines = [
        f"LSTM predictor: {' -> '.join(str(n) for n in (n_slopes,) + hidden)} -> FC -> {n_slopes}",
        f"Trainable parameters (Keras, one bias per gate): {count_parameters(hidden, n_slopes, 'keras'):,}",
        f"Parameters (torch, two biases per gate):          {count_parameters(hidden, n_slopes, 'torch'):,}",
        "",
        f"{'Module':<14}{'Input size':>12}{'Output size':>13}{'FLOPs':>13}",
    ]
    for r in rows[:-1]:
        lines.append(f"{r.module:<14}{r.n_in:>12}{r.n_out:>13}{r.flop:>13,}")
    lines.append(f"{'Total':<14}{'':>12}{'':>13}{total:>13,}")
    lines.append(f"FLOPS at {frame_rate:g} Hz: {_short_sci(total * frame_rate)} ({total * frame_rate:,.0f} FLOP/s)")
    lines.append("Convention: 2 FLOP per multiply-accumulate of the weight matrices; "
                 "biases and element-wise operations not counted (paper, Table 2).")
    return "\n".join(lines)


def _short_sci(x):
    """``x`` with two significant figures as the paper writes it, e.g. ``2.3e8``."""
    mantissa, exponent = f"{x:.1e}".split("e")
    return f"{mantissa}e{int(exponent)}"
