"""Training-set generation: determinism, reversal augmentation, atomic resumable cache."""

import numpy as np
import pytest

from aobook import datasets as ds
from aobook import loop
from aobook.config import SystemConfig

CONFIG = SystemConfig()
SPEC = ds.TrainingSetSpec(n_sequences=6, n_frames=5, chunk_sequences=2, seed=3)


def test_deterministic_for_a_seed():
    a = ds.generate_slopes(CONFIG, SPEC, cache=False, progress=False)
    b = ds.generate_slopes(CONFIG, SPEC, cache=False, progress=False)
    c = ds.generate_slopes(CONFIG, ds.TrainingSetSpec(n_sequences=6, n_frames=5, chunk_sequences=2, seed=4),
                           cache=False, progress=False)
    assert a.shape == (6, 5, 72) and a.dtype == np.float32
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_reversal_augmentation_shapes():
    slopes = np.arange(2 * 30 * 72, dtype=np.float32).reshape(2, 30, 72)
    inputs, targets = ds.training_arrays(slopes, latency_frames=1)
    assert inputs.shape == (4, 29, 72) and targets.shape == (4, 72)
    assert np.array_equal(targets[0], slopes[0, 29]) and np.array_equal(inputs[0], slopes[0, :29])
    # the reversed copy: the last frame first
    assert np.array_equal(inputs[2, 0], slopes[0, 29]) and np.array_equal(targets[2], slopes[0, 0])
    inputs2, targets2 = ds.training_arrays(slopes, latency_frames=2)
    assert inputs2.shape == (4, 28, 72) and np.array_equal(targets2[1], slopes[1, 29])
    with pytest.raises(ValueError, match="latency_frames"):
        ds.training_arrays(slopes, latency_frames=3)


def test_reversed_sequence_is_the_wind_reversed():
    """Frozen flow: a noise-free sequence reversed in time matches the opposite wind."""
    from aobook.atmosphere import phase_frames, single_layer
    from aobook.wfs import ShackHartmann

    config = CONFIG.replace(noise=False)
    step = 2 * config.pixel_scale * config.frame_rate  # 2 px per frame
    phase = phase_frames(single_layer(wind_speed=step, wind_direction=0.0), config, 1, 6, seed=0)
    reversed_phase = phase[:, ::-1]
    # the reversed sequence moves 2 px per frame towards -x
    assert np.allclose(reversed_phase[:, 1:, :, :-2], reversed_phase[:, :-1, :, 2:], atol=1e-4)
    slopes = ShackHartmann(config).measure(phase)
    assert np.allclose(ShackHartmann(config).measure(reversed_phase), slopes[:, ::-1])


