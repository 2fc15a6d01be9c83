"""Training sets of open-loop slope sequences, with time-reversal augmentation and caching.

The paper's training set (Liu et al., section 3.2.1): N sequences of 30 frames of noisy
open-loop slopes from one frozen-flow layer, wind speed uniform in 10-15 m/s and
direction uniform in 0-360 deg, constant within a sequence, at guide-star magnitude 10;
then every sequence reversed in time (the same turbulence blown the other way), giving
inputs (2N, 29, 72) and targets (2N, 72) for one-frame prediction, or inputs s1..s28 and
target s30 for two-frame prediction.

A wider set for a network that meets more than the paper's conditions draws, chunk by
chunk of sequences, the Fried parameter, the guide-star magnitude and the boiling rate
from ranges (``TrainingSetSpec.r0_range``, ``magnitude_range``, ``boiling_range``), and
can hold several layers with their own winds and winds that change speed within a
sequence (``layers_range``, ``one_direction_share``, ``speed_change_share``).

Generation streams in chunks through :func:`aobook.loop.simulate_chunk`, the same code
path as the evaluation loops, and caches each chunk atomically in a folder outside git
(``$AOBOOK_CACHE`` or ``~/.cache/aobook``) keyed by a hash of the full configuration and
seed. An interrupted run leaves only whole chunks and resumes where it stopped.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from filelock import FileLock
from tqdm import tqdm

from aobook.atmosphere import LayerProfile, single_layer
from aobook.config import check_range, config_hash
from aobook.loop import simulate_chunk
from aobook.provenance import atomic_write, write_json
from aobook.wfs import ShackHartmann

__all__ = [
    "SIMULATOR_VERSION",
    "TrainingSetSpec",
    "cache_dir",
    "generate_slopes",
    "time_reversed",
    "training_arrays",
    "training_conditions",
    "training_winds",
]

#: Bumped whenever a change to the simulator changes the slopes a seed gives, so that
#: old caches are not reused. 2: per-screen torch generators drawing the half spectrum,
#: and the CPU detector's fused Poisson sampler.
SIMULATOR_VERSION = 2


@dataclass(frozen=True)
class TrainingSetSpec:
    """What a training set holds (the paper's values by default).

    Parameters
    ----------
    n_sequences : int
        Sequences before augmentation (100,000 in the paper).
    n_frames : int
        Frames per sequence (30).
    wind_speed_range : tuple of float
        Uniform wind-speed range in m/s (10, 15).
    wind_direction_range : tuple of float
        Uniform wind-direction range in deg (0, 360).
    r0, L0 : float
        Fried parameter (m at 500 nm) and outer scale (m) (0.16, 25).
    seed : int
        Seed of the whole set.
    chunk_sequences : int
        Sequences per cached chunk (part of what the seed reproduces).
    r0_range : tuple of float, optional
        Draw each chunk's Fried parameter uniformly in this range (m) instead of ``r0``.
    magnitude_range : tuple of float, optional
        Draw each chunk's guide-star magnitude uniformly in this range instead of the
        configuration's.
    boiling_range : tuple of float, optional
        Draw each chunk's boiling rate (per frame, in (0, 1]; 1 is frozen flow) uniformly
        in this range (:class:`aobook.atmosphere.LayerProfile`); None: frozen flow.
    vibrations : tuple of aobook.long_runs.Vibration
        The telescope's tip-tilt lines in every sequence, each with its own phase and
        frequency wander (:func:`aobook.loop.simulate_chunk`); none by default.
    layers_range : tuple of int, optional
        Draw each chunk's number of frozen-flow (or boiling) layers uniformly among these
        integers (low, high), their Cn2 fractions from a flat Dirichlet distribution, and
        every layer's wind speed and direction per sequence from the ranges; the first
        layer keeps the sequence's own draw. None: one layer.
    one_direction_share : float
        Fraction of the chunks with more than one layer whose layers all move along the
        first layer's direction, at their own speeds (0).
    speed_change_share : float
        Fraction of the chunks whose sequences change every layer's wind speed once, at a
        frame drawn per sequence, to a new speed drawn from ``wind_speed_range`` (0).
    """

    n_sequences: int = 100_000
    n_frames: int = 30
    wind_speed_range: tuple = (10.0, 15.0)
    wind_direction_range: tuple = (0.0, 360.0)
    r0: float = 0.16
    L0: float = 25.0
    seed: int = 0
    chunk_sequences: int = 32
    r0_range: tuple | None = None
    magnitude_range: tuple | None = None
    boiling_range: tuple | None = None
    vibrations: tuple = ()
    layers_range: tuple | None = None
    one_direction_share: float = 0.0
    speed_change_share: float = 0.0

    def __post_init__(self):
        for name in ("n_sequences", "n_frames", "chunk_sequences"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} = {value!r} must be an integer >= 1")
        if self.n_frames < 3:
            raise ValueError(f"n_frames = {self.n_frames} must be >= 3 (inputs and a target)")
        lo, hi = self.wind_speed_range
        check_range("wind_speed_range[0]", lo, 0.0, 1e3, unit="m/s")
        check_range("wind_speed_range[1]", hi, lo, 1e3, unit="m/s")
        lo, hi = self.wind_direction_range
        check_range("wind_direction_range[0]", lo, -1e6, 1e6, unit="deg")
        check_range("wind_direction_range[1]", hi, lo, 1e6, unit="deg")
        check_range("r0", self.r0, 0.0, 100.0, low_inclusive=False, unit="m")
        check_range("L0", self.L0, 0.0, 1e6, low_inclusive=False, unit="m")
        for name, low, high, unit in (("r0_range", 0.0, 100.0, "m"), ("magnitude_range", -10.0, 30.0, ""),
                                      ("boiling_range", 0.0, 1.0, "")):
            value = getattr(self, name)
            if value is None:
                continue
            if len(value) != 2:
                raise ValueError(f"{name} = {value!r} must be a pair (low, high)")
            lo, hi = (float(v) for v in value)
            check_range(f"{name}[0]", lo, low, high, low_inclusive=name == "magnitude_range", unit=unit)
            check_range(f"{name}[1]", hi, lo, high, unit=unit)
            object.__setattr__(self, name, (lo, hi))
        if self.layers_range is not None:
            if len(self.layers_range) != 2 or any(isinstance(v, bool) or int(v) != v for v in self.layers_range):
                raise ValueError(f"layers_range = {self.layers_range!r} must be a pair of integers (low, high)")
            lo, hi = (int(v) for v in self.layers_range)
            check_range("layers_range[0]", lo, 1, 100)
            check_range("layers_range[1]", hi, lo, 100)
            object.__setattr__(self, "layers_range", (lo, hi))
        for name in ("one_direction_share", "speed_change_share"):
            check_range(name, getattr(self, name), 0.0, 1.0)
        if self.one_direction_share and self.layers_range is None:
            raise ValueError(f"one_direction_share = {self.one_direction_share} needs layers_range (several layers)")

    @property
    def varies_flow(self):
        """Whether the set has several layers or changing winds (per-frame wind labels)."""
        return self.layers_range is not None or self.speed_change_share > 0.0

    @classmethod
    def from_dict(cls, record):
        """The spec that a record of :meth:`to_dict` describes, also after a JSON round trip.

        Lists become tuples and vibration records :class:`~aobook.long_runs.Vibration`
        objects, so that ``TrainingSetSpec.from_dict(json.loads(json.dumps(spec.to_dict())))``
        equals ``spec``; the fields a record lacks take their defaults.

        Parameters
        ----------
        record : dict
            Field names and values, e.g. a network's ``metadata["config"]["training_set"]``.
        """
        from aobook.long_runs import Vibration

        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in record.items()}
        if "vibrations" in fields:
            fields["vibrations"] = tuple(v if isinstance(v, Vibration) else Vibration(**v)
                                         for v in fields["vibrations"])
        return cls(**fields)

    def to_dict(self):
        """The fields as a dictionary, without those left at their defaults that older sets lacked.

        The ranges at None, an empty ``vibrations`` and zero shares are left out, so that the
        sets defined before these fields existed keep their cache keys and records.
        """
        return {key: value for key, value in asdict(self).items()
                if not (key in ("r0_range", "magnitude_range", "boiling_range", "layers_range") and value is None)
                and not (key in ("vibrations", "one_direction_share", "speed_change_share") and not value)}


def cache_dir():
    """Folder of the slope caches: ``$AOBOOK_CACHE`` or ``~/.cache/aobook``."""
    return Path(os.environ.get("AOBOOK_CACHE", Path.home() / ".cache" / "aobook"))


def _load_chunk(path, shape):
    """A cached chunk, or None when it is missing or not whole."""
    try:
        chunk = np.load(path)
    except (OSError, ValueError, EOFError):
        return None
    return chunk if chunk.shape == shape and chunk.dtype == np.float32 else None


def _draw_winds(spec):
    """Wind speed (m/s) and direction (deg) of every sequence of a set, from its seed."""
    n_chunks = -(-spec.n_sequences // spec.chunk_sequences)
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed).spawn(n_chunks + 1)[-1])
    speeds = rng.uniform(*spec.wind_speed_range, spec.n_sequences)
    directions = rng.uniform(*spec.wind_direction_range, spec.n_sequences)
    return speeds, directions


def _draw_conditions(spec):
    """Each chunk's r0 (m), magnitude (None: the configuration's) and boiling rate (None: frozen)."""
    n_chunks = -(-spec.n_sequences // spec.chunk_sequences)
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed).spawn(n_chunks + 2)[-1])

    def draw(bounds, default):
        return [default] * n_chunks if bounds is None else rng.uniform(*bounds, n_chunks).tolist()

    return list(zip(draw(spec.r0_range, spec.r0), draw(spec.magnitude_range, None),
                    draw(spec.boiling_range, None)))


def _draw_flows(spec):
    """Each chunk's layers and every sequence's per-frame winds, one list entry per chunk.

    Each entry is ``(fractions, speeds, directions)``: the Cn2 fractions ``(n_layers,)`` and
    the wind speed (m/s) and direction (deg) ``(n_chunk, n_frames, n_layers)``, the value at
    frame t moving the layers from t to t+1. The first layer's wind is the sequence's draw
    of :func:`_draw_winds` (so a one-layer set without speed changes is the set it was);
    everything else comes from a stream of its own.
    """
    speeds, directions = _draw_winds(spec)
    n_chunks = -(-spec.n_sequences // spec.chunk_sequences)
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed).spawn(n_chunks + 3)[-1])
    low, high = spec.layers_range or (1, 1)
    flows = []
    for c in range(n_chunks):
        lo, hi = c * spec.chunk_sequences, min((c + 1) * spec.chunk_sequences, spec.n_sequences)
        n, n_layers = hi - lo, int(rng.integers(low, high + 1))
        fractions = rng.dirichlet(np.ones(n_layers)) if n_layers > 1 else np.ones(1)
        one_direction = rng.uniform() < spec.one_direction_share if n_layers > 1 else False
        changes = rng.uniform() < spec.speed_change_share
        v = np.concatenate([speeds[lo:hi, None], rng.uniform(*spec.wind_speed_range, (n, n_layers - 1))], axis=1)
        d = np.concatenate([directions[lo:hi, None], rng.uniform(*spec.wind_direction_range, (n, n_layers - 1))],
                           axis=1)
        if one_direction:
            d[:] = d[:, :1]
        v = np.repeat(v[:, None], spec.n_frames, axis=1)
        if changes:
            frame = rng.integers(1, spec.n_frames, n)
            after = np.arange(spec.n_frames)[None, :, None] >= frame[:, None, None]
            v = np.where(after, rng.uniform(*spec.wind_speed_range, (n, 1, n_layers)), v)
        flows.append((fractions, v, np.repeat(d[:, None], spec.n_frames, axis=1)))
    return flows


def _chunk_profile(spec, r0, boiling, fractions):
    """The layer profile of one chunk (its winds are given per sequence and frame)."""
    n = len(fractions)
    return LayerProfile(r0, spec.L0, tuple(fractions), (0.0,) * n, (0.0,) * n, (0.0,) * n, boiling=boiling)


def training_conditions(spec):
    """The atmosphere and guide star of every sequence of :func:`generate_slopes`.

    Parameters
    ----------
    spec : TrainingSetSpec

    Returns
    -------
    dict of str to numpy.ndarray, shape (n_sequences,)
        ``r0`` (m), ``magnitude`` (NaN: the configuration's) and ``boiling`` (per-frame
        rate; 1 is frozen flow), each drawn once per chunk of ``chunk_sequences``.
    """
    chunks = np.array([[r0, np.nan if m is None else m, 1.0 if a is None else a]
                       for r0, m, a in _draw_conditions(spec)], dtype=float)
    rows = np.repeat(chunks, spec.chunk_sequences, axis=0)[:spec.n_sequences]
    return {"r0": rows[:, 0], "magnitude": rows[:, 1], "boiling": rows[:, 2]}


def training_winds(spec, augment=True):
    """Wind vector of every sequence of :func:`generate_slopes`, in the order of :func:`training_arrays`.

    The labels of the auxiliary wind loss: the simulator knows each training sequence's
    wind, a telescope's telemetry would not. A time-reversed sequence is the same
    turbulence blown the other way, so it carries the opposite vector.

    Parameters
    ----------
    spec : TrainingSetSpec
        The set (the same draws as :func:`generate_slopes` makes from its seed).
    augment : bool
        Append the reversed sequences' winds, as ``training_arrays(augment=True)`` does.

    Returns
    -------
    numpy.ndarray, shape (n_sequences, 2) or (2 n_sequences, 2), float32
        ``(v_x, v_y) = v (cos theta, sin theta)`` in m/s, theta the wind direction. A set
        whose flow varies (``spec.varies_flow``: several layers, or speeds that change)
        has the wind of every frame instead, shape ``(n_sequences, n_frames, 2)`` (doubled
        with ``augment``): the Cn2-weighted mean of its layers' wind vectors, the value at
        frame t moving the screens from t to t+1 (for a reversed copy, from t+1 to t
        reversed; its last frame repeats its first, which no input frame uses).
    """
    if not spec.varies_flow:
        speeds, directions = _draw_winds(spec)
        theta = np.deg2rad(directions)
        winds = np.stack([speeds * np.cos(theta), speeds * np.sin(theta)], axis=-1).astype(np.float32)
        return np.concatenate([winds, -winds]) if augment else winds
    winds = np.concatenate([np.stack([np.sum(f * v * np.cos(np.deg2rad(d)), axis=-1),
                                      np.sum(f * v * np.sin(np.deg2rad(d)), axis=-1)], axis=-1)
                            for f, v, d in _draw_flows(spec)])[:spec.n_sequences].astype(np.float32)
    if not augment:
        return winds
    return np.concatenate([winds, -np.concatenate([winds[:, -2::-1], winds[:, :1]], axis=1)])


def generate_slopes(config, spec=TrainingSetSpec(), cache=True, progress=True, device="cpu"):
    """Open-loop noisy slopes of random-wind single-layer sequences, streamed and cached.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        The system (magnitude 10 for the paper's training set).
    spec : TrainingSetSpec
        Size, winds, turbulence and seed.
    cache : bool or path, optional
        True caches under :func:`cache_dir`, a path caches there, False keeps nothing.
    progress : bool, optional
        Show a tqdm bar.
    device : str, optional
        Device of the WFS.

    Notes
    -----
    Processes that ask for the same cached set at once take turns on a lock file in
    its cache folder (``.lock``, a portable :class:`filelock.FileLock`): the first generates the set, the
    others wait and read it.

    Returns
    -------
    numpy.ndarray, shape (n_sequences, n_frames, n_slopes), float32
        Slopes in arcsec; read-only memory map of the cache when caching.
    """
    key = config_hash(config, spec.to_dict(), SIMULATOR_VERSION)
    if not cache:
        return _generate_slopes(config, spec, key, None, progress, device)
    folder = (cache_dir() if cache is True else Path(cache)) / f"slopes-{key}"
    folder.mkdir(parents=True, exist_ok=True)
    with FileLock(folder / ".lock"):
        return _generate_slopes(config, spec, key, folder, progress, device)


def _generate_slopes(config, spec, key, folder, progress, device):
    """:func:`generate_slopes` into the cache ``folder`` (None: no cache), without the lock."""
    wfs = ShackHartmann(config, device=device)
    n_chunks = -(-spec.n_sequences // spec.chunk_sequences)
    children = np.random.SeedSequence(spec.seed).spawn(n_chunks)
    if folder is not None:
        final = folder / "slopes.npy"
        if final.exists():
            slopes = np.load(final, mmap_mode="r")
            expected = (spec.n_sequences, spec.n_frames, wfs.n_slopes)
            if slopes.shape != expected:
                raise ValueError(f"cached slopes {final} have shape {slopes.shape}, expected {expected}")
            return slopes
        folder.mkdir(parents=True, exist_ok=True)
        out = None
    else:
        out = np.empty((spec.n_sequences, spec.n_frames, wfs.n_slopes), np.float32)
    speeds, directions = _draw_winds(spec)
    conditions = _draw_conditions(spec)
    flows = _draw_flows(spec) if spec.varies_flow else None
    start = time.perf_counter()
    bar = tqdm(total=spec.n_sequences, desc="training slopes", unit="seq", disable=not progress)
    for c, child in enumerate(children):
        lo, hi = c * spec.chunk_sequences, min((c + 1) * spec.chunk_sequences, spec.n_sequences)
        shape = (hi - lo, spec.n_frames, wfs.n_slopes)
        chunk = _load_chunk(folder / f"chunk-{c:06d}.npy", shape) if folder else None
        if chunk is None:
            r0, magnitude, boiling = conditions[c]
            sensor = wfs if magnitude is None else ShackHartmann(config.replace(magnitude=magnitude), device=device)
            if flows is None:
                profile, wind_speed, wind_direction = single_layer(r0, spec.L0, boiling=boiling), \
                    speeds[lo:hi], directions[lo:hi]
            else:
                fractions, wind_speed, wind_direction = flows[c]
                profile = _chunk_profile(spec, r0, boiling, fractions)
            _, chunk = simulate_chunk(sensor, profile, hi - lo, spec.n_frames, child, wind_speed=wind_speed,
                                      wind_direction=wind_direction, vibrations=spec.vibrations)
            if folder:
                atomic_write(folder / f"chunk-{c:06d}.npy", lambda tmp, chunk=chunk: _save_npy(tmp, chunk))
        if out is not None:
            out[lo:hi] = chunk
        bar.update(hi - lo)
    bar.close()
    if not folder:
        return out
    return _assemble(folder, spec, wfs.n_slopes, n_chunks, config, key, time.perf_counter() - start)


def _save_npy(path, array):
    """``np.save`` to exactly ``path`` (``np.save`` given a name appends ``.npy`` to it)."""
    with open(path, "wb") as fh:
        np.save(fh, array)


def _assemble(folder, spec, n_slopes, n_chunks, config, key, seconds):
    """Join the chunks into one ``slopes.npy`` (atomically), write metadata, drop chunks."""
    final = folder / "slopes.npy"

    def join(tmp):
        joined = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32,
                                           shape=(spec.n_sequences, spec.n_frames, n_slopes))
        for c in range(n_chunks):
            lo = c * spec.chunk_sequences
            part = np.load(folder / f"chunk-{c:06d}.npy")
            joined[lo:lo + len(part)] = part
        joined.flush()
        del joined
    atomic_write(final, join)
    meta = {"key": key, "simulator_version": SIMULATOR_VERSION, "config": config.to_dict(),
            "spec": spec.to_dict(), "shape": [spec.n_sequences, spec.n_frames, n_slopes],
            "units": f"arcsec; x slopes of the {n_slopes // 2} subapertures, then y",
            "generation_seconds_this_run": round(seconds, 1)}
    write_json(folder / "metadata.json", meta)
    for c in range(n_chunks):
        (folder / f"chunk-{c:06d}.npy").unlink()
    return np.load(final, mmap_mode="r")


def time_reversed(slopes):
    """``slopes`` followed by each sequence played backwards, shape (2 n_sequences, n_frames, n_slopes).

    Frozen flow reversed is the same flow with the opposite wind, so the reversed
    copies double a random-wind set without simulating it again.
    """
    slopes = np.asarray(slopes)
    if slopes.ndim != 3:
        raise ValueError(f"slopes have shape {slopes.shape}; expected (n_sequences, n_frames, n_slopes)")
    return np.concatenate([slopes, slopes[:, ::-1]])


def training_arrays(slopes, latency_frames=1, augment=True, step_targets=False):
    """Inputs and targets as the paper builds them, with time-reversed copies.

    Parameters
    ----------
    slopes : numpy.ndarray, shape (n_sequences, n_frames, n_slopes)
        Slope sequences (arcsec).
    latency_frames : int
        1: inputs s_1..s_{T-1}, target s_T. 2: inputs s_1..s_{T-2}, target s_T.
    augment : bool
        Append every sequence reversed in time (the wind reversed).
    step_targets : bool
        Return the target of every input step, ``s_{t + latency_frames}``, instead of the
        last one only: what a loss on every step needs when ``latency_frames > 1``.

    Returns
    -------
    inputs : numpy.ndarray, shape (2 n_sequences, n_frames - latency_frames, n_slopes)
    targets : numpy.ndarray, shape (2 n_sequences, n_slopes), or the shape of ``inputs``
        with ``step_targets``
    """
    if latency_frames not in (1, 2):
        raise ValueError(f"latency_frames = {latency_frames} must be 1 or 2")
    sequences = np.asarray(slopes, dtype=np.float32)
    if augment:
        sequences = time_reversed(sequences)
    targets = sequences[:, latency_frames:] if step_targets else sequences[:, -1]
    return sequences[:, :-latency_frames], targets
