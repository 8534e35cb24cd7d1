"""The official TransCG checkpoint as a drop-in: key mapping, safe conversion, the official input
convention in DepthCompleter and eval_dfnet, the official initialisation.

The official checkpoints are built here: our model's state under the official key names, saved
with ``torch.save`` the way the official ``train.py`` saves them. The official inference steps are
re-implemented here, straight from the official ``inference.py``, to check ours against them.
"""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from scipy.interpolate import NearestNDInterpolator

from script_loader import load_script
from test_train import SIZE, _write_tiny_dataset
from transcg.convention import InputConvention, read_convention
from transcg.infer import DepthCompleter
from transcg.model import DFNet
from transcg.weights_io import load_dfnet, save_weights, weights_config_path
from transcg.official import (OfficialCheckpointError, convert_official_checkpoint, official_key,
                              read_official_checkpoint, to_official_state_dict)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

REPO = Path(__file__).resolve().parents[1]
TINY = {"hidden": 16, "num_layers": 2, "growth": 4}


class NotATensor:
    """Something only pickle can rebuild."""


def _trained_like_model(seed: int = 0) -> DFNet:
    """A tiny DFNet whose BatchNorm statistics are not the defaults (so that buffers must map too)."""
    torch.manual_seed(seed)
    model = DFNet(**TINY)
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.1, 0.1)
            module.running_var.uniform_(0.5, 1.5)
            module.num_batches_tracked.fill_(17)
    return model.eval()