def test_cache_is_atomic_and_resumes(tmp_path, monkeypatch):
    reference = ds.generate_slopes(CONFIG, SPEC, cache=False, progress=False)
    calls = {"n": 0}
    real = loop.simulate_chunk

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(ds, "simulate_chunk", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ds.generate_slopes(CONFIG, SPEC, cache=tmp_path, progress=False)
    folder = next(tmp_path.iterdir())
    assert sorted(p.name for p in folder.iterdir()) == [".lock", "chunk-000000.npy", "chunk-000001.npy"]
    calls["n"] = 10  # resume: only the last chunk is simulated
    resumed = ds.generate_slopes(CONFIG, SPEC, cache=tmp_path, progress=False)
    assert calls["n"] == 11
    assert np.array_equal(resumed, reference)
    assert sorted(p.name for p in folder.iterdir()) == [".lock", "metadata.json", "slopes.npy"]
    # a second call reads the cache without simulating
    again = ds.generate_slopes(CONFIG, SPEC, cache=tmp_path, progress=False)
    assert calls["n"] == 11 and np.array_equal(again, reference)


def test_a_spec_is_rebuilt_from_its_json_record():
    import json

    from aobook.long_runs import Vibration

    spec = ds.TrainingSetSpec(n_sequences=64, seed=3, wind_speed_range=(5.0, 25.0), magnitude_range=(5.0, 14.0),
                              layers_range=(1, 4), one_direction_share=0.5,
                              vibrations=(Vibration(15.0, 10.0, 0.0),))
    record = json.loads(json.dumps(spec.to_dict()))
    assert ds.TrainingSetSpec.from_dict(record) == spec
    assert ds.TrainingSetSpec.from_dict({"n_sequences": 8}) == ds.TrainingSetSpec(n_sequences=8)
    with pytest.raises(TypeError, match="rate"):
        ds.TrainingSetSpec.from_dict({"rate": 1.0})


def test_bad_spec_names_the_parameter():
    with pytest.raises(ValueError, match="n_frames"):
        ds.TrainingSetSpec(n_frames=2)
    with pytest.raises(ValueError, match="wind_speed_range"):
        ds.TrainingSetSpec(wind_speed_range=(15.0, 10.0))


def test_step_targets_of_a_two_frame_predictor():
    slopes = np.arange(2 * 6 * 3, dtype=np.float32).reshape(2, 6, 3)
    inputs, targets = ds.training_arrays(slopes, latency_frames=2, step_targets=True)
    assert inputs.shape == targets.shape == (4, 4, 3)
    np.testing.assert_array_equal(targets[:2], slopes[:, 2:])          # s_{t+2} for every input s_t
    np.testing.assert_array_equal(targets[2:], slopes[:, ::-1][:, 2:])  # and for the reversed copies
    _, last = ds.training_arrays(slopes, latency_frames=2)
    np.testing.assert_array_equal(last, targets[:, -1])


def test_two_writers_of_one_cached_set_take_turns(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    spec = ds.TrainingSetSpec(n_sequences=6, n_frames=4, chunk_sequences=2, seed=11)
    config = SystemConfig(magnitude=10.0)
    with ThreadPoolExecutor(2) as pool:
        runs = [pool.submit(ds.generate_slopes, config, spec, tmp_path, False) for _ in range(2)]
        first, second = (np.asarray(r.result()) for r in runs)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(first, ds.generate_slopes(config, spec, cache=False, progress=False))
    assert not list(tmp_path.glob("slopes-*/chunk-*")) and list(tmp_path.glob("slopes-*/.lock"))


def test_a_wide_set_draws_each_chunks_seeing_magnitude_and_boiling():
    wide = ds.TrainingSetSpec(n_sequences=8, n_frames=6, chunk_sequences=2, seed=3, r0_range=(0.08, 0.30),
                              magnitude_range=(5.0, 14.0), boiling_range=(0.95, 1.0))
    conditions = ds.training_conditions(wide)
    assert all(len(v) == 8 for v in conditions.values())
    for name, (lo, hi) in (("r0", wide.r0_range), ("magnitude", wide.magnitude_range), ("boiling", wide.boiling_range)):
        values = conditions[name]
        assert np.all((values >= lo) & (values <= hi)) and np.array_equal(values[::2], values[1::2])
        assert len(set(values[::2])) == 4          # one draw per chunk of two sequences
    slopes = ds.generate_slopes(CONFIG, wide, cache=False, progress=False)
    assert np.array_equal(slopes, ds.generate_slopes(CONFIG, wide, cache=False, progress=False))
    # each chunk is the simulator's at its own seeing: the slopes' RMS falls as r0^(-5/6) from chunk to chunk
    seeing = ds.TrainingSetSpec(n_sequences=8, n_frames=6, chunk_sequences=2, seed=3, r0_range=(0.08, 0.30))
    rms = np.sqrt(np.mean(ds.generate_slopes(CONFIG, seeing, cache=False, progress=False).reshape(4, -1) ** 2, axis=1))
    assert np.array_equal(np.argsort(rms), np.argsort(-ds.training_conditions(seeing)["r0"][::2]))
    # without ranges the set, its cache key and its record are what they were before the ranges existed
    assert set(SPEC.to_dict()) == {"n_sequences", "n_frames", "wind_speed_range", "wind_direction_range", "r0", "L0",
                                   "seed", "chunk_sequences"}
    assert set(ds.training_conditions(SPEC)["boiling"]) == {1.0}
    assert np.all(np.isnan(ds.training_conditions(SPEC)["magnitude"]))
    with pytest.raises(ValueError, match="boiling_range"):
        ds.TrainingSetSpec(boiling_range=(0.0, 1.0))
    with pytest.raises(ValueError, match="r0_range"):
        ds.TrainingSetSpec(r0_range=(0.3,))


def test_a_set_with_vibrations_adds_the_lines_tilt_to_the_same_turbulence():
    """On the noise-free WFS the slopes with the telescope's lines minus those without are
    the lines' tilt as the centroider reads it: their mean over the subapertures has the
    lines' RMS on each axis (10 mas along x, 5 along y) within 20 % (60 sequences of 30
    frames; the thresholded centre of gravity reads a small shift of each turbulent spot
    with its own gain, so subaperture by subaperture it varies), and the same seed gives
    the same set."""
    from aobook.telemetry import TELESCOPE_VIBRATIONS

    config = CONFIG.replace(noise=False)
    still = ds.TrainingSetSpec(n_sequences=60, n_frames=30, chunk_sequences=30, seed=5)
    shaking = ds.TrainingSetSpec(n_sequences=60, n_frames=30, chunk_sequences=30, seed=5,
                                 vibrations=TELESCOPE_VIBRATIONS)
    a = ds.generate_slopes(config, still, cache=False, progress=False)
    b = ds.generate_slopes(config, shaking, cache=False, progress=False)
    assert np.array_equal(b, ds.generate_slopes(config, shaking, cache=False, progress=False))
    half = a.shape[-1] // 2
    tilt = (b - a).reshape(60, 30, 2, half)
    rms_mas = 1e3 * np.sqrt(np.mean(tilt.mean(axis=-1) ** 2, axis=(0, 1)))
    assert rms_mas == pytest.approx([10.0, 5.0], rel=0.2)
    assert "vibrations" not in still.to_dict() and len(shaking.to_dict()["vibrations"]) == 2


def test_a_set_with_several_layers_and_speed_changes():
    """Layers and speed changes drawn per chunk: the first layer keeps the one-layer set's
    wind, a one-direction chunk moves every layer along it, a changing chunk changes every
    sequence's speed once; the labels are the Cn2-weighted wind of every frame, reversed
    with time; several layers of the same total r0 give the one layer's slope variance."""
    plain = ds.TrainingSetSpec(n_sequences=8, n_frames=6, chunk_sequences=2, seed=3)
    layered = ds.TrainingSetSpec(n_sequences=8, n_frames=6, chunk_sequences=2, seed=3, layers_range=(2, 4),
                                 one_direction_share=0.5, speed_change_share=0.5)
    flows = ds._draw_flows(layered)
    speeds, directions = ds._draw_winds(plain)
    assert np.array_equal(np.concatenate([v[:, 0, 0] for _, v, _ in flows]), speeds)
    assert np.array_equal(np.concatenate([d[:, 0, 0] for _, _, d in flows]), directions)
    assert {len(f) for f, _, _ in flows} <= {2, 3, 4} and all(abs(f.sum() - 1) < 1e-12 for f, _, _ in flows)
    one_direction = [bool(np.all(d == d[..., :1])) for _, _, d in flows]
    changing = [bool(np.any(v != v[:, :1])) for _, v, _ in flows]
    assert any(one_direction) and not all(one_direction) and any(changing) and not all(changing)
    for _, v, _ in flows:                                     # at most one change per sequence
        assert np.all(np.sum(np.diff(v[..., 0], axis=1) != 0, axis=1) <= 1)
    winds = ds.training_winds(layered)
    assert winds.shape == (16, 6, 2)
    f, v, d = flows[0]
    expected = np.sum(f * v * np.cos(np.deg2rad(d)), axis=-1)
    np.testing.assert_allclose(winds[:2, :, 0], expected, rtol=1e-6)
    np.testing.assert_array_equal(winds[8:, :-1], -winds[:8, -2::-1])      # the reversal moves t+1 -> t
    slopes = ds.generate_slopes(CONFIG, layered, cache=False, progress=False)
    assert slopes.shape == (8, 6, 72) and np.array_equal(slopes, ds.generate_slopes(CONFIG, layered, cache=False,
                                                                                     progress=False))
    # one layer without changes is the plain set (per-frame winds instead of one per sequence)
    single = ds.TrainingSetSpec(n_sequences=8, n_frames=6, chunk_sequences=2, seed=3, layers_range=(1, 1))
    np.testing.assert_array_equal(ds.generate_slopes(CONFIG, single, cache=False, progress=False),
                                  ds.generate_slopes(CONFIG, plain, cache=False, progress=False))
    # the total r0 fixes the slope variance however it is split among the layers (noise-free, 120 sequences)
    config = CONFIG.replace(noise=False)
    big = dict(n_sequences=120, n_frames=3, chunk_sequences=4, seed=7)
    variance = {n: float(np.var(ds.generate_slopes(config, ds.TrainingSetSpec(**big, layers_range=(n, n)),
                                                    cache=False, progress=False))) for n in (1, 3)}
    assert variance[3] == pytest.approx(variance[1], rel=0.1)   # 2 % apart here
    assert set(plain.to_dict()) == set(SPEC.to_dict())       # the older sets keep their cache keys
    with pytest.raises(ValueError, match="layers_range"):
        ds.TrainingSetSpec(layers_range=(0, 2))
    with pytest.raises(ValueError, match="one_direction_share"):
        ds.TrainingSetSpec(one_direction_share=0.5)
    with pytest.raises(ValueError, match="speed_change_share"):
        ds.TrainingSetSpec(speed_change_share=1.5)
