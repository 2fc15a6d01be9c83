"""Training regime of Liu et al. (MNRAS, section 3.2.2), checkpointed, and the size search.

The paper's regime (Keras): 10% of the samples held out for validation; batches of 128
reshuffled before every epoch; mean squared error between the last output and the
target; Adam with an initial learning rate of 1e-3; the learning rate divided by 5 when
the validation MSE has not improved for 10 consecutive epochs, down to 1e-5; 40 epochs.
:meth:`TrainingRegime.paper` is that regime and :meth:`TrainingRegime.cpu` a smaller one
for 2 CPU cores; :meth:`TrainingRegime.preset` selects either by name.

:func:`train` checkpoints after every epoch (atomically) and resumes from the
checkpoint, including the optimiser, the schedule, the random generators and the
history, so that an interrupted run ends exactly where an uninterrupted one does.

Slopes are in arcsec, so every MSE here is in arcsec^2.

Threads: on a machine whose cores are shared with other jobs, ``torch.set_num_threads(1)``
trains faster than two threads (measured 630 against 160 samples/s with 2 cores
oversubscribed); two threads win only on idle cores (about 1,170 samples/s).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from aobook.predictors.lstm import LSTMPredictor
from aobook.provenance import atomic_write, mismatches

__all__ = [
    "PlateauSchedule",
    "SearchResult",
    "SearchTrial",
    "TrainingRegime",
    "TrainingResult",
    "random_search",
    "split_indices",
    "train",
]

_CHECKPOINT_FORMAT = "aobook-training-checkpoint"

#: Samples per forward pass when evaluating (no gradients kept).
_EVAL_BATCH = 4096


@dataclass(frozen=True)
class TrainingRegime:
    """How a predictor is trained. The defaults are the paper's regime.

    Parameters
    ----------
    name : str
        Label recorded with the weights.
    epochs : int
        Passes over the training samples (40).
    batch_size : int
        Samples per Adam step (128); the order is reshuffled before every epoch.
    learning_rate : float
        Initial Adam learning rate (1e-3).
    lr_factor : float
        Factor applied to the learning rate on a plateau (0.2, "reduced to its 1/5").
    lr_patience : int
        Epochs without validation improvement before the reduction (10).
    min_learning_rate : float
        Floor of the learning rate (1e-5).
    val_fraction : float
        Fraction of the samples held out for validation (0.1).
    loss_on : {"last", "all"}
        ``"last"``: MSE between the last output and the target (the paper).
        ``"all"``: MSE over the outputs at every time step, each against the slopes
        ``latency_frames`` later; the validation MSE used by the schedule is always the
        last-output MSE, so that regimes are compared on the same figure.
    max_samples : int or None
        Use at most this many samples (train plus validation), drawn at random; ``None``
        uses them all.
    loss_start_frame : int
        With ``loss_on="all"``, the first time step whose output enters the loss (0:
        every step). Later steps are those a loop keeps after the predictor settles.
    normalise : bool
        Scale inputs and outputs to unit RMS (:meth:`LSTMPredictor.set_scales` on the
        training samples) and measure the training loss in those units.
    residual : bool
        Train a network whose output is the change from the last slopes
        (``LSTMPredictor(residual=True)``); :func:`train` refuses a model that differs.
    wind_weight : float
        Weight of the auxiliary wind loss (0: none). A training-only linear head reads
        the wind vector ``(v_x, v_y) / wind_scale`` of each sequence from the last LSTM's
        output; its MSE, times ``wind_weight``, is added to the prediction loss.
    wind_start_frame : int
        First time step of the wind loss (the state needs a few frames to see the wind).
    wind_scale : float
        Wind speed (m/s) that maps to 1 in the head's target.
    relative_loss : bool
        Divide each sequence's squared prediction error by the mean squared change of its
        input slopes from one frame to the next (the error of predicting no change, noise
        included), so that every sequence counts by its error relative to persistence.
        Without it the sequences with the largest errors (faint stars, bad seeing, fast
        winds) dominate a training set that mixes conditions. The validation MSE the
        schedule reads is the plain one either way.
    """

    name: str = "paper"
    epochs: int = 40
    batch_size: int = 128
    learning_rate: float = 1e-3
    lr_factor: float = 0.2
    lr_patience: int = 10
    min_learning_rate: float = 1e-5
    val_fraction: float = 0.1
    loss_on: str = "last"
    max_samples: int | None = None
    loss_start_frame: int = 0
    normalise: bool = False
    residual: bool = False
    wind_weight: float = 0.0
    wind_start_frame: int = 5
    wind_scale: float = 15.0
    relative_loss: bool = False

    def __post_init__(self):
        for key in ("epochs", "batch_size", "lr_patience"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{key} = {value!r} must be a positive integer")
        if not 0.0 < self.learning_rate <= 1.0:
            raise ValueError(f"learning_rate = {self.learning_rate!r} must be in (0, 1]")
        if not 0.0 < self.lr_factor < 1.0:
            raise ValueError(f"lr_factor = {self.lr_factor!r} must be in (0, 1)")
        if not 0.0 < self.min_learning_rate <= self.learning_rate:
            raise ValueError(f"min_learning_rate = {self.min_learning_rate!r} must be in "
                             f"(0, learning_rate = {self.learning_rate}]")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction = {self.val_fraction!r} must be in (0, 1)")
        if self.loss_on not in ("last", "all"):
            raise ValueError(f"loss_on = {self.loss_on!r}; allowed: 'last', 'all'")
        if self.max_samples is not None and (not isinstance(self.max_samples, int) or self.max_samples < 2):
            raise ValueError(f"max_samples = {self.max_samples!r} must be an integer >= 2 or None")
        for key in ("loss_start_frame", "wind_start_frame"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{key} = {value!r} must be an integer >= 0")
        if self.loss_start_frame and self.loss_on != "all":
            raise ValueError(f"loss_start_frame = {self.loss_start_frame} needs loss_on = 'all'")
        if not self.wind_weight >= 0.0:
            raise ValueError(f"wind_weight = {self.wind_weight!r} must be >= 0")
        if not self.wind_scale > 0.0:
            raise ValueError(f"wind_scale = {self.wind_scale!r} must be > 0 (m/s)")

    @classmethod
    def paper(cls):
        """The paper's regime: batch 128, last-output MSE, 40 epochs, patience 10."""
        return cls()

    @classmethod
    def cpu(cls):
        """A regime sized for 2 CPU cores: batch 128, loss on every step, 10 epochs.

        Patience 3, so that the rate can still drop within 10 epochs; all samples. A
        batch of 512 trains no more samples per second than 128 on a CPU and only cuts
        the number of Adam steps; the loss on every step gives 29 targets per sequence
        instead of one. ``python -m aobook compare-regimes`` measures what each choice
        costs against the paper's regime (``data/results/regime-comparison.json``, the
        ``lstm`` chapter), and ``benchmarks/predictor.py`` the training rate on the
        machine at hand.
        """
        return cls(name="cpu", epochs=10, batch_size=128, lr_patience=3, loss_on="all")

    @classmethod
    def wind(cls):
        """aobook's recipe: the CPU regime plus what makes the network learn the wind.

        Inputs and outputs scaled to unit RMS, the output as a change from the last
        slopes, the loss on frames 12-29 and an auxiliary loss on the wind vector of each
        training sequence (weight 0.1, from frame 5), read by a training-only head from
        the second LSTM's output. The network that is shipped and run has no wind input
        and no head: the wind labels of the simulated training set only shape what its
        hidden state carries. The ``training-regime`` chapter measures each lever.
        """
        return cls(name="wind", epochs=10, batch_size=128, lr_patience=3, loss_on="all", loss_start_frame=11,
                   normalise=True, residual=True, wind_weight=0.1, wind_start_frame=5)

    @classmethod
    def preset(cls, name):
        """The regime called ``name``: ``"paper"``, ``"cpu"`` or ``"wind"``."""
        presets = {"paper": cls.paper, "cpu": cls.cpu, "wind": cls.wind}
        if name not in presets:
            raise ValueError(f"regime {name!r} unknown; allowed: {', '.join(presets)}")
        return presets[name]()

    def to_dict(self):
        """All fields as a JSON-serialisable dictionary, without ``relative_loss`` when it is off.

        The regimes defined before that field existed thus keep their records and checkpoints.
        """
        return {key: value for key, value in dataclasses.asdict(self).items()
                if not (key == "relative_loss" and not value)}


