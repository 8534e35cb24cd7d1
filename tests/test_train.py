"""DFNet training: a tiny run, resume after an interruption, config parsing, DDP with 2 gloo processes."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from script_loader import load_script
from transcg.checkpoint import latest_checkpoint
from transcg.layout_writer import DatasetWriter
from transcg.weights_io import load_dfnet
from transcg.train import train
from transcg.train_config import TrainConfig
from transcg.train_log import read_log


pytestmark = pytest.mark.usefixtures("one_torch_thread")


REPO = Path(__file__).resolve().parents[1]
SIZE = (64, 48)  # (width, height)


def _write_tiny_dataset(root: Path, seed: int = 0) -> Path:
    """4 scenes (3 train, one of them held out as validation; 1 test) × 2 viewpoints of camera 1:
    a box on a tilted plane."""
    rng = np.random.default_rng(seed)
    writer = DatasetWriter(root, image_size=SIZE)
    w, h = SIZE
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    for scene_id, (kind, split) in enumerate([("isolated", "train"), ("cluttered", "train"), ("isolated", "test"),
                                                      ("isolated", "train")], 1):
        for pid in range(2):
            gt = (0.8 + 0.002 * u + 0.001 * v).astype(np.float32)
            mask = np.zeros((h, w), bool)
            y0, x0 = rng.integers(5, 20), rng.integers(5, 35)
            mask[y0:y0 + 15, x0:x0 + 20] = True
            gt[mask] -= 0.1
            raw = gt.copy()
            raw[mask] = 0.0  # the sensor misses the transparent object
            rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            normals = np.broadcast_to(np.array([0, 0, -1], np.float32), (h, w, 3))
            writer.write_sample(scene_id, pid, 1, rgb, raw, gt, mask, normals, {1: np.eye(4)})
        writer.write_scene_metadata(scene_id, kind, split, [1], valid={1: [0, 1], 2: []})
    writer.finalize()
    return root


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    return _write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "data")


def _config(root, out, **kw):
    base = dict(data_root=str(root), out_dir=str(out), epochs=2, batch_size=2, image_size=SIZE,
                cameras=(1,), num_workers=0, progress=False, milestones=(1,),
                model={"hidden": 16, "num_layers": 2, "growth": 4})
    base.update(kw)
    return TrainConfig(**base)


def test_tiny_run_writes_logs_weights_and_checkpoints(tiny_root, tmp_path):
    row = train(_config(tiny_root, tmp_path / "run"))
    rows = read_log(tmp_path / "run")
    assert [r["epoch"] for r in rows] == [0, 1]
    assert rows[1]["lr"] == pytest.approx(0.2e-3)  # MultiStepLR ×0.2 after milestone 1
    assert np.isfinite(row["train_loss"]) and "eval_rmse" in row and row["eval_num_images"] == 2
    assert list((tmp_path / "run" / "tb").glob("events.out.tfevents.*"))
    model = load_dfnet(tmp_path / "run" / "best.safetensors")
    assert model.config["hidden"] == 16
    meta = json.loads((tmp_path / "run" / "last.json").read_text())["metadata"]
    assert meta["epoch"] == 1 and meta["train_config"]["batch_size"] == 2
    assert latest_checkpoint(tmp_path / "run").name == "epoch_0001"


def test_best_weights_are_an_evaluated_epochs(tiny_root, tmp_path):
    """Evaluated every 2nd epoch, 3 epochs: best.safetensors is epoch 1's (the only one scored), not
    overwritten by the unscored epoch 2; while no epoch has been scored it is the last epoch's."""
    train(_config(tiny_root, tmp_path / "run", epochs=3, eval_every=2))
    meta = json.loads((tmp_path / "run" / "best.json").read_text())["metadata"]
    assert meta["epoch"] == 1 and "eval_rmse" in meta["metrics"]
    train(_config(tiny_root, tmp_path / "blind", epochs=2, eval_every=0))
    assert json.loads((tmp_path / "blind" / "best.json").read_text())["metadata"]["epoch"] == 1
    train(_config(tiny_root, tmp_path / "late", epochs=2, eval_every=5))  # no epoch reaches a score
    assert json.loads((tmp_path / "late" / "best.json").read_text())["metadata"]["epoch"] == 1


