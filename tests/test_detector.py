"""The detector network: shapes, decoding, weights round trip, BN folding, training lowers the loss."""

from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import requires_bf16
from grasping.label_cache import GraspTrainingSet, build_scene_labels, collate, make_view_sample, save_view_sample
from grasping.detector import DetectorConfig, GraspDetector, GraspNetBaseline, decode, fast_detector
from grasping.labels import LabelConfig
from grasping.pointcloud import CloudConfig
from grasping.synthetic import default_camera, demo_scene, render_depth
from grasping.train import DetectorTrainConfig, train_detector, train_step


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One intra-op thread: on a shared, loaded 2-core machine two spinning threads run ~100× slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    """Two synthetic views of one labelled scene in the training-cache layout."""
    root = tmp_path_factory.mktemp("grasp_data")
    objects = demo_scene()
    labels = build_scene_labels(objects, root / "labels", LabelConfig(min_points=16, max_points=16))
    labels.save(root / "scenes" / "s0.npz")
    for v, elevation in enumerate((50.0, 65.0)):
        K, T = default_camera((320, 180), elevation_deg=elevation)
        depth, ids = render_depth(objects, K, T, (320, 180))
        sample = make_view_sample(labels, depth, K, ids, T, CloudConfig(num_points=1024), seed=v)
        save_view_sample(sample, root / "views" / f"s0__{v}.npz")
    return root


def _cloud(seed=0, n=1024):
    rng = np.random.default_rng(seed)
    return torch.from_numpy(rng.uniform([-0.2, -0.2, 0.5], [0.2, 0.2, 0.8], (n, 3)).astype(np.float32))[None]


def test_forward_shapes_and_decode():
    torch.manual_seed(0)
    cfg = DetectorConfig.tiny()
    model = GraspNetBaseline(cfg).eval()
    with torch.no_grad():
        out = model(_cloud())
    s, a, d = cfg.num_seeds, cfg.num_angles, len(cfg.depths)
    assert out["objectness"].shape == (1, s, 2) and out["view_scores"].shape == (1, s, 300)
    assert out["angle_scores"].shape == (1, s, d, a) and out["tolerances"].shape == (1, s, d, a)
    g = decode(out, cfg, objectness_only=False)[0]
    assert len(g) == s
    R = g.rotations
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-5)
    assert np.all((g.widths >= 0) & (g.widths <= 0.1)) and set(np.round(g.depths, 3)) <= {0.01, 0.02, 0.03, 0.04}


def test_fold_batchnorm_matches_eval():
    torch.manual_seed(1)
    model = GraspNetBaseline(DetectorConfig.tiny())
    with torch.no_grad():
        model.train()(_cloud(1))  # non-trivial running statistics
        model.eval()
        a, b = model(_cloud(2)), fast_detector(model)(_cloud(2))
    for key in ("objectness", "view_scores", "angle_scores", "widths", "tolerances"):
        assert torch.allclose(a[key], b[key], atol=1e-4), key


def test_save_load_round_trip(tmp_path):
    torch.manual_seed(2)
    det = GraspDetector(GraspNetBaseline(DetectorConfig.tiny()), device="cpu", collision=False)
    det.save(tmp_path / "w.safetensors")
    back = GraspDetector.load(tmp_path / "w.safetensors", device="cpu", collision=False)
    assert back.config == det.config
    points = _cloud(3)[0].numpy()
    assert np.array_equal(det.detect(points).array, back.detect(points).array)
    with pytest.raises(FileNotFoundError):
        GraspDetector.load(tmp_path / "missing.safetensors")


def test_training_steps_lower_the_loss(data_root):
    torch.manual_seed(0)
    dataset = GraspTrainingSet(data_root)
    batch = collate([dataset[0], dataset[1]])
    assert batch["codes"].shape[1:] == (3600, 4) and (batch["label_index"] >= 0).any()
    model = GraspNetBaseline(DetectorConfig.tiny())
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = [train_step(model, batch, opt, teacher=1.0)["total"] for _ in range(12)]
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3])


