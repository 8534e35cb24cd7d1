"""TransCG layout: writer/reader round trip, official-loader compatibility, errors, torch Dataset."""

import json

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from transcg.training_data import Augmentation, TransCGDataset, augment
from transcg.layout import DatasetFormatError, read_intrinsics, read_metadata, read_sample, sample_index
from transcg.layout_writer import DatasetWriter
from transcg.geometry import D435, L515

W, H = 64, 48


def make_views(rng, scene_type="cluttered", empty_mask=False):
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    gt = rng.uniform(0.4, 1.4, (H, W)).astype(np.float32)
    mask = np.zeros((H, W), bool)
    if not empty_mask:
        mask[10:30, 20:40] = True
    raw = np.where(mask, 0.0, gt).astype(np.float32)
    normals = np.zeros((H, W, 3), np.float32)
    normals[..., 2] = -1.0
    return rgb, raw, gt, mask, normals


def write_dataset(root, scenes=(("isolated", "train"), ("cluttered", "train"), ("cluttered", "test")), pids=(0, 1, 2),
                  empty_mask_scene=None):
    rng = np.random.default_rng(0)
    T_camera2_camera1 = np.eye(4)
    T_camera2_camera1[0, 3] = -0.07  # the L515's poses are the D435's (pose/) seen from 7 cm to the right
    writer = DatasetWriter(root, image_size=(W, H), T_camera2_camera1=T_camera2_camera1)
    written = {}
    for scene_id, (scene_type, split) in enumerate(scenes, start=1):
        for pid in pids:
            for camera in (1, 2):
                views = make_views(rng, empty_mask=(scene_id == empty_mask_scene))
                pose = np.eye(4)
                pose[:3, 3] = [0.01 * pid, 0.0, 0.8]
                writer.write_sample(scene_id, pid, camera, *views, poses={7: pose})
                written[(scene_id, pid, camera)] = views
        # the D435 lost perspective 2, as the data verification would drop a blurry frame
        writer.write_scene_metadata(scene_id, scene_type, split, [7], valid={1: [0, 1], 2: list(pids)})
    writer.finalize(perspective_num=len(pids))
    return written


def test_round_trip(tmp_path):
    written = write_dataset(tmp_path)
    for (scene_id, pid, camera), (rgb, raw, gt, mask, normals) in written.items():
        s = read_sample(tmp_path, scene_id, pid, camera)
        scale = (D435 if camera == 1 else L515).depth_scale
        np.testing.assert_array_equal(s.rgb, rgb)
        np.testing.assert_allclose(s.depth_gt_m, gt, atol=0.5 / scale + 1e-7)
        np.testing.assert_allclose(s.depth_m, raw, atol=0.5 / scale + 1e-7)
        np.testing.assert_array_equal(s.mask, mask)
        np.testing.assert_allclose(s.normals, normals, atol=1.01 / 255)  # half a quantisation step of 2/255
        assert s.poses[7][2, 3] == 0.8
    meta = read_metadata(tmp_path)
    assert meta["total_scenes"] == 3 and meta["train"] == [1, 2] and meta["test"] == [3]
    assert meta["train_samples"] == 2 * (2 + 3) and meta["test_samples"] == 2 + 3
    np.testing.assert_allclose(read_intrinsics(tmp_path, 1), D435.scaled_K(W, H))


def test_readable_by_code_written_for_the_real_dataset(tmp_path):
    """Mimics the official loader: PIL reads, ×1000/×4000 scales, `camIntrinsics-*.npy`, count check."""
    write_dataset(tmp_path)
    meta = json.loads((tmp_path / "metadata.json").read_text())
    samples = []
    for scene_id in meta["train"]:
        scene = json.loads((tmp_path / f"scene{scene_id}" / "metadata.json").read_text())
        assert scene["split"] == "train"
        samples += [(scene_id, p, 1) for p in scene["D435_valid_perspective_list"]]
        samples += [(scene_id, p, 2) for p in scene["L515_valid_perspective_list"]]
    assert len(samples) == meta["train_samples"]
    for c, name in ((1, "D435"), (2, "L515")):
        assert np.load(tmp_path / "camera_intrinsics" / f"camIntrinsics-{name}.npy").shape == (3, 3)
        assert (tmp_path / "camera_intrinsics" / f"{c}-camIntrinsics-{name}.npy").exists()
    scene_id, pid, c = samples[-1]
    folder = tmp_path / f"scene{scene_id}" / str(pid)
    depth_gt = np.array(Image.open(folder / f"depth{c}-gt.png"), dtype=np.float32) / (1000 if c == 1 else 4000)
    assert 0.39 < depth_gt.min() and depth_gt.max() < 1.41
    assert np.array(Image.open(folder / f"rgb{c}.png")).shape == (H, W, 3)
    mask = np.array(Image.open(folder / f"depth{c}-gt-mask.png"), dtype=np.uint8).astype(bool)
    assert mask[20, 30] and not mask[0, 0]