class PlateauSchedule:
    """Learning rate divided by a factor after ``patience`` epochs without improvement.

    As Keras' ``ReduceLROnPlateau`` (the paper's schedule): an epoch improves when its
    validation loss is below the best so far; after ``patience`` consecutive epochs
    without improvement the rate becomes ``max(rate * factor, min_learning_rate)`` and
    the count restarts. With the paper's values the rate goes 1e-3, 2e-4, 4e-5, 1e-5.
    (torch's ``ReduceLROnPlateau`` waits one epoch longer for the same ``patience``.)

    Parameters
    ----------
    learning_rate : float
        Initial rate.
    factor : float
        Multiplier on a plateau (0.2).
    patience : int
        Epochs without improvement before a reduction (10).
    min_learning_rate : float
        Floor (1e-5).
    """

    def __init__(self, learning_rate, factor=0.2, patience=10, min_learning_rate=1e-5):
        self.learning_rate = float(learning_rate)
        self.factor = float(factor)
        self.patience = int(patience)
        self.min_learning_rate = float(min_learning_rate)
        self.best = float("inf")
        self.n_bad_epochs = 0

    def step(self, val_loss):
        """Record an epoch's validation loss and return the rate for the next epoch."""
        if val_loss < self.best:
            self.best = float(val_loss)
            self.n_bad_epochs = 0
        else:
            self.n_bad_epochs += 1
            if self.n_bad_epochs >= self.patience and self.learning_rate > self.min_learning_rate:
                self.learning_rate = max(self.learning_rate * self.factor, self.min_learning_rate)
                self.n_bad_epochs = 0
        return self.learning_rate

    def state_dict(self):
        """The schedule's state, for a checkpoint."""
        return {"learning_rate": self.learning_rate, "best": self.best, "n_bad_epochs": self.n_bad_epochs}

    def load_state_dict(self, state):
        """Restore a state from :meth:`state_dict`."""
        self.learning_rate = float(state["learning_rate"])
        self.best = float(state["best"])
        self.n_bad_epochs = int(state["n_bad_epochs"])