def test_train_config_refuses_a_device_torch_cannot_use():
    with pytest.raises(ValueError, match="torch device"):
        DetectorTrainConfig(device="gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            DetectorTrainConfig(device="cuda")


def test_train_resumes(data_root, tmp_path):
    cfg = DetectorTrainConfig(steps=2, batch_size=2, log_every=1, checkpoint_every=1)
    train_detector(data_root, tmp_path, DetectorConfig.tiny(), cfg, progress=False)
    assert (tmp_path / "model.safetensors").is_file() and (tmp_path / "trainer.pt").is_file()
    train_detector(data_root, tmp_path, DetectorConfig.tiny(), DetectorTrainConfig(steps=3, batch_size=2, log_every=1), progress=False)
    rows = (tmp_path / "log.csv").read_text().strip().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3"]


def _set_fast_eval(model, enabled):
    for module in model.modules():
        if hasattr(module, "fast_eval"):
            module.fast_eval = enabled


def _trained_stats_model(cfg, seed=5):
    torch.manual_seed(seed)
    model = GraspNetBaseline(cfg)
    with torch.no_grad():
        model.train()(_cloud(seed, cfg.num_points))
    return model.eval()


def test_fast_inference_matches_plain_forward():
    """The eval fast path (split first layer, crop MLP once per used slot, folded BN + fused
    Linear-ReLU) agrees with the plain eval forward, and bf16 stays close; same decoded grasps."""
    cfg = DetectorConfig.tiny()
    model = _trained_stats_model(cfg)
    cloud = torch.cat([_cloud(6, cfg.num_points), _cloud(7, cfg.num_points)])  # a batch of two
    with torch.no_grad():
        _set_fast_eval(model, False)
        plain = model(cloud)
        _set_fast_eval(model, True)
        fast, folded = model(cloud), fast_detector(model)(cloud)
    for key in _OUTPUT_KEYS:
        torch.testing.assert_close(fast[key], plain[key], atol=1e-5, rtol=1e-5, msg=key)
        torch.testing.assert_close(folded[key], plain[key], atol=1e-4, rtol=1e-4, msg=key)
    for a, b in zip(decode(plain, cfg, objectness_only=False), decode(fast, cfg, objectness_only=False)):
        assert np.allclose(a.array, b.array, atol=1e-5)


_OUTPUT_KEYS = ("objectness", "view_scores", "angle_scores", "angle_logits", "widths", "tolerances")


def test_folded_detector_without_onednn_fused_ops_matches_plain(without_fast_cpu_paths):
    cfg = DetectorConfig.tiny()
    model = _trained_stats_model(cfg)
    cloud = _cloud(6, cfg.num_points)
    with torch.no_grad():
        plain, folded = model(cloud), fast_detector(model)(cloud)
    for key in _OUTPUT_KEYS:
        torch.testing.assert_close(folded[key], plain[key], atol=1e-4, rtol=1e-4, msg=key)
    assert GraspDetector(model, device="cpu", precision="auto").precision == "fp32"


@requires_bf16
def test_bf16_detector_close_to_fp32():
    cfg = DetectorConfig.tiny()
    model = _trained_stats_model(cfg)
    cloud = _cloud(6, cfg.num_points)
    with torch.no_grad():
        plain, low = model(cloud), fast_detector(model, low_precision=True)(cloud)
    for key in _OUTPUT_KEYS:
        assert (low[key] - plain[key]).abs().max() < 0.05 * plain[key].abs().max(), key


def test_crop_pool_matches_plain_with_sparse_and_full_cylinders(monkeypatch):
    import grasping.crop as crop
    from grasping.detector import rotations_from_approach

    cfg = DetectorConfig.tiny()
    model = _trained_stats_model(cfg, seed=7)
    blob = np.random.default_rng(9).normal([0.0, 0.0, 0.6], 0.015, (cfg.num_points // 2, 3)).astype(np.float32)
    points = torch.cat([_cloud(8, cfg.num_points // 2), torch.from_numpy(blob)[None]], dim=1)
    seeds = torch.cat([points[:, :64] + torch.tensor([0.0, 0.0, 0.5]),  # off the cloud: empty cylinders
                       points[:, 64:96], points[:, -32:]], dim=1)  # sparse / dense (blob) cylinders
    views = torch.randint(0, cfg.num_views, (1, 128), generator=torch.Generator().manual_seed(0))
    rot = rotations_from_approach(-model.views[views], torch.zeros(views.shape))
    monkeypatch.setattr(crop, "ROWS_PER_CHUNK", 200)  # several row chunks
    with torch.no_grad():
        fast = model._crop(points, seeds, rot)
        model.fast_eval = False
        plain = model._crop(points, seeds, rot)
    assert fast.shape == (1, 128, len(cfg.depths), cfg.crop_mlp[-1])
    assert torch.equal(fast[0, 0], fast[0, 1])  # two empty cylinders: both the zero point's feature
    torch.testing.assert_close(fast, plain, atol=1e-6, rtol=1e-6)


def test_voxel_downsample_averages_each_occupied_voxel():
    """Known cells: two points share a 1 cm voxel (their mean), one is alone, negative coordinates
    included; output order follows the voxels' (x, y, z) order."""
    from grasping.pointcloud import voxel_downsample

    pts = np.array([[0.001, 0.002, 0.003], [0.009, 0.008, 0.007], [-0.015, 0.0, 0.0], [0.0, 0.0, 0.0121]])
    out = voxel_downsample(pts, 0.01)
    np.testing.assert_allclose(out, [[-0.015, 0.0, 0.0], [0.005, 0.005, 0.005], [0.0, 0.0, 0.0121]], atol=1e-7)
    assert out.dtype == np.float32
    with pytest.raises(ValueError, match="voxel_m"):
        voxel_downsample(pts, 0.0)


def test_shipped_detector_weights_load_and_grasp_the_objects():
    """The weights in grasping/weights/ are a trained `cpu` network whose grasps on a synthetic
    table scene sit on the objects, not on the table."""
    from scipy.spatial import cKDTree

    import grasping
    from grasping.pointcloud import depth_to_cloud
    from transcg.geometry import backproject

    detector = GraspDetector.load(Path(grasping.__file__).parent / "weights" / "detector.safetensors")
    assert detector.model.cfg == DetectorConfig.cpu()
    K, T = default_camera((640, 360))
    depth, ids = render_depth(demo_scene(), K, T, (640, 360))
    grasps = detector.detect(depth_to_cloud(depth, K, CloudConfig(num_points=20000), seed=0), seed=0)
    assert len(grasps) >= 1
    distance, _ = cKDTree(backproject(depth, K)[ids > 0]).query(grasps.translations)
    assert np.all(distance < 0.01)