def test_reader_accepts_real_dataset_conventions(tmp_path):
    """The released dataset: 1280×720 intrinsics with a numeric prefix only, no `image_size` key."""
    write_dataset(tmp_path)
    for name in ("D435", "L515"):
        (tmp_path / "camera_intrinsics" / f"camIntrinsics-{name}.npy").unlink()
    np.save(tmp_path / "camera_intrinsics" / "1-camIntrinsics-D435.npy", D435.K)
    meta = json.loads((tmp_path / "metadata.json").read_text())
    del meta["image_size"]
    (tmp_path / "metadata.json").write_text(json.dumps(meta))
    ds = TransCGDataset(tmp_path, "train", cameras=(1,), image_size=(320, 240), augment=False)
    assert float(ds[0]["fx"]) == pytest.approx(D435.fx * 320 / 1280)


def test_errors_name_the_file(tmp_path):
    write_dataset(tmp_path)
    folder = tmp_path / "scene1" / "0"
    (folder / "depth1-gt-sn.png").unlink()
    with pytest.raises(DatasetFormatError, match="depth1-gt-sn.png"):
        read_sample(tmp_path, 1, 0, 1)
    # a depth PNG saved as 8-bit
    cv2.imwrite(str(folder / "depth2.png"), np.zeros((H, W), np.uint8))
    with pytest.raises(DatasetFormatError, match="depth2.png.*uint16"):
        read_sample(tmp_path, 1, 0, 2)
    # a D435 ground truth written at the L515's scale (×4000): 4× too far
    gt = read_sample(tmp_path, 1, 1, 1).depth_gt_m
    cv2.imwrite(str(tmp_path / "scene1" / "1" / "depth1-gt.png"), np.round(gt * 4000 * 4).astype(np.uint16))
    with pytest.raises(DatasetFormatError, match="depth1-gt.png.*implausible"):
        read_sample(tmp_path, 1, 1, 1)
    # a sample size that disagrees with the RGB
    cv2.imwrite(str(tmp_path / "scene2" / "0" / "depth1-gt-mask.png"), np.zeros((H // 2, W), np.uint8))
    with pytest.raises(DatasetFormatError, match="mask"):
        read_sample(tmp_path, 2, 0, 1)


def test_count_mismatch_and_gaps_are_reported(tmp_path):
    write_dataset(tmp_path)
    meta = json.loads((tmp_path / "metadata.json").read_text())
    meta["train_samples"] += 1
    (tmp_path / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetFormatError, match="train samples"):
        sample_index(tmp_path, "train")
    (tmp_path / "scene2" / "metadata.json").unlink()
    with pytest.raises(DatasetFormatError, match="without gaps"):
        DatasetWriter(tmp_path, image_size=(W, H)).finalize()


def test_writer_rejects_bad_input(tmp_path):
    writer = DatasetWriter(tmp_path, image_size=(W, H))
    rgb, raw, gt, mask, normals = make_views(np.random.default_rng(1))
    with pytest.raises(ValueError, match="NaN"):
        writer.write_sample(1, 0, 1, rgb, np.full((H, W), np.nan, np.float32), gt, mask, normals, {})
    with pytest.raises(ValueError, match=r"\[0, 16.38\]"):  # millimetres passed for the L515
        writer.write_sample(1, 0, 2, rgb, raw, gt * 1000, mask, normals, {})
    with pytest.raises(TypeError, match="uint8"):
        writer.write_sample(1, 0, 1, rgb.astype(np.float32), raw, gt, mask, normals, {})
    with pytest.raises(ValueError, match="shape"):
        writer.write_sample(1, 0, 1, rgb[:10], raw, gt, mask, normals, {})
    assert not (tmp_path / "scene1" / "0" / "rgb1.png").exists()


def test_dataset_preprocessing(tmp_path):
    write_dataset(tmp_path, empty_mask_scene=1)
    ds = TransCGDataset(tmp_path, "train", image_size=(32, 24), depth_min=0.5, depth_max=1.2, augment=False)
    assert len(ds) == 2 * (2 + 3)
    item = ds[0]
    assert item["rgb"].shape == (3, 24, 32) and item["rgb"].dtype == torch.float32
    assert 0.0 <= item["rgb"].min() and item["rgb"].max() <= 1.0
    d = item["depth_gt"]
    assert ((d == 0) | ((d >= 0.5) & (d <= 1.2))).all() and (d == 0).any()
    assert torch.equal(item["zero_mask"], d > 0)
    # scene 1 is isolated with an empty mask: the loss covers all valid ground truth
    assert not item["scene_mask"] and not item["depth_gt_mask"].any()
    assert torch.equal(item["loss_mask"], item["zero_mask"])
    cluttered = ds[len(ds) - 1]
    assert cluttered["scene_mask"]
    assert torch.equal(cluttered["loss_mask"], cluttered["depth_gt_mask"] & cluttered["zero_mask"])
    assert float(item["fx"]) == pytest.approx(D435.fx * 32 / 1280, rel=1e-5)
    assert len(TransCGDataset(tmp_path, "train", cameras=(2,), scene_types=("cluttered",))) == 3


def test_augmentation_is_seeded_and_geometric(tmp_path):
    write_dataset(tmp_path)
    a = TransCGDataset(tmp_path, "train", image_size=(32, 24), seed=3)
    b = TransCGDataset(tmp_path, "train", image_size=(32, 24), seed=3)
    for key in ("rgb", "depth_gt", "loss_mask", "cx"):
        assert torch.equal(a[4][key], b[4][key])
    a.set_epoch(1)
    assert not torch.equal(a[4]["rgb"], b[4]["rgb"])
    assert TransCGDataset(tmp_path, "test", image_size=(32, 24)).augmentation is None


def test_flip_mirrors_the_principal_point():
    depth = np.arange(12, dtype=np.float32).reshape(3, 4) + 1
    maps = {"rgb": np.zeros((3, 4, 3), np.uint8), "depth": depth, "depth_gt": depth, "mask": depth > 5}
    K = np.array([[10.0, 0, 1.0], [0, 10.0, 0.5], [0, 0, 1]])
    only_hflip = Augmentation(flip_prob=1.0, rotation_deg=0.0, color_prob=0.0)

    class FirstFlipOnly:  # rng whose first draw flips left-right and second does not flip up-down
        draws = iter([0.0, 0.0, 1.0])

        def random(self):
            return next(self.draws)

    out, K2 = augment(maps, K, FirstFlipOnly(), only_hflip)
    np.testing.assert_array_equal(out["depth"], depth[:, ::-1])
    assert K2[0, 2] == 4 - 1 - 1.0 and K2[1, 2] == 0.5
    # a point's ray direction is mirrored in x: pixel u in the flipped image sees what u' = W-1-u saw
    u = 0
    x_flipped = (u - K2[0, 2]) / K2[0, 0]
    x_orig = ((4 - 1 - u) - K[0, 2]) / K[0, 0]
    assert x_flipped == pytest.approx(-x_orig)


def test_loss_region_all_covers_every_valid_pixel_of_cluttered_scenes(tmp_path):
    write_dataset(tmp_path)
    official = TransCGDataset(tmp_path, "train", image_size=(32, 24), augment=False)
    everywhere = TransCGDataset(tmp_path, "train", image_size=(32, 24), augment=False, loss_region="all")
    cluttered = len(official) - 1
    assert official[cluttered]["scene_mask"] and everywhere[cluttered]["scene_mask"]
    assert torch.equal(everywhere[cluttered]["loss_mask"], everywhere[cluttered]["zero_mask"])
    assert official[cluttered]["loss_mask"].sum() < everywhere[cluttered]["loss_mask"].sum()
    assert torch.equal(official[0]["loss_mask"], everywhere[0]["loss_mask"])  # isolated: the same
    with pytest.raises(ValueError, match="loss_region"):
        TransCGDataset(tmp_path, "train", loss_region="mask")


def test_metric_region_all_scores_the_pixels_outside_the_mask(tmp_path):
    from transcg.evaluate import EvalConfig, evaluate_predictor

    write_dataset(tmp_path)  # raw depth = ground truth outside the mask, missing inside it

    def raw(rgb, depth):
        return depth

    size = (W, H)
    on_mask = evaluate_predictor(raw, EvalConfig(str(tmp_path), image_size=size, depth_min=0.3))["all"]
    on_all = evaluate_predictor(raw, EvalConfig(str(tmp_path), image_size=size, depth_min=0.3, region="all"))["all"]
    assert on_mask["delta_1.25"] == 0.0
    mask_share = 20 * 20 / (W * H)
    assert on_all["delta_1.05"] == pytest.approx(100 * (1 - mask_share), abs=0.5)
    with pytest.raises(ValueError, match="region"):
        EvalConfig(str(tmp_path), region="table")