def test_init_weights_continues_from_a_finished_run(tiny_root, tmp_path):
    train(_config(tiny_root, tmp_path / "first", epochs=1))
    start = load_dfnet(tmp_path / "first" / "last.safetensors").state_dict()
    cfg = _config(tiny_root, tmp_path / "second", epochs=1, lr=1e-12, max_steps_per_epoch=1,
                  init_weights=str(tmp_path / "first" / "last.safetensors"))
    train(cfg)
    after = load_dfnet(tmp_path / "second" / "last.safetensors").state_dict()
    conv = next(k for k in start if k.endswith("0.weight"))
    torch.testing.assert_close(after[conv], start[conv], atol=1e-6, rtol=0)  # lr≈0: the loaded weights
    fresh = _config(tiny_root, tmp_path / "third", epochs=1, lr=1e-12, max_steps_per_epoch=1)
    train(fresh)
    assert not torch.allclose(load_dfnet(tmp_path / "third" / "last.safetensors").state_dict()[conv], start[conv])
    with pytest.raises(ValueError, match="init_weights"):
        train(_config(tiny_root, tmp_path / "fourth", init_weights=str(tmp_path / "first" / "last.safetensors"),
                      model={"hidden": 8, "num_layers": 2, "growth": 4}))


class _Interrupt(Exception):
    pass


def test_resume_after_interruption_matches_uninterrupted_run(tiny_root, tmp_path):
    def interrupt(epoch, step):
        if epoch == 1 and step == 1:
            raise _Interrupt

    cfg = _config(tiny_root, tmp_path / "a", epochs=3)
    with pytest.raises(_Interrupt):
        train(cfg, step_hook=interrupt)
    assert [r["epoch"] for r in read_log(tmp_path / "a")] == [0]
    first_row = read_log(tmp_path / "a")[0]
    started = []
    train(cfg, step_hook=lambda e, s: started.append(e))
    assert started[0] == 1  # continued from the saved epoch, not from scratch
    rows = read_log(tmp_path / "a")
    assert [r["epoch"] for r in rows] == [0, 1, 2] and rows[0] == first_row
    train(_config(tiny_root, tmp_path / "b", epochs=3))
    resumed = load_dfnet(tmp_path / "a" / "last.safetensors").state_dict()
    straight = load_dfnet(tmp_path / "b" / "last.safetensors").state_dict()
    for k in straight:
        torch.testing.assert_close(resumed[k], straight[k], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("milestones, lrs", [((3,), [1e-3, 1e-3, 1e-3, 0.2e-3]),   # moved later
                                               ((1,), [1e-3, 1e-3, 0.2e-3, 0.2e-3])])  # moved into the past
def test_a_resumed_run_follows_the_configs_milestones(tiny_root, tmp_path, milestones, lrs):
    """The checkpoint's scheduler was built with milestone 10; the resumed config's milestones hold."""
    out = tmp_path / "run"
    train(_config(tiny_root, out, epochs=2, lr=1e-3, milestones=(10,)))
    train(_config(tiny_root, out, epochs=4, lr=1e-3, milestones=milestones))
    assert [r["lr"] for r in read_log(out)] == pytest.approx(lrs)


def test_config_validation_and_json():
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(data_root="x", out_dir="y", batch_size=0)
    with pytest.raises(ValueError, match="loss_region"):
        TrainConfig(data_root="x", out_dir="y", loss_region="everything")
    with pytest.raises(ValueError, match="depth_norm"):
        TrainConfig(data_root="x", out_dir="y", depth_norm="l3")
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_dict({"data_root": "x", "out_dir": "y", "lerning_rate": 1})
    cfg = TrainConfig.from_dict({"data_root": "x", "out_dir": "y", "milestones": [2, 4]})
    assert cfg.milestones == (2, 4) and cfg.lr == 1e-3 and cfg.epochs == 40 and cfg.batch_size == 32


def test_ddp_two_gloo_processes(tiny_root, tmp_path):
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(REPO / "scripts" / "train_dfnet.py"), "--data-root", str(tiny_root), "--out-dir", str(out),
           "--epochs", "1", "--batch-size", "2", "--image-size", *map(str, SIZE), "--cameras", "1",
           "--num-workers", "0", "--no-progress", "--device", "cpu",
           "--model", json.dumps({"hidden": 16, "num_layers": 2, "growth": 4})]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # torchrun and its two workers
        proc.communicate()
        raise
    assert proc.returncode == 0, stderr[-3000:]
    lines = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    assert len(lines) == 2 and lines[0]["train_loss"] == pytest.approx(lines[1]["train_loss"])  # reduced over ranks
    rows = read_log(out)
    assert [r["epoch"] for r in rows] == [0] and rows[0]["eval_num_images"] == 2
    assert (out / "last.safetensors").is_file()