def _save_official(model: DFNet, path: Path, **extra) -> Path:
    """An official-layout checkpoint, saved as the official train.py does (plus optimiser state)."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, [5, 15], 0.2)
    torch.save({"epoch": 40, "model_state_dict": to_official_state_dict(model),
                "optimizer_state_dict": optimizer.state_dict(), "scheduler": scheduler.state_dict(), **extra}, path)
    return path


def _rgbd(h: int, w: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = (0.8 + rng.normal(0, 0.004, (h, w))).astype(np.float32)
    depth[h // 4:h // 2, w // 4:w // 2] = 0.0  # the sensor misses a transparent object
    depth[0, :5] = 0.1  # too near
    depth[1, :5] = 3.0  # too far
    depth[2, :3] = np.nan
    depth[-3:, -4:] = 1.2  # in range, but beyond mean ± 10 std: dropped by the official filter
    return rgb, depth


def _official_inference(model: DFNet, rgb, depth, image_size, depth_min=0.3, depth_max=1.5, depth_norm=1.0,
                        depth_coefficient=10.0):
    """The official ``Inferencer.inference`` steps, written out one by one (BatchNorm in eval mode,
    see transcg.convention: the official Inferencer's train-mode BatchNorm is not copied)."""
    h, w = depth.shape
    rgb = cv2.resize(rgb, image_size, interpolation=cv2.INTER_NEAREST)
    depth = cv2.resize(depth, image_size, interpolation=cv2.INTER_NEAREST)
    depth = np.where(depth < depth_min, 0, depth)
    depth = np.where(depth > depth_max, 0, depth)
    depth[np.isnan(depth)] = 0
    available = depth[depth > 0]
    mu, std = available.mean(), available.std()
    depth = np.where(depth < mu - depth_coefficient * std, 0, depth)
    depth = np.where(depth > mu + depth_coefficient * std, 0, depth)
    valid = np.where(depth > 0)
    depth = NearestNDInterpolator(np.transpose(valid), depth[valid])(*np.indices(depth.shape))
    depth = depth / depth_norm
    lo = depth.min() - 0.5 * depth.std() - 1e-6
    hi = depth.max() + 0.5 * depth.std() + 1e-6
    depth = (depth - lo) / (hi - lo)
    rgb_t = torch.FloatTensor((rgb / 255.0).transpose(2, 0, 1)).unsqueeze(0)
    with torch.no_grad():
        out = model(rgb_t, torch.FloatTensor(depth).unsqueeze(0))
    out = out.squeeze(0).numpy() * (hi - lo) + lo
    return cv2.resize(out * depth_norm, (w, h), interpolation=cv2.INTER_NEAREST)


def test_official_key_names_follow_the_official_modules():
    assert official_key("stem.1.running_var") == "first.1.running_var"
    assert official_key("skip.0.conv_in.0.weight") == "dense1s_conv1.0.weight"
    assert official_key("skip.2.conv_out.1.bias") == "dense3s_conv2.1.bias"
    assert official_key("down.1.conv_in.0.weight") == "dense2_conv1.0.weight"
    assert official_key("bottleneck.conv_out.0.weight") == "dense4_conv2.0.weight"
    assert official_key("up.0.conv_in.0.weight") == "updense1_conv.0.weight"
    assert official_key("up.3.duc.0.1.running_mean") == "updense4_duc.layer.1.running_mean"
    assert official_key("head.0.0.weight") == "final.0.weight"
    assert official_key("head.1.bias") == "final.3.bias"
    # a dense layer is Sequential(conv1, BN, ReLU, conv2, BN, ReLU) in the official code
    assert official_key("down.0.dense.layers.4.0.0.weight") == "dense1.layers.4.0.weight"
    assert official_key("down.0.dense.layers.4.0.1.weight") == "dense1.layers.4.1.weight"
    assert official_key("skip.1.dense.layers.0.1.0.weight") == "dense2s.layers.0.3.weight"
    assert official_key("up.1.dense.layers.2.1.1.num_batches_tracked") == "updense2.layers.2.4.num_batches_tracked"
    with pytest.raises(KeyError, match="not a DFNet"):
        official_key("encoder.0.weight")
    names = to_official_state_dict(DFNet())
    assert len(names) == len(DFNet().state_dict()) == 940  # one official name per tensor


def test_conversion_round_trip_gives_identical_outputs(tmp_path):
    model = _trained_like_model()
    checkpoint = _save_official(model, tmp_path / "checkpoint.tar")
    out = tmp_path / "official.safetensors"
    assert load_script("convert_official_dfnet").main([str(checkpoint), "--out", str(out)]) == 0
    converted = load_dfnet(out)
    assert converted.config == TINY
    rng = np.random.default_rng(1)
    rgb = torch.from_numpy(rng.uniform(0, 1, (2, 3, 48, 64)).astype(np.float32))
    depth = torch.from_numpy(rng.uniform(0, 1, (2, 48, 64)).astype(np.float32))
    with torch.no_grad():
        assert torch.equal(converted(rgb, depth), model(rgb, depth))
    config = json.loads(weights_config_path(out).read_text())
    assert config["metadata"]["epoch"] == 40 and config["metadata"]["source_file"] == "checkpoint.tar"
    assert read_convention(out) == InputConvention(kind="official")


def test_data_parallel_prefix_is_stripped(tmp_path):
    model = _trained_like_model()
    path = tmp_path / "dp.tar"
    torch.save({"model_state_dict": {"module." + k: v for k, v in to_official_state_dict(model).items()}}, path)
    state, _ = read_official_checkpoint(path)
    assert set(state) == set(to_official_state_dict(model))


def test_a_checkpoint_that_needs_pickle_is_refused(tmp_path, capsys):
    path = _save_official(_trained_like_model(), tmp_path / "unsafe.tar", config=NotATensor())
    with pytest.raises(OfficialCheckpointError, match="pickle"):
        read_official_checkpoint(path)
    with pytest.raises(SystemExit) as exit_info:  # one line naming the file, not a traceback
        load_script("convert_official_dfnet").main([str(path), "--out", str(tmp_path / "w.safetensors")])
    assert str(exit_info.value.code).startswith("error: ") and "unsafe.tar" in str(exit_info.value.code)
    assert "test_official.NotATensor, which only pickle can rebuild; refusing to unpickle" in str(exit_info.value.code)
    assert not (tmp_path / "w.safetensors").exists()


def _convert_state(tmp_path, state) -> None:
    path = tmp_path / "bad.tar"
    torch.save({"epoch": 1, "model_state_dict": state}, path)
    convert_official_checkpoint(path, tmp_path / "bad.safetensors")


def test_missing_unexpected_and_misshapen_keys_are_named(tmp_path):
    state = to_official_state_dict(_trained_like_model())
    missing = {k: v for k, v in state.items() if k != "updense2.layers.1.4.running_var"}
    with pytest.raises(OfficialCheckpointError, match=r"missing keys \['updense2.layers.1.4.running_var'\]"):
        _convert_state(tmp_path, missing)
    with pytest.raises(OfficialCheckpointError, match=r"unexpected keys \['final.4.weight'\]"):
        _convert_state(tmp_path, {**state, "final.4.weight": torch.zeros(1)})
    # an older official head: a 3×3 last conv where ours is 1×1
    with pytest.raises(OfficialCheckpointError, match=r"final.3.weight: checkpoint \(1, 16, 3, 3\), DFNet \(1, 16, 1, 1\)"):
        _convert_state(tmp_path, {**state, "final.3.weight": torch.zeros(1, 16, 3, 3)})
    path = tmp_path / "plain.tar"
    torch.save({"state_dict": state}, path)
    with pytest.raises(OfficialCheckpointError, match=r"'model_state_dict'.*found \['state_dict'\]"):
        read_official_checkpoint(path)
    (tmp_path / "junk.tar").write_bytes(b"not a checkpoint")
    with pytest.raises(OfficialCheckpointError, match="not a torch checkpoint.*Unsupported operand"):
        read_official_checkpoint(tmp_path / "junk.tar")
    with pytest.raises(FileNotFoundError):
        read_official_checkpoint(tmp_path / "absent.tar")


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """(original model, converted weights path) for an official-layout checkpoint."""
    tmp = tmp_path_factory.mktemp("official")
    model = _trained_like_model(seed=3)
    out = tmp / "official.safetensors"
    convert_official_checkpoint(_save_official(model, tmp / "checkpoint.tar"), out)
    return model, out


@pytest.mark.parametrize("h,w", [(96, 128), (48, 64)])
def test_depth_completer_applies_the_official_inference(converted, h, w):
    model, weights = converted
    completer = DepthCompleter(weights, device="cpu", precision="fp32", image_size=(64, 48))
    assert completer.convention.official
    rgb, depth = _rgbd(h, w)
    expected = _official_inference(model, rgb, depth, (64, 48))
    got = completer.complete(rgb, depth)
    assert got.shape == (h, w) and got.dtype == np.float32
    np.testing.assert_allclose(got, np.maximum(expected, 0), atol=2e-5)
    batch = completer.complete(np.stack([rgb, rgb[::-1]]), np.stack([depth, depth[::-1]]))
    np.testing.assert_allclose(batch[0], got, atol=1e-6)
    np.testing.assert_allclose(batch[1], completer.complete(rgb[::-1], depth[::-1]), atol=1e-6)


def test_depth_completer_keeps_metres_for_our_weights(converted, tmp_path):
    model, _ = converted
    ours = tmp_path / "ours.safetensors"
    save_weights(model, ours)
    completer = DepthCompleter(ours, device="cpu", precision="fp32", image_size=(64, 48))
    assert completer.convention == InputConvention()
    rgb, depth = _rgbd(48, 64)
    clean = np.where((depth >= 0.3) & (depth <= 1.5), depth, 0).astype(np.float32)
    with torch.no_grad():
        expected = model(torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255, torch.from_numpy(clean)[None])[0]
    expected = np.where(depth > 1.5, depth, expected.clamp_min(0).numpy())  # measured beyond the range: kept
    np.testing.assert_allclose(completer.complete(rgb, depth), expected, atol=2e-5)


def test_official_initialisation_is_xavier_normal_on_dense_blocks():
    torch.manual_seed(0)
    official, default = DFNet(init="official"), DFNet()
    conv1 = official.down[0].dense.layers[0][0][0]  # 1×1, 65 → 48 channels
    assert float(conv1.weight.detach().std()) == pytest.approx((2 / (65 + 48)) ** 0.5, rel=0.05)
    conv2 = official.up[3].dense.layers[4][1][0]  # 3×3, 48 → 12 channels
    assert float(conv2.weight.detach().std()) == pytest.approx((2 / (9 * (48 + 12))) ** 0.5, rel=0.05)
    dense = [m for b in official.modules() if type(b).__name__ == "DenseBlock" for m in b.modules()
             if isinstance(m, torch.nn.Conv2d)]
    assert len(dense) == 2 * 5 * 11 and all(not m.bias.any() for m in dense)
    # the rest keeps PyTorch's default initialisation (uniform, non-zero bias), as in the official code
    assert official.stem[0].bias.abs().sum() > 0 and official.head[1].bias.abs().sum() > 0
    assert float(default.down[0].dense.layers[0][0][0].weight.detach().std()) < 0.6 * float(conv1.weight.detach().std())
    with pytest.raises(ValueError, match="init must be one of"):
        DFNet(init="kaiming")


def test_train_config_init_reaches_the_model(tmp_path, monkeypatch):
    import transcg.model
    from transcg.train import train
    from transcg.train_config import TrainConfig

    calls = []
    real = transcg.model.official_init
    monkeypatch.setattr(transcg.model, "official_init", lambda model: calls.append(model) or real(model))
    root = _write_tiny_dataset(tmp_path / "data")
    config = TrainConfig(data_root=str(root), out_dir=str(tmp_path / "run"), epochs=1, batch_size=2, image_size=SIZE,
                         cameras=(1,), num_workers=0, progress=False, milestones=(1,), max_steps_per_epoch=1,
                         eval_split=None, model=dict(TINY), init="official", precision="fp32")
    train(config)
    assert len(calls) == 1 and TrainConfig.from_dict(config.to_dict()).init == "official"
    with pytest.raises(ValueError, match="TrainConfig.init"):
        TrainConfig(data_root="d", out_dir="o", init="xavier")


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    return _write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "data")


