"""Tests of the wind recipe: unit-RMS scales, the change output, the auxiliary wind loss."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from aobook.config import SystemConfig
from aobook.datasets import TrainingSetSpec, training_winds
from aobook.predictors import LSTMPredictor, StreamingLSTM, load_predictor, predict_sequences, save_predictor
from aobook.predictors.storage import _FORMAT_VERSION
from aobook.recipes import data_efficiency
from aobook.training import TrainingRegime, train


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def blown(n=160, n_time=12, n_slopes=16, seed=0):
    """Patterns drifting one slope per frame to the right or to the left, with their 'wind'."""
    rng = np.random.default_rng(seed)
    base = 0.2 * rng.standard_normal((n, n_slopes))
    sign = rng.choice([-1, 1], n)
    frames = np.stack([np.stack([np.roll(b, s * t) for t in range(n_time + 1)]) for b, s in zip(base, sign)])
    frames += 0.01 * rng.standard_normal(frames.shape)
    winds = np.stack([15.0 * sign, np.zeros(n)], axis=1)
    return frames[:, :-1].astype(np.float32), frames[:, -1].astype(np.float32), winds.astype(np.float32)


def scaled_model(seed=4, residual=True):
    model = LSTMPredictor((12, 10), n_slopes=8, residual=residual, seed=seed, dtype=torch.float64).eval()
    with torch.no_grad():
        model.input_scale.copy_(torch.linspace(0.1, 0.4, 8, dtype=torch.float64))
        model.output_scale.copy_(torch.linspace(0.02, 0.05, 8, dtype=torch.float64))
    return model


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_streaming_folds_the_scales_and_the_change_output(backend):
    model = scaled_model()
    x = 0.3 * torch.randn(3, 10, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ref = model(x).numpy()
        features = model.lstms[1](model.lstms[0](x / model.input_scale)[0])[0]
        by_hand = (model.fc(features) * model.output_scale + x).numpy()
    np.testing.assert_allclose(ref, by_hand, atol=1e-14)
    stream = StreamingLSTM(model, dtype="float64", backend=backend)
    stream.reset(3)
    out = np.stack([np.asarray(stream.step(x[:, t].numpy())) for t in range(10)], axis=1)
    assert np.max(np.abs(out - ref)) < 1e-12


def test_untrained_change_output_starts_near_the_delayed_loop():
    model = LSTMPredictor((12,), n_slopes=8, residual=True)
    with torch.no_grad():
        model.fc.weight.zero_()
    slopes = np.random.default_rng(0).standard_normal((2, 6, 8)).astype(np.float32)
    np.testing.assert_allclose(predict_sequences(model, slopes)[:, 1:], slopes[:, :-1], atol=1e-6)


def test_set_scales_is_the_rms_per_slope():
    model = LSTMPredictor((6,), n_slopes=3, residual=True)
    x = torch.tensor([[[1.0, 2.0, 3.0]], [[-1.0, -2.0, 5.0]]])
    y = torch.tensor([[[2.0, 2.0, 3.0]], [[-1.0, 0.0, 1.0]]])
    model.set_scales(x, y)
    np.testing.assert_allclose(model.input_scale.numpy(), [1.0, 2.0, np.sqrt(17.0)], rtol=1e-6)
    np.testing.assert_allclose(model.output_scale.numpy(), [np.sqrt(0.5), np.sqrt(2.0), np.sqrt(8.0)], rtol=1e-6)
    with pytest.raises(ValueError, match="zero in every training sample"):
        model.set_scales(torch.zeros(2, 1, 3), y)


def test_weights_keep_the_residual_flag_and_scales_and_old_files_load(tmp_path):
    model = scaled_model().float()
    save_predictor(tmp_path / "w.pt", model, {})
    loaded, meta = load_predictor(tmp_path / "w.pt", expected={"residual": True})
    assert meta["residual"] is True and loaded.residual
    assert torch.equal(loaded.input_scale, model.input_scale) and torch.equal(loaded.output_scale, model.output_scale)
    assert meta["n_parameters_keras"] == model.n_parameters("keras")   # the buffers are not parameters
    with pytest.raises(ValueError, match="residual mismatch"):
        load_predictor(tmp_path / "w.pt", expected={"residual": False})
    # a version-1 file (before the scales) loads as the paper's network with unit scales
    payload = torch.load(tmp_path / "w.pt", weights_only=True)
    assert payload["format_version"] == _FORMAT_VERSION == 2
    state = {k: v for k, v in payload["state_dict"].items() if not k.endswith("_scale")}
    old = {k: v for k, v in payload.items() if k != "residual"} | {"format_version": 1, "state_dict": state}
    torch.save(old, tmp_path / "old.pt")
    (tmp_path / "old.json").write_text("{}")
    loaded, _ = load_predictor(tmp_path / "old.pt")
    assert not loaded.residual and torch.all(loaded.input_scale == 1) and torch.all(loaded.output_scale == 1)


def test_wind_regime_refuses_what_it_cannot_train():
    inputs, targets, winds = blown(n=20)
    regime = dataclasses.replace(TrainingRegime.wind(), epochs=1, loss_start_frame=2, wind_start_frame=2)
    with pytest.raises(ValueError, match="pass winds"):
        train(LSTMPredictor((8,), n_slopes=16, residual=True), inputs, targets, regime, progress=False)
    with pytest.raises(ValueError, match="residual = False"):
        train(LSTMPredictor((8,), n_slopes=16), inputs, targets, regime, winds=winds, progress=False)
    with pytest.raises(ValueError, match=r"winds have shape \(20, 3\)"):
        train(LSTMPredictor((8,), n_slopes=16, residual=True), inputs, targets, regime,
              winds=np.zeros((20, 3)), progress=False)
    with pytest.raises(ValueError, match="loss_start_frame = 12"):
        train(LSTMPredictor((8,), n_slopes=16, residual=True), inputs, targets,
              dataclasses.replace(regime, loss_start_frame=12), winds=winds, progress=False)
    with pytest.raises(ValueError, match="needs loss_on = 'all'"):
        TrainingRegime(loss_start_frame=3)
    with pytest.raises(ValueError, match="wind_weight"):
        TrainingRegime(wind_weight=-1.0)


def test_relative_loss_counts_every_sequence_by_its_error_against_persistence():
    from aobook.training import _batch_loss

    model = scaled_model()
    with torch.no_grad():                     # the change output at zero: the network predicts persistence
        model.fc.weight.zero_()
        model.fc.bias.zero_()
    rng = np.random.default_rng(0)
    x = torch.as_tensor(np.cumsum(rng.standard_normal((3, 40, 8)), axis=1))   # random walks
    y = x[:, -1] + torch.as_tensor(rng.standard_normal((3, 8)))
    regime = dataclasses.replace(TrainingRegime.wind(), wind_weight=0.0, loss_start_frame=0, relative_loss=True)
    plain = dataclasses.replace(regime, relative_loss=False)
    loud = x.clone(), y.clone()
    loud[0][0] *= 100.0
    loud[1][0] *= 100.0

    def loss(r, inputs, targets):
        return _batch_loss(model, None, r, inputs, targets, None, None).item()

    # persistence scores 1 on every sequence, whatever its amplitude; the plain MSE is the loud one's
    assert loss(regime, x, y) == pytest.approx(1.0, rel=0.1)
    assert loss(regime, *loud) == pytest.approx(loss(regime, x, y), rel=1e-12)
    assert loss(plain, *loud) > 1e3 * loss(plain, x, y)
    assert "relative_loss" not in TrainingRegime.wind().to_dict()      # the records of older regimes are kept
    assert regime.to_dict()["relative_loss"] is True


def test_auxiliary_head_learns_the_wind_and_is_not_part_of_the_predictor(tmp_path):
    inputs, targets, winds = blown()
    regime = dataclasses.replace(TrainingRegime.wind(), epochs=10, batch_size=16, learning_rate=1e-2,
                                 loss_start_frame=2, wind_start_frame=2, wind_weight=1.0)
    model = LSTMPredictor((16,), n_slopes=16, residual=True, seed=1)
    result = train(model, inputs, targets, regime, seed=0, winds=winds, checkpoint=tmp_path / "c.pt",
                   progress=False)
    rms = [h["val_wind_rms_m_s"] for h in result.history]
    assert rms[-1] < 0.5 * 15.0 and rms[-1] < rms[0]      # knowing nothing gives 15 m/s
    assert result.wind_head is not None and result.wind_head.out_features == 2
    assert model.n_parameters("keras") == LSTMPredictor((16,), n_slopes=16).n_parameters("keras")
    assert np.all(model.input_scale.numpy() > 0) and not np.all(model.input_scale.numpy() == 1)
    # resuming the finished run restores the head with the network
    again = LSTMPredictor((16,), n_slopes=16, residual=True, seed=1)
    rerun = train(again, inputs, targets, regime, seed=0, winds=winds, checkpoint=tmp_path / "c.pt",
                  progress=False)
    assert torch.equal(rerun.wind_head.weight, result.wind_head.weight)


def test_a_wind_label_per_frame_trains_as_one_per_sequence_when_it_holds_still():
    inputs, targets, winds = blown(n=40)
    regime = dataclasses.replace(TrainingRegime.wind(), epochs=2, batch_size=16, loss_start_frame=2,
                                 wind_start_frame=2, wind_weight=1.0)
    per_frame = np.repeat(winds[:, None], inputs.shape[1] + 1, axis=1)     # one frame more than the inputs
    models = [LSTMPredictor((8,), n_slopes=16, residual=True, seed=1) for _ in range(2)]
    runs = [train(m, inputs, targets, regime, seed=0, winds=w, progress=False)
            for m, w in zip(models, (winds, per_frame))]
    assert torch.equal(models[0].fc.weight, models[1].fc.weight)
    assert runs[0].history[-1]["val_wind_rms_m_s"] == runs[1].history[-1]["val_wind_rms_m_s"]
    with pytest.raises(ValueError, match=r"T >= the 12 input frames"):
        train(LSTMPredictor((8,), n_slopes=16, residual=True), inputs, targets, regime, winds=per_frame[:, :5],
              progress=False)


def test_training_winds_follow_the_sets_draws_and_reverse_with_time():
    spec = TrainingSetSpec(n_sequences=50, seed=3)
    winds = training_winds(spec)
    assert winds.shape == (100, 2) and winds.dtype == np.float32
    np.testing.assert_array_equal(winds[50:], -winds[:50])
    speed = np.hypot(*winds[:50].T)
    assert np.all((speed >= 10.0 - 1e-4) & (speed <= 15.0 + 1e-4))
    np.testing.assert_array_equal(training_winds(spec, augment=False), winds[:50])
    fixed = training_winds(TrainingSetSpec(n_sequences=4, wind_speed_range=(12.0, 12.0),
                                           wind_direction_range=(90.0, 90.0)), augment=False)
    np.testing.assert_allclose(fixed, [[0.0, 12.0]] * 4, atol=1e-5)


def test_two_frame_predictor_trains_with_the_wind_recipe():
    inputs, targets, winds = blown(n=40, n_time=12)
    frames = np.concatenate([inputs, targets[:, None]], axis=1)
    x2, y2 = frames[:, :-2], frames[:, 2:]                      # s_{t+2} for every step
    regime = dataclasses.replace(TrainingRegime.wind(), epochs=2, batch_size=16, loss_start_frame=2,
                                 wind_start_frame=2)
    model = LSTMPredictor((8,), n_slopes=16, latency_frames=2, residual=True)
    result = train(model, x2, y2, regime, winds=winds, progress=False)
    assert np.isfinite(result.val_mse) and result.history[-1]["val_wind_rms_m_s"] > 0
    pred = predict_sequences(model, frames)
    assert np.all(np.isnan(pred[:, :2])) and np.all(np.isfinite(pred[:, 2:]))


def test_recipes_add_one_lever_each():
    from aobook.recipes import RECIPES, recipe

    regimes = [recipe(name, epochs=3) for name in RECIPES]
    assert [r.epochs for r in regimes] == [3, 3, 3, 3]
    assert [(r.normalise, r.residual, r.wind_weight > 0) for r in regimes] == [
        (False, False, False), (True, False, False), (True, True, False), (True, True, True)]
    assert regimes[-1] == dataclasses.replace(TrainingRegime.wind(), epochs=3)
    with pytest.raises(ValueError, match="unknown"):
        recipe("gpu", 3)


def test_wind_probe_reads_a_wind_the_state_carries_and_not_one_it_lacks():
    from aobook.recipes import wind_probe

    inputs, _, winds = blown(n=120)
    trained = LSTMPredictor((16,), n_slopes=16, residual=True, seed=1)
    regime = dataclasses.replace(TrainingRegime.wind(), epochs=10, batch_size=16, learning_rate=1e-2,
                                 loss_start_frame=2, wind_start_frame=2, wind_weight=1.0)
    train(trained, inputs, np.concatenate([inputs[:, 1:], inputs[:, -1:]], axis=1), regime, winds=winds,
          progress=False)
    probe = wind_probe(trained, inputs, winds, first_frame=4)
    assert probe["r2"] > 0.5 and probe["rms_m_s"] < 0.7 * probe["rms_wind_m_s"]
    shuffled = wind_probe(trained, inputs, np.random.default_rng(0).permutation(winds), first_frame=4)
    assert shuffled["r2"] < 0.2                       # labels unrelated to the state
    with pytest.raises(ValueError, match="first_frame"):
        wind_probe(trained, inputs, winds, first_frame=12)


def test_data_efficiency_scores_nested_subsets_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("AOBOOK_CACHE", str(tmp_path / "cache"))
    config = SystemConfig(magnitude=10.0)
    spec = TrainingSetSpec(n_sequences=40, n_frames=30, seed=3)
    model = LSTMPredictor((8, 6), residual=True, seed=0)
    save_predictor(tmp_path / "tiny.pt", model, {"config": {"system": config.to_dict(), "training_set":
                                                            dataclasses.asdict(spec)}})
    kwargs = dict(weights=tmp_path / "tiny.pt", min_samples=40, min_epochs=1, n_test=4, progress=False)
    with pytest.raises(ValueError, match="sizes"):
        data_efficiency(tmp_path / "e.json", sizes=(10, 40), **kwargs)
    with pytest.raises(ValueError, match="n_test"):
        data_efficiency(tmp_path / "e.json", sizes=(10,), **{**kwargs, "n_test": 0})
    record = data_efficiency(tmp_path / "e.json", sizes=(20, 10), **kwargs)
    assert list(record["sizes"]) == ["10", "20"] and record["full_set"]["n_sequences"] == 40
    for row in record["sizes"].values():
        assert row["lstm"]["epochs"] >= 1 and np.isfinite(row["lstm"]["test_mse"])
        assert np.isfinite(row["lmmse"]["test_mse"])
    lmmse = [record["sizes"][n]["lmmse"]["test_mse"] for n in ("10", "20")] + [record["full_set"]["lmmse"]["test_mse"]]
    assert lmmse[0] > lmmse[1] > lmmse[2] < record["full_set"]["persistence"]    # more data, better LMMSE
    assert record["sizes"]["10"]["lstm"]["epochs"] == 3          # 40 samples / (0.9 x 20 per epoch), rounded up
    again = data_efficiency(tmp_path / "e.json", sizes=(10, 20), **kwargs)          # nothing left to run
    assert again == json.loads((tmp_path / "e.json").read_text())