def test_eval_script_prints_table_row_and_writes_error_maps(tiny_root, tmp_path, capsys):
    from transcg.model import DFNet
    from transcg.weights_io import save_weights

    torch.manual_seed(0)
    weights = tmp_path / "w.safetensors"
    save_weights(DFNet(hidden=16, num_layers=2, growth=4), weights)
    load_script("eval_dfnet").main(["--weights", str(weights), "--data-root", str(tiny_root), "--cameras", "1",
                 "--image-size", *map(str, SIZE), "--error-maps", str(tmp_path / "maps"), "--num", "1",
                 "--precision", "fp32", "--markdown"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "D435 (test split, 2 images, transparent mask)"
    assert lines[1].split()[:4] == ["method", "RMSE", "REL", "MAE"]
    assert [ln.split()[0] for ln in lines[2:5]] == ["raw", "inpainting", "DFNet"]
    results = json.loads(lines[-1])["results"]
    assert set(results) == {"raw", "inpaint", "dfnet"} and set(results["dfnet"]) == {"D435", "all"}
    dfnet, raw = results["dfnet"]["all"], results["raw"]["all"]
    assert dfnet["num_images"] == 2 and dfnet["params"] == 70809 and dfnet["size_mb"] > 0
    assert 0 <= dfnet["delta_1.25"] <= 100 and dfnet["ms_per_image"] > 0
    # the sensor misses every mask pixel: raw depth is 0 there, so it fails every δ and its MAE is the depth
    assert raw["delta_1.25"] == 0 and raw["mae"] == pytest.approx(0.7, abs=0.1)
    inpaint = results["inpaint"]["all"]
    assert inpaint["delta_1.25"] > 90 and inpaint["mae"] < raw["mae"]  # filled from the plane around the box
    maps = sorted((tmp_path / "maps").glob("*.png"))
    assert len(maps) == 1
    import cv2

    assert cv2.imread(str(maps[0])).shape == (SIZE[1], 5 * SIZE[0], 3)


def test_validation_split_is_held_out_training_scenes(tiny_root):
    from transcg.training_data import TransCGDataset, validation_scenes

    held = validation_scenes(tiny_root, 0.1)
    assert held == validation_scenes(tiny_root, 0.1) and len(held) == 1  # deterministic; 1 of 2 isolated
    kw = dict(cameras=(1,), image_size=SIZE, val_fraction=0.1)
    train_ids = {s[0] for s in TransCGDataset(tiny_root, "train", **kw).samples}
    val_ids = {s[0] for s in TransCGDataset(tiny_root, "val", **kw).samples}
    test_ids = {s[0] for s in TransCGDataset(tiny_root, "test", **kw).samples}
    assert val_ids == set(held) and not (val_ids & train_ids) and not (val_ids & test_ids)
    assert train_ids | val_ids == {1, 2, 4} and test_ids == {3}
    assert len({s[0] for s in TransCGDataset(tiny_root, "train", cameras=(1,), image_size=SIZE).samples}) == 3
    with pytest.raises(ValueError, match="val_fraction"):
        TransCGDataset(tiny_root, "val", cameras=(1,))


def test_random_crop_keeps_the_geometry(tiny_root):
    """A crop pixel back-projects to the same 3-D point as the full-image pixel it came from."""
    from transcg.training_data import TransCGDataset

    full = TransCGDataset(tiny_root, "train", cameras=(1,), image_size=SIZE, augment=False)[0]
    crop = TransCGDataset(tiny_root, "train", cameras=(1,), image_size=SIZE, augment=False, crop_size=(32, 16))[0]
    assert crop["depth_gt"].shape == (16, 32) and crop["rgb"].shape == (3, 16, 32)
    x0, y0 = int(full["cx"] - crop["cx"]), int(full["cy"] - crop["cy"])
    assert 0 <= x0 <= SIZE[0] - 32 and 0 <= y0 <= SIZE[1] - 16
    torch.testing.assert_close(crop["depth_gt"], full["depth_gt"][y0:y0 + 16, x0:x0 + 32])
    assert bool(crop["depth_gt_mask"].any())  # this seeded draw is a mask-centred crop
    with pytest.raises(ValueError, match="multiples of 16"):
        TransCGDataset(tiny_root, "train", cameras=(1,), image_size=SIZE, crop_size=(30, 16))


def test_decoded_cache_gives_the_same_samples(tiny_root, tmp_path):
    from transcg.training_data import TransCGDataset

    plain = TransCGDataset(tiny_root, "train", cameras=(1,), image_size=SIZE, seed=5)
    cached = TransCGDataset(tiny_root, "train", cameras=(1,), image_size=SIZE, seed=5, cache_dir=tmp_path / "c")
    assert cached.prepare_cache(progress=False) == len(plain)
    assert len(list((tmp_path / "c").rglob("*.npz"))) == len(plain)
    for i in range(len(plain)):
        a, b = plain[i], cached[i]
        for key in a:
            torch.testing.assert_close(a[key], b[key], msg=key)


def test_cpu_training_options_run_and_learn(tiny_root, tmp_path):
    """Crops + the 'auto' precision (bf16 autocast where native) + NHWC: the loss falls."""
    out = tmp_path / "run"
    row = train(_config(tiny_root, out, epochs=6, crop_size=(32, 32), precision="auto", channels_last=True,
                        cache_dir=str(tmp_path / "cache"), lr=3e-3, augment=False, milestones=(5,)))
    rows = read_log(out)
    assert rows[-1]["train_loss"] < rows[0]["train_loss"]
    assert row["eval_num_images"] == 2  # validation at the full working size


def test_fp32_training_fallback_without_bf16(tiny_root, tmp_path, without_fast_cpu_paths):
    from transcg.train import StepRunner

    config = _config(tiny_root, tmp_path / "run", epochs=1, precision="auto")
    assert StepRunner.from_config(config, torch.device("cpu")).precision == "fp32"
    from transcg.cpu import UnsupportedPrecisionError

    with pytest.raises(UnsupportedPrecisionError):
        StepRunner.from_config(_config(tiny_root, tmp_path / "run", precision="bf16"), torch.device("cpu"))


def test_validation_scenes_stay_put_as_the_dataset_grows(monkeypatch):
    """Indexing more scenes never moves a training scene into validation (no leakage on resume)."""
    from transcg import training_data as data

    def held_with(n_train):
        monkeypatch.setattr(data, "read_metadata", lambda root: {"train": list(range(1, n_train + 1))})
        return set(data.validation_scenes("unused", 0.1))

    small, large = held_with(20), held_with(60)
    assert small and small <= large  # earlier validation scenes remain validation scenes
    assert not (large - small) & set(range(1, 21))  # no earlier training scene became validation
    assert 2 <= len(large) <= 14  # about 10 % of 60


def test_direct_weights_start_a_residual_dfnet_with_the_last_layer_zeroed(tiny_root, tmp_path):
    train(_config(tiny_root, tmp_path / "direct", epochs=1))
    direct = load_dfnet(tmp_path / "direct" / "last.safetensors").state_dict()
    residual_model = {"hidden": 16, "num_layers": 2, "growth": 4, "residual": True}
    train(_config(tiny_root, tmp_path / "residual", epochs=1, lr=1e-12, max_steps_per_epoch=1,
                  init_weights=str(tmp_path / "direct" / "last.safetensors"), model=residual_model,
                  loss_region="all"))
    net = load_dfnet(tmp_path / "residual" / "last.safetensors")
    assert net.residual and net.config["residual"]
    after = net.state_dict()
    assert after["head.1.weight"].abs().max() < 1e-6 and after["head.1.bias"].abs().max() < 1e-6
    conv = next(k for k in direct if k.endswith("0.weight") and not k.startswith("head"))
    torch.testing.assert_close(after[conv], direct[conv], atol=1e-6, rtol=0)


def test_extra_data_roots_join_training_and_validation(tiny_root, tmp_path):
    """A second generation (another seed) adds its train and validation scenes; the test split
    stays data_root's; each root keeps its own decoded cache."""
    from transcg.train import _datasets
    from transcg.training_data import TransCGDataset

    second = _write_tiny_dataset(tmp_path / "second", seed=1)
    config = _config(tiny_root, tmp_path / "run", extra_data_roots=(str(second),), cache_dir=str(tmp_path / "c"))
    kw = dict(cameras=(1,), image_size=SIZE, val_fraction=0.1)
    train_set, val_set = _datasets(config)
    assert len(train_set) == len(TransCGDataset(tiny_root, "train", **kw)) + len(TransCGDataset(second, "train", **kw))
    assert len(val_set) == 2 * len(TransCGDataset(tiny_root, "val", **kw))
    last = TransCGDataset(second, "train", **kw)
    torch.testing.assert_close(train_set[len(train_set) - 1]["depth_gt"], last[len(last) - 1]["depth_gt"])
    assert (tmp_path / "c" / "second").is_dir()
    _, test_set = _datasets(dataclasses.replace(config, eval_split="test"))
    assert len(test_set) == len(TransCGDataset(tiny_root, "test", **kw))
    train_set.set_epoch(3)
    assert all(part.epoch == 3 for part in train_set.datasets)
    row = train(config)
    assert row["eval_num_images"] == len(val_set)
    with pytest.raises(ValueError, match="different folders"):
        _config(tiny_root, tmp_path / "x", extra_data_roots=(str(tiny_root),))


def test_gated_height_variant_trains_resumes_and_loads(tiny_root, tmp_path):
    from transcg.gated_dfnet import GatedHeightDFNet

    config = _config(tiny_root, tmp_path / "v", variant={"target": "height", "h_max_m": 0.2},
                     mask_bce_weight=0.1, prediction_weight=1.0, crop_size=(32, 32), loss_region="all", epochs=1)
    row = train(config)
    assert row["train_loss_mask"] > 0 and row["train_loss_prediction"] > 0 and np.isfinite(row["eval_rmse"])
    net = load_dfnet(tmp_path / "v" / "best.safetensors")
    assert isinstance(net, GatedHeightDFNet) and net.settings.hidden == 16 and net.settings.h_max_m == 0.2
    train(dataclasses.replace(config, epochs=2))  # resumes from epoch 0's checkpoint
    assert [r["epoch"] for r in read_log(tmp_path / "v")] == [0, 1]
    with pytest.raises(ValueError, match="target"):
        _config(tiny_root, tmp_path / "x", variant={"target": "disparity"})
    # the same network reading heights starts from every layer of these weights, its head included
    start = load_dfnet(tmp_path / "v" / "last.safetensors").state_dict()
    train(dataclasses.replace(config, out_dir=str(tmp_path / "h"), epochs=1, lr=1e-12, max_steps_per_epoch=1,
                              init_weights=str(tmp_path / "v" / "last.safetensors"),
                              variant={"target": "height", "h_max_m": 0.2, "backbone_input": "height"}))
    heights = load_dfnet(tmp_path / "h" / "last.safetensors")
    assert heights.settings.backbone_input == "height"
    for key in ("backbone.stem.0.weight", "backbone.head.1.weight", "backbone.head.1.bias"):
        torch.testing.assert_close(heights.state_dict()[key], start[key], atol=1e-6, rtol=0)
    # another variant's weights (another height bound) are refused, not half-loaded
    with pytest.raises(ValueError, match="holds GatedHeightDFNet"):
        train(dataclasses.replace(config, out_dir=str(tmp_path / "o"), epochs=1,
                                  init_weights=str(tmp_path / "v" / "last.safetensors"),
                                  variant={"target": "height", "h_max_m": 0.3, "backbone_input": "height"}))


def test_dfnet_weights_start_a_variant_run(tiny_root, tmp_path):
    train(_config(tiny_root, tmp_path / "direct", epochs=1))
    direct = load_dfnet(tmp_path / "direct" / "last.safetensors").state_dict()
    train(_config(tiny_root, tmp_path / "gated", epochs=1, lr=1e-12, max_steps_per_epoch=1,
                  init_weights=str(tmp_path / "direct" / "last.safetensors"), variant={"target": "residual"}))
    after = load_dfnet(tmp_path / "gated" / "last.safetensors").backbone.state_dict()
    conv = next(k for k in direct if k.endswith("0.weight") and not k.startswith("head"))
    torch.testing.assert_close(after[conv], direct[conv], atol=1e-6, rtol=0)
    assert after["head.1.weight"].shape[0] == 2  # prediction and gate


def test_samples_carry_the_table_plane_of_the_whole_image_and_crops_follow_the_mask(tiny_root):
    from transcg.training_data import TransCGDataset

    kw = dict(cameras=(1,), image_size=SIZE, with_plane=True)
    whole, cropped = TransCGDataset(tiny_root, "train", **kw), TransCGDataset(tiny_root, "train", crop_size=(32, 32),
                                                                               mask_crop_prob=1.0, **kw)
    for i in range(len(whole)):
        a, b = whole[i], cropped[i]
        assert a["plane"].shape == (4,) and a["plane_ok"].dtype == torch.bool
        torch.testing.assert_close(a["plane"], b["plane"])  # fitted before the crop
        assert b["depth_gt_mask"][16, 16] or b["depth_gt_mask"].any()  # centred on the glass (clamped at borders)
    assert "plane" not in TransCGDataset(tiny_root, "train", cameras=(1,), image_size=SIZE)[0]
    with pytest.raises(ValueError, match="mask_crop_prob"):
        TransCGDataset(tiny_root, "train", cameras=(1,), image_size=SIZE, mask_crop_prob=1.5)


def _running_stats(model) -> dict:
    return {k: v for k, v in model.state_dict().items() if "running_" in k}


def test_saved_weights_carry_batchnorm_statistics_of_full_frames(tiny_root, tmp_path):
    """Trained on crops, the saved weights' BatchNorm statistics are the calibration frames': computing
    them again on those frames changes nothing, and they are not the crop batches' running averages."""
    from transcg.train import calibration_set, recalibrate

    config = _config(tiny_root, tmp_path / "precise", epochs=1, crop_size=(32, 32), bn_recalibration_frames=3)
    assert train(config)["bn_frames"] == 3
    saved = load_dfnet(tmp_path / "precise" / "last.safetensors")
    again = load_dfnet(tmp_path / "precise" / "last.safetensors")
    assert recalibrate(again, calibration_set(config), torch.device("cpu"), 2) == 3
    for name, value in _running_stats(saved).items():
        torch.testing.assert_close(_running_stats(again)[name], value, atol=1e-4, rtol=1e-3)  # NHWC vs NCHW sums
    train(dataclasses.replace(config, out_dir=str(tmp_path / "crops"), bn_recalibration_frames=0))
    crops = _running_stats(load_dfnet(tmp_path / "crops" / "last.safetensors"))
    mean = next(k for k in crops if k.endswith("running_mean"))
    assert (crops[mean] - _running_stats(saved)[mean]).abs().max() > 1e-2
    with pytest.raises(ValueError, match="bn_recalibration_frames"):
        _config(tiny_root, tmp_path / "x", bn_recalibration_frames=-1)


@pytest.mark.parametrize("change, best_epoch", [("rule", 1), ("more data", 1), ("none", 0)])
def test_a_best_scored_another_way_is_rescored_on_resume(tiny_root, tmp_path, change, best_epoch):
    """A checkpoint whose best was scored another way (before BatchNorm recalibration: no ``best_rule``;
    or on fewer datasets' validation scenes) rescores the best from the next evaluation; resumed as
    it was run, it keeps its best."""
    out = tmp_path / "run"
    train(_config(tiny_root, out, epochs=1))
    state_path = latest_checkpoint(out) / "state.pt"
    state = torch.load(state_path, weights_only=False)
    state["extra"] = {**state["extra"], "best_rmse": 0.0}  # unbeatable: only a reset replaces it
    if change == "rule":
        del state["extra"]["best_rule"]
    torch.save(state, state_path)
    extra = (str(_write_tiny_dataset(tmp_path / "more", seed=1)),) if change == "more data" else ()
    train(_config(tiny_root, out, epochs=2, extra_data_roots=extra))
    assert json.loads((out / "best.json").read_text())["metadata"]["epoch"] == best_epoch


def test_recalibrate_script_changes_only_the_batchnorm_statistics(tiny_root, tmp_path, capsys):
    train(_config(tiny_root, tmp_path / "run", epochs=1, crop_size=(32, 32), bn_recalibration_frames=0))
    source, out = tmp_path / "run" / "last.safetensors", tmp_path / "precise.safetensors"
    load_script("recalibrate_bn").main(["--weights", str(source), "--out", str(out), "--frames", "3"])
    assert "3 frames" in capsys.readouterr().out
    before, after = load_dfnet(source).state_dict(), load_dfnet(out).state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.endswith(("running_mean", "running_var", "num_batches_tracked")) for k in changed)
    meta = json.loads(out.with_suffix(".json").read_text())["metadata"]
    assert meta["bn_recalibration"]["frames"] == 3 and meta["epoch"] == 0  # the source's metadata kept


@pytest.mark.parametrize("name", ["standing_job.json", "standing_finetune.json", "standing_height.json", "standing_d435.json"])
def test_the_standing_jobs_configs_are_valid_train_configs(name):
    """The standing job's configs are read only by a detached background job: a key that TrainConfig
    does not know, or a value it refuses, would otherwise surface hours later in its job.log; a
    backbone that does not fit its init_weights, at its first epoch."""
    values = json.loads((Path(__file__).parents[1] / "scripts" / name).read_text())
    config = TrainConfig.from_dict({**values, "data_root": "data/standing-trials", "out_dir": "runs/standing"})
    assert config.variant_config().gate and config.needs_plane()
    assert config.loss_config().front_weight == values.get("front_weight", 1.0)
    if config.init_weights is not None:
        from transcg.weights_io import load_dfnet

        start = load_dfnet(Path(__file__).parents[1] / config.init_weights)
        size = {k: start.config[k] for k in ("hidden", "num_layers", "growth")}
        assert size == {k: getattr(config.variant_config(), k) for k in size}


def test_training_lineage_counts_every_run_a_weights_file_continues(tmp_path):
    """A fine-tune of a run that started from packaged weights: three stages, each run counted up to
    the epoch that was kept (later epochs are another branch), the packaged start by its card."""
    from transcg.model import DFNet
    from transcg.train_log import lineage_totals, training_lineage, write_log
    from transcg.weights_io import save_weights

    net = DFNet(hidden=16, num_layers=2, growth=4)
    start = tmp_path / "packaged.safetensors"
    save_weights(net, start, metadata={"card": {"training": {"epochs_run": 10, "optimizer_steps": 100,
                                                             "wall_hours": 1.0}}})
    for run, epochs, keep, init in (("a", 5, 2, "moved/dfnet.safetensors"), ("b", 2, 1, str(tmp_path / "a" / "best.safetensors"))):
        out = tmp_path / run
        out.mkdir()
        write_log(out, [{"epoch": e, "steps": 10 if run == "a" else 5, "time_s": 360.0} for e in range(epochs)])
        save_weights(net, out / "best.safetensors",
                     metadata={"epoch": keep, "train_config": {"out_dir": str(out), "init_weights": init}})
    with pytest.raises(ValueError, match="moved/dfnet.safetensors does not exist"):
        training_lineage(tmp_path / "b" / "best.safetensors")
    stages = training_lineage(tmp_path / "b" / "best.safetensors", renamed={"moved/dfnet.safetensors": start})
    assert [s["weights"] for s in stages] == [str(start), str(tmp_path / "a" / "best.safetensors"),
                                              str(tmp_path / "b" / "best.safetensors")]
    assert [(s.get("epochs"), s.get("optimizer_steps"), s.get("wall_hours")) for s in stages[1:]] == [(3, 30, 0.3),
                                                                                                      (2, 10, 0.2)]
    assert lineage_totals(stages) == {"epochs": 15, "optimizer_steps": 140, "wall_hours": 1.5}
    (tmp_path / "a" / "log.csv").unlink()  # a stage whose log is gone cannot be counted: an error, not 0
    with pytest.raises(ValueError, match="log.csv is gone"):
        training_lineage(tmp_path / "b" / "best.safetensors", renamed={"moved/dfnet.safetensors": start})


def test_a_shipped_start_counts_its_whole_lineage_not_its_last_run():
    """Continuing a network shipped from a chain of runs: its card's ``total`` is what it cost; its
    ``epochs_run``/``optimizer_steps``/``wall_hours`` are only its last run's."""
    from transcg.train_log import lineage_totals

    shipped = {"epochs_run": 8, "optimizer_steps": 200, "wall_hours": 0.66,
               "total": {"epochs": 275, "optimizer_steps": 4814, "wall_hours": 12.73}}
    stages = [{"weights": "dfnet.safetensors", "card_training": shipped},
              {"weights": "run/best.safetensors", "epochs": 3, "optimizer_steps": 75, "wall_hours": 0.25}]
    assert lineage_totals(stages) == {"epochs": 278, "optimizer_steps": 4889, "wall_hours": 12.98}


def test_training_lineage_reads_a_moved_run_from_run_dir(tmp_path):
    """A run directory moved after training: its recorded out_dir is gone, ``run_dir`` says where it is."""
    from transcg.model import DFNet
    from transcg.train_log import training_lineage, write_log
    from transcg.weights_io import save_weights

    moved = tmp_path / "moved-run"
    moved.mkdir()
    write_log(moved, [{"epoch": e, "steps": 7, "time_s": 36.0} for e in range(4)])
    save_weights(DFNet(hidden=16, num_layers=2, growth=4), moved / "best.safetensors",
                 metadata={"epoch": 2, "train_config": {"out_dir": str(tmp_path / "run"), "init_weights": None}})
    with pytest.raises(ValueError, match="log.csv is gone"):
        training_lineage(moved / "best.safetensors")
    (stage,) = training_lineage(moved / "best.safetensors", run_dir=moved)
    assert (stage["run"], stage["epochs"], stage["optimizer_steps"], stage["wall_hours"]) == (str(moved), 3, 21, 0.03)