def _eval(capsys, *args) -> tuple[list[str], dict]:
    load_script("eval_dfnet").main(["--cameras", "1", "--image-size", *map(str, SIZE), "--precision", "fp32",
                                "--methods", "raw", "dfnet", *args])
    lines = capsys.readouterr().out.strip().splitlines()
    return lines, json.loads(lines[-1])


def test_eval_official_checkpoint_on_our_split_is_a_table_ii_row(converted, tiny_root, tmp_path, capsys):
    from transcg.evaluate import EvalConfig, evaluate_predictor

    model, weights = converted
    checkpoint = _save_official(model, tmp_path / "checkpoint.tar")
    lines, report = _eval(capsys, "--data-root", str(tiny_root), "--official-checkpoint", str(checkpoint))
    assert [ln.split()[0] for ln in lines[2:4]] == ["raw", "DFNet"] and lines[3].startswith("DFNet (official)")
    assert report["input_convention"] == "official"
    row = report["results"]["dfnet"]["all"]

    def official(rgb, depth):  # the dataset has resized and range-filtered; the official steps do the rest
        rgb_u8 = (rgb[0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        return torch.from_numpy(_official_inference(model, rgb_u8, depth[0].numpy(), SIZE))[None]

    expected = evaluate_predictor(official, EvalConfig(str(tiny_root), cameras=(1,), image_size=SIZE))["all"]
    for metric in ("rmse", "rel", "mae", "delta_1.05", "delta_1.10", "delta_1.25"):
        assert row[metric] == pytest.approx(expected[metric], abs=1e-4), metric
    # the converted file gives the same row as the checkpoint read directly
    _, again = _eval(capsys, "--data-root", str(tiny_root), "--weights", str(weights))
    assert again["input_convention"] == "official"
    assert again["results"]["dfnet"]["all"]["rmse"] == pytest.approx(row["rmse"], abs=1e-6)


def _as_released(root: Path, out: Path) -> Path:
    """A copy of a dataset without what our writer adds to the released TransCG layout: the
    ``image_size`` key and the intrinsics without the numeric prefix."""
    shutil.copytree(root, out)
    meta = json.loads((out / "metadata.json").read_text())
    meta.pop("image_size", None)
    (out / "metadata.json").write_text(json.dumps(meta))
    for path in (out / "camera_intrinsics").glob("camIntrinsics-*.npy"):
        path.unlink()
    return out


def test_eval_our_weights_on_the_released_layout(converted, tiny_root, tmp_path, capsys):
    model, _ = converted
    ours = tmp_path / "sim.safetensors"
    save_weights(model, ours, metadata={"trained_on": "sim"})
    real = _as_released(tiny_root, tmp_path / "real")
    lines, report = _eval(capsys, "--data-root", str(real), "--weights", str(ours))
    assert lines[3].split()[0] == "DFNet" and "official" not in lines[3]
    assert report["input_convention"] == "metres" and report["results"]["dfnet"]["all"]["num_images"] == 2
    _, same = _eval(capsys, "--data-root", str(tiny_root), "--weights", str(ours))
    assert same["results"]["dfnet"]["all"]["rmse"] == pytest.approx(report["results"]["dfnet"]["all"]["rmse"])