@dataclass
class TrainingResult:
    """What :func:`train` returns.

    Attributes
    ----------
    history : list of dict
        One record per epoch: ``epoch`` (1-based), ``learning_rate`` used, ``train_loss``
        (mean of the regime's loss over the epoch's batches, dropout on), ``val_mse``
        (last output, eval mode), ``val_mse_all`` (every step, when targets allow) and
        ``wall_time_s`` (cumulative).
    train_mse, val_mse : float
        Final last-output MSE in eval mode (arcsec^2), on a random training subset the
        size of the validation set and on the validation set.
    wall_time_s : float
        Training time summed over all runs of an interrupted training.
    regime : TrainingRegime
    seed : int
    n_train, n_val : int
        Samples used for training and validation.
    wind_head : torch.nn.Linear or None
        The training-only head of the auxiliary wind loss (``None`` without it): last
        LSTM output to ``(v_x, v_y) / regime.wind_scale``. Not part of the predictor.
    """

    history: list
    train_mse: float
    val_mse: float
    wall_time_s: float
    regime: TrainingRegime
    seed: int
    n_train: int
    n_val: int
    wind_head: nn.Module | None = None

    def metadata(self):
        """The training facts :func:`aobook.predictors.save_predictor` records."""
        return {"regime": self.regime.to_dict(), "seed": self.seed, "train_mse": self.train_mse,
                "val_mse": self.val_mse, "wall_time_s": self.wall_time_s, "n_train": self.n_train,
                "n_val": self.n_val, "epochs_run": len(self.history), "history": self.history}


def split_indices(n_samples, val_fraction=0.1, seed=0, groups=None, max_samples=None):
    """Random train/validation split, keeping samples of one group on the same side.

    Parameters
    ----------
    n_samples : int
        Number of samples.
    val_fraction : float
        Fraction held out for validation (0.1).
    seed : int
        Seed of the split.
    groups : array of int, shape (n_samples,), optional
        Samples sharing a group id go to the same side, e.g. a sequence and its
        time-reversed copy, which see the same turbulence. Default: every sample alone.
    max_samples : int, optional
        Keep whole groups, in random order, up to this many samples in total.

    Returns
    -------
    train, val : numpy.ndarray of int
        Sample indices, sorted.
    """
    groups = np.arange(n_samples) if groups is None else np.asarray(groups)
    if groups.shape != (n_samples,):
        raise ValueError(f"groups has shape {groups.shape}; expected ({n_samples},)")
    rng = np.random.default_rng([seed, 1])
    unique, inverse, counts = np.unique(groups, return_inverse=True, return_counts=True)
    order = rng.permutation(len(unique))
    cumulative = np.cumsum(counts[order])
    if max_samples is not None:
        order = order[: max(1, np.searchsorted(cumulative, max_samples, side="right"))]
        cumulative = cumulative[: len(order)]
    n_val_target = val_fraction * cumulative[-1]
    n_val_groups = max(1, int(np.searchsorted(cumulative, n_val_target, side="left")) + 1)
    if n_val_groups >= len(order):
        raise ValueError(f"cannot split {n_samples} samples in {len(unique)} groups into "
                         f"training and validation with val_fraction = {val_fraction}")
    side = np.full(len(unique), -1)
    side[order[:n_val_groups]] = 1
    side[order[n_val_groups:]] = 0
    sample_side = side[inverse]
    return np.flatnonzero(sample_side == 0), np.flatnonzero(sample_side == 1)


def _step_targets(x, y, latency_frames):
    """Targets of every time step, ``(batch, time, n)``, from inputs and last targets.

    With inputs ``s_1..s_T`` and the target ``s_{T+L}``, the output at step t predicts
    ``s_{t+L}``; for ``L = 1`` these are ``s_2..s_T`` followed by the target. For
    ``L > 1`` the frames between ``s_T`` and ``s_{T+L}`` are missing, so full per-step
    targets must be given.
    """
    if y.dim() == 3:
        return y
    if latency_frames != 1:
        raise ValueError(f"loss_on='all' with latency_frames = {latency_frames} needs targets of "
                         f"shape (N, time, n_slopes): frames between the inputs and the target are missing")
    return torch.cat([x[:, 1:], y[:, None]], dim=1)


def _last_targets(y):
    return y[:, -1] if y.dim() == 3 else y


def _as_tensor(array):
    """A float32 CPU tensor sharing ``array``'s memory; read-only arrays (memmaps) are copied."""
    array = np.asarray(array, dtype=np.float32)
    return torch.as_tensor(array if array.flags.writeable else array.copy())


def _fingerprint(inputs, targets):
    """Shapes and a cheap checksum of the data, so that a resume on other data is refused."""
    stride = max(1, inputs.shape[0] // 997)
    return {"inputs_shape": list(inputs.shape), "targets_shape": list(targets.shape),
            "checksum": float(inputs[::stride].double().sum() + targets[::stride].double().sum())}


def _evaluate(model, inputs, targets, index, device, per_step):
    """Last-output MSE (and every-step MSE when ``per_step``) of ``model`` on ``index``."""
    model.eval()
    sum_last = sum_all = 0.0
    with torch.no_grad():
        for start in range(0, len(index), _EVAL_BATCH):
            idx = index[start:start + _EVAL_BATCH]
            x, y = inputs[idx].to(device), targets[idx].to(device)
            out = model(x)
            sum_last += torch.sum((out[:, -1] - _last_targets(y)) ** 2).item()
            if per_step:
                sum_all += torch.sum((out - _step_targets(x, y, model.latency_frames)) ** 2).item()
    n = len(index) * model.n_slopes
    return sum_last / n, (sum_all / (n * inputs.shape[1]) if per_step else None)


def _wind_rms(model, head, inputs, winds, index, device, start_frame):
    """RMS error per component of the wind head on ``index``, in units of the wind scale."""
    model.eval()
    total = 0.0
    with torch.no_grad():
        for start in range(0, len(index), _EVAL_BATCH):
            idx = index[start:start + _EVAL_BATCH]
            _, features = model(inputs[idx].to(device), return_features=True)
            total += torch.sum((head(features[:, start_frame:]) - _frames_from(winds[idx], start_frame).to(device))
                               ** 2).item()
    return math.sqrt(total / (len(index) * (inputs.shape[1] - start_frame) * 2))


def _load_checkpoint(path, expected):
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        raise ValueError(f"{path}: checkpoint is truncated or corrupt ({type(exc).__name__}); "
                         f"delete it to restart the training") from None
    if not isinstance(state, dict) or state.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an aobook training checkpoint")
    problems = []
    for key, wanted in expected.items():
        problems += mismatches(key, state[key], wanted)
    if problems:
        raise ValueError(f"{path}: checkpoint is from another training; " + "; ".join(problems))
    return state


def _check_training_data(model, inputs, targets, regime):
    """Refuse inputs, targets or a regime that this model cannot train on, naming the mismatch."""
    if inputs.dim() != 3 or inputs.shape[-1] != model.n_slopes:
        raise ValueError(f"inputs have shape {tuple(inputs.shape)}; expected (N, time, {model.n_slopes})")
    if targets.shape not in (inputs.shape, inputs.shape[:1] + inputs.shape[2:]):
        raise ValueError(f"targets have shape {tuple(targets.shape)}; expected ({inputs.shape[0]}, "
                         f"{model.n_slopes}) or {tuple(inputs.shape)}")
    if regime.loss_on == "all":
        _step_targets(inputs[:1], targets[:1], model.latency_frames)  # fail early if impossible
        if regime.loss_start_frame >= inputs.shape[1]:
            raise ValueError(f"loss_start_frame = {regime.loss_start_frame} must be below the "
                             f"{inputs.shape[1]} input frames, or the loss is empty")
    if model.residual != regime.residual:
        raise ValueError(f"regime {regime.name!r} has residual = {regime.residual} but the model has "
                         f"residual = {model.residual}; build LSTMPredictor(residual={regime.residual})")


def _wind_head(model, regime, winds, inputs, seed, device):
    """The auxiliary head and the scaled winds it is trained on, or ``(None, None)`` without a wind loss."""
    if regime.wind_weight <= 0.0:
        return None, None
    if winds is None:
        raise ValueError(f"regime {regime.name!r} has wind_weight = {regime.wind_weight}: pass winds, "
                         f"the (N, 2) wind vector of each training sequence in m/s")
    winds = _as_tensor(winds) / regime.wind_scale
    n, n_time = inputs.shape[:2]
    if winds.dim() == 2 and tuple(winds.shape) == (n, 2):
        winds = winds[:, None]                              # one wind for every frame of a sequence
    elif winds.dim() == 3 and winds.shape[0] == n and winds.shape[1] >= n_time and winds.shape[2] == 2:
        winds = winds[:, :n_time]                           # the wind of each input frame
    else:
        raise ValueError(f"winds have shape {tuple(winds.shape)}; expected ({n}, 2), or ({n}, T, 2) with "
                         f"T >= the {n_time} input frames")
    if regime.wind_start_frame >= inputs.shape[1]:
        raise ValueError(f"wind_start_frame = {regime.wind_start_frame} must be below the "
                         f"{inputs.shape[1]} input frames, or the wind loss is empty")
    head = nn.Linear(model.hidden[-1], 2).to(device)
    with torch.no_grad():
        head.weight.normal_(0.0, 1.0 / math.sqrt(model.hidden[-1]),
                            generator=torch.Generator().manual_seed(seed + 3))
        head.bias.zero_()
    return head, winds


def _frames_from(winds, start_frame):
    """The wind labels ``(batch, time, 2)`` from ``start_frame`` on; one label per sequence broadcasts."""
    return winds if winds.shape[1] == 1 else winds[:, start_frame:]


def _batch_loss(model, head, regime, x, y, winds, dropout_rng):
    """The training loss of one batch: the slopes' MSE (in output-scale units) plus the wind loss."""
    out, features = model(x, generator=dropout_rng, return_features=True)
    if regime.loss_on == "all":
        error = (out - _step_targets(x, y, model.latency_frames))[:, regime.loss_start_frame:]
    else:
        error = out[:, -1] - _last_targets(y)
    if regime.normalise:
        error = error / model.output_scale
    if regime.relative_loss:
        change = x[:, 1:] - x[:, :-1]                     # the error of predicting no change
        if regime.normalise:
            change = change / model.output_scale
        persistence = torch.mean(change**2, dim=(1, 2))   # per sequence, in the error's units
        loss = torch.mean(torch.mean(error**2, dim=tuple(range(1, error.dim()))) / persistence)
    else:
        loss = torch.mean(error**2)
    if head is not None:
        wind_error = head(features[:, regime.wind_start_frame:]) - _frames_from(winds, regime.wind_start_frame)
        loss = loss + regime.wind_weight * torch.mean(wind_error**2)
    return loss


class _Run:
    """Everything an epoch changes, saved to and restored from a checkpoint together."""

    def __init__(self, model, head, optimiser, schedule, seed, device, identity):
        self.model, self.head, self.optimiser, self.schedule = model, head, optimiser, schedule
        self.shuffle_rng = torch.Generator().manual_seed(seed)
        self.dropout_rng = torch.Generator(device=device).manual_seed(seed + 1)
        self.identity = identity                  # what a checkpoint must match to be resumed
        self.history, self.wall_before, self.start_epoch = [], 0.0, 0

    def restore(self, path):
        """Continue from the checkpoint at ``path`` (refused when it is from another training)."""
        state = _load_checkpoint(path, self.identity)
        self.model.load_state_dict(state["model"])
        if self.head is not None:
            self.head.load_state_dict(state["wind_head"])
        self.optimiser.load_state_dict(state["optimiser"])
        self.schedule.load_state_dict(state["schedule"])
        self.shuffle_rng.set_state(state["shuffle_rng"])
        self.dropout_rng.set_state(state["dropout_rng"])
        self.history, self.wall_before, self.start_epoch = list(state["history"]), state["wall_time_s"], state["epoch"]

    def save(self, path, epoch, wall_time_s):
        """Write the checkpoint after ``epoch`` epochs, atomically."""
        state = {"format": _CHECKPOINT_FORMAT, "epoch": epoch, **self.identity,
                 "model": self.model.state_dict(), "optimiser": self.optimiser.state_dict(),
                 "wind_head": None if self.head is None else self.head.state_dict(),
                 "schedule": self.schedule.state_dict(), "shuffle_rng": self.shuffle_rng.get_state(),
                 "dropout_rng": self.dropout_rng.get_state(), "history": self.history,
                 "wall_time_s": wall_time_s}
        atomic_write(path, lambda tmp: torch.save(state, tmp))


def train(model, inputs, targets, regime=None, seed=0, groups=None, checkpoint=None, device=None,
          progress=True, callback=None, winds=None):
    """Train ``model`` in place with a regime, checkpointing and resuming every epoch.

    Parameters
    ----------
    model : LSTMPredictor
        The network; trained in place and left in eval mode.
    inputs : array, shape (N, T_in, n_slopes)
        Input sequences in arcsec, e.g. ``s_1..s_29`` (float32; a read-only array such
        as a memory map is copied into memory once).
    targets : array, shape (N, n_slopes) or (N, T_in, n_slopes)
        ``s_{T_in + latency}`` per sequence (the paper), or the target of every time
        step (``targets[:, t]`` is the slopes ``latency_frames`` after ``inputs[:, t]``).
        With ``(N, n_slopes)`` targets and ``loss_on="all"``, a one-frame model takes
        its per-step targets from the inputs.
    regime : TrainingRegime, optional
        Default :meth:`TrainingRegime.paper`.
    seed : int
        Seeds the split, the shuffling and the dropout masks (private generators).
    groups : array of int, shape (N,), optional
        Group ids kept on one side of the split (see :func:`split_indices`).
    checkpoint : str or Path, optional
        Checkpoint file, rewritten atomically after every epoch. If it exists, training
        resumes from it; a checkpoint of another model, regime, seed or data set raises
        ``ValueError`` naming the difference (``epochs`` may differ, to extend a run).
    device : str or torch.device, optional
        Where to train (default: the model's device). Data stay on the CPU and go to the
        device one batch at a time.
    progress : bool
        Show a tqdm bar over epochs (training and validation MSE) and one over batches.
    callback : callable, optional
        Called as ``callback(record)`` with each epoch's history record, after the
        checkpoint is written.
    winds : array, shape (N, 2) or (N, T, 2), optional
        Wind vector ``(v_x, v_y)`` of each sequence in m/s, or of each of its frames
        (``T`` at least the input frames; a wind that changes within the sequences).
        Time-reversed copies carry the opposite wind (:func:`aobook.datasets.training_winds`).
        Needed when ``regime.wind_weight > 0``; the result then also holds the trained
        wind head.

    Returns
    -------
    TrainingResult
    """

    regime = regime or TrainingRegime.paper()
    device = torch.device(device) if device is not None else next(model.parameters()).device
    model.to(device)
    inputs, targets = _as_tensor(inputs), _as_tensor(targets)
    _check_training_data(model, inputs, targets, regime)
    head, winds = _wind_head(model, regime, winds, inputs, seed, device)
    has_step_targets = targets.dim() == 3 or model.latency_frames == 1
    train_idx, val_idx = split_indices(inputs.shape[0], regime.val_fraction, seed, groups, regime.max_samples)
    train_idx, val_idx = torch.as_tensor(train_idx), torch.as_tensor(val_idx)
    if regime.normalise:
        sample = train_idx[torch.randperm(len(train_idx), generator=torch.Generator().manual_seed(seed + 4))[:4096]]
        x = inputs[sample]
        model.set_scales(x.to(device), _step_targets(x, targets[sample], model.latency_frames).to(device))
    trainable = [p for p in model.parameters() if p.requires_grad]
    if head is not None:
        trainable += list(head.parameters())
    optimiser = torch.optim.Adam(trainable, lr=regime.learning_rate, eps=1e-7)  # Keras' epsilon
    schedule = PlateauSchedule(regime.learning_rate, regime.lr_factor, regime.lr_patience,
                               regime.min_learning_rate)
    run = _Run(model, head, optimiser, schedule, seed, device,
               identity={"architecture": model.architecture(), "seed": seed,
                         "regime": {k: v for k, v in regime.to_dict().items() if k != "epochs"},
                         "data": _fingerprint(inputs, targets)})
    if checkpoint is not None and Path(checkpoint).exists():
        run.restore(checkpoint)

    t0 = time.perf_counter()
    epochs = tqdm(range(run.start_epoch, regime.epochs), initial=run.start_epoch, total=regime.epochs,
                  desc=f"training ({regime.name})", unit="epoch", disable=not progress)
    for epoch in epochs:
        model.train()
        for group in optimiser.param_groups:
            group["lr"] = schedule.learning_rate
        order = train_idx[torch.randperm(len(train_idx), generator=run.shuffle_rng)]
        loss_sum = 0.0
        batches = tqdm(range(0, len(order), regime.batch_size), desc=f"epoch {epoch + 1}", unit="batch",
                       leave=False, disable=not progress)
        for start in batches:
            idx = order[start:start + regime.batch_size]
            loss = _batch_loss(model, head, regime, inputs[idx].to(device), targets[idx].to(device),
                               None if head is None else winds[idx].to(device), run.dropout_rng)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            loss_sum += loss.item() * len(idx)
            batches.set_postfix(loss=f"{loss.item():.3e}", refresh=False)
        val_mse, val_mse_all = _evaluate(model, inputs, targets, val_idx, device, has_step_targets)
        record = {"epoch": epoch + 1, "learning_rate": schedule.learning_rate,
                  "train_loss": loss_sum / len(order), "val_mse": val_mse, "val_mse_all": val_mse_all,
                  "wall_time_s": run.wall_before + time.perf_counter() - t0}
        if head is not None:
            record["val_wind_rms_m_s"] = _wind_rms(model, head, inputs, winds, val_idx, device,
                                                   regime.wind_start_frame) * regime.wind_scale
        run.history.append(record)
        schedule.step(val_mse)
        if checkpoint is not None:
            run.save(checkpoint, epoch + 1, record["wall_time_s"])
        epochs.set_postfix(train=f"{record['train_loss']:.3e}", val=f"{val_mse:.3e}",
                           lr=f"{record['learning_rate']:.0e}")
        if callback is not None:
            callback(record)
    return _finish(run, regime, inputs, targets, train_idx, val_idx, device, seed, t0)


def _finish(run, regime, inputs, targets, train_idx, val_idx, device, seed, t0):
    """Final train and validation MSE of the trained model (eval mode), as a :class:`TrainingResult`.

    The train MSE is taken on a random subset of the training samples as large as the
    validation set; the wall time counts from ``t0`` (this process's start of training).
    """
    model, head = run.model, run.head
    rng = np.random.default_rng([seed, 2])
    subset = torch.as_tensor(np.sort(rng.choice(len(train_idx), min(len(train_idx), len(val_idx)), replace=False)))
    train_mse, _ = _evaluate(model, inputs, targets, train_idx[subset], device, False)
    val_mse, _ = _evaluate(model, inputs, targets, val_idx, device, False)
    wall = (run.history[-1]["wall_time_s"] if run.start_epoch == regime.epochs
            else run.wall_before + time.perf_counter() - t0)
    model.eval()
    if head is not None:
        head.eval()
    return TrainingResult(history=run.history, train_mse=train_mse, val_mse=val_mse, wall_time_s=wall,
                          regime=regime, seed=seed, n_train=len(train_idx), n_val=len(val_idx),
                          wind_head=head)


@dataclass(frozen=True)
class SearchTrial:
    """One trial of :func:`random_search`: LSTM sizes and final MSEs (arcsec^2)."""

    hidden: tuple
    val_mse: float
    train_mse: float
    wall_time_s: float


@dataclass
class SearchResult:
    """What :func:`random_search` returns: every trial, the best and its trained model."""

    trials: list
    best: SearchTrial
    best_model: LSTMPredictor


def random_search(inputs, targets, n_trials, regime=None, seed=0, n_cells=(1, 2), units=(100, 250),
                  latency_frames=1, groups=None, checkpoint_dir=None, device=None, progress=True):
    """The paper's hyperparameter search: random LSTM depths and sizes, lowest val MSE wins.

    Each trial draws the number of stacked LSTM cells from ``n_cells`` and each cell's
    size uniformly from the integers in ``units`` (inclusive), builds a fresh
    :class:`LSTMPredictor`, trains it with ``regime`` and records the final validation
    MSE. Every trial uses the same train/validation split (the same ``seed``), so the
    trials are compared on the same validation samples. The paper searched 1 or 2 cells
    of 100-250 units with its full regime; at reduced scale, pass fewer samples
    (``regime.max_samples``), fewer epochs and/or smaller ``units``, and state them.

    Parameters
    ----------
    inputs, targets : array
        As for :func:`train`.
    n_trials : int
        Number of random architectures.
    regime : TrainingRegime, optional
        Default :meth:`TrainingRegime.paper`.
    seed : int
        Seeds the draws, each model's initialisation and the training.
    n_cells : sequence of int
        Allowed numbers of stacked LSTM cells (1 or 2).
    units : (int, int)
        Inclusive range of each cell's size (100, 250).
    latency_frames : int
        Prediction horizon of the models.
    groups : array, optional
        Passed to :func:`train`.
    checkpoint_dir : str or Path, optional
        Folder of per-trial checkpoints (``trial00.pt``, ...), so that an interrupted
        search resumes; finished trials are not retrained.
    device : str or torch.device, optional
        Training device.
    progress : bool
        Show progress bars.

    Returns
    -------
    SearchResult
    """
    if int(n_trials) < 1:
        raise ValueError(f"n_trials = {n_trials!r} must be a positive integer")
    lo, hi = (int(u) for u in units)
    if not 1 <= lo <= hi:
        raise ValueError(f"units = {units!r} must be (low, high) with 1 <= low <= high")
    rng = np.random.default_rng([seed, 3])
    trials, best, best_model = [], None, None
    for k in range(int(n_trials)):
        depth = int(rng.choice(np.asarray(n_cells)))
        hidden = tuple(int(h) for h in rng.integers(lo, hi, size=depth, endpoint=True))
        model = LSTMPredictor(hidden, n_slopes=inputs.shape[-1], latency_frames=latency_frames,
                              seed=int(rng.integers(2**31)), device=device)
        ckpt = None if checkpoint_dir is None else Path(checkpoint_dir) / f"trial{k:02d}.pt"
        result = train(model, inputs, targets, regime, seed=seed, groups=groups, checkpoint=ckpt,
                       device=device, progress=progress)
        trial = SearchTrial(hidden, result.val_mse, result.train_mse, result.wall_time_s)
        trials.append(trial)
        if best is None or trial.val_mse < best.val_mse:
            best, best_model = trial, model
    return SearchResult(trials=trials, best=best, best_model=best_model)
