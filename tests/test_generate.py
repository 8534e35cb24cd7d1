"""The simulated dataset generator: layout, resume without redoing, determinism, manifest."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sim.generate import GeneratorConfig, ManifestMismatchError, generate, preset
from sim.generate.reference import REFERENCE_CONFIG, load_reference, reference_arrays, reference_config, spread
from sim.generate.plan import plan_scenes, plan_work
from sim.generate.runner import sample_paths
from sim.sensors import FailureCode
from transcg.training_data import TransCGDataset
from transcg.layout import read_metadata, read_sample

MICRO = GeneratorConfig(scenes=2, perspectives=2, image_size=(96, 54), ir_size=(160, 90), quality="preview",
                        chunk=1, seed=5)
#: The cross-CPU reference arrays of MICRO, re-recorded by ``python scripts/record_cpu_reference.py``.
REFERENCE = Path(__file__).parent / "data" / "micro_reference.npz"


def _tree_bytes(root) -> dict:
    """{relative path: bytes} of every file under ``root``."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _differing(a: dict, b: dict) -> list[str]:
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))


@pytest.fixture(scope="module")
def micro_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("micro")
    stats = generate(root, MICRO, workers=1, progress=False)
    return root, stats


def test_plan_is_a_pure_function_of_the_config():
    paper = preset("paper")
    scenes = plan_scenes(paper)
    assert len(scenes) == 130 and [s.scene_id for s in scenes] == list(range(1, 131))
    assert sum(s.scene_type == "isolated" for s in scenes) == 65
    assert 0.35 < sum(s.split == "test" for s in scenes) / 130 < 0.45
    assert scenes == plan_scenes(paper)
    assert sum(len(w.perspective_ids) for w in plan_work(paper)) == 130 * 240
    with pytest.raises(ValueError, match="unknown preset"):
        preset("huge")


def test_writes_the_official_layout(micro_dataset):
    root, stats = micro_dataset
    assert stats["samples"] == 2 * 2 * 2
    meta = read_metadata(root)
    assert meta["total_scenes"] == 2 and meta["perspective_num"] == 2
    assert sorted(meta["train"] + meta["test"]) == [1, 2] and meta["test"]
    assert (root / "camera_intrinsics" / "1-camIntrinsics-D435.npy").exists()
    objects = json.loads((root / "models" / "objects.json").read_text())
    assert len(objects) >= 71
    for c in (1, 2):
        s = read_sample(root, 1, 0, c)
        assert s.rgb.shape == (54, 96, 3) and s.depth_m.dtype == np.float32
        assert (s.depth_gt_m > 0).all(), "a room around the table: every pixel has ground truth"
        assert s.poses and all(T.shape == (4, 4) for T in s.poses.values())
        fail = (root / "scene1" / "0" / f"depth{c}-fail.png")
        assert fail.exists()
    # the reader built for the real dataset reads what the generator wrote
    ds = TransCGDataset(root, "train", augment=False)
    assert len(ds) == meta["train_samples"] > 0
    assert ds[0]["rgb"].shape == (3, 240, 320)


def test_failure_labels_agree_with_depth(micro_dataset):
    import cv2

    root, _ = micro_dataset
    s = read_sample(root, 1, 0, 1)
    labels = cv2.imread(str(root / "scene1" / "0" / "depth1-fail.png"), cv2.IMREAD_UNCHANGED)
    assert labels.shape == s.depth_m.shape
    assert ((labels == FailureCode.MISSING) == (s.depth_m == 0)).all()
    correct = labels == FailureCode.CORRECT
    assert np.all(np.abs(s.depth_m[correct] - s.depth_gt_m[correct]) < 0.02 + 0.01 * s.depth_gt_m[correct])


def test_rerun_resumes_without_redoing(micro_dataset, tmp_path):
    """Same machine, same seed: a resumed run rewrites what was lost with the same bytes, every file
    of the dataset compared (no pinned digests: those differ between CPUs, see
    :func:`test_close_to_the_cpu_reference_arrays`)."""
    root, _ = micro_dataset
    copy = tmp_path / "resumed"
    shutil.copytree(root, copy)
    # as if the run had been killed in the D435's sample of scene 2, viewpoint 1 (its RGB is written
    # last), and scene 2 is rebuilt from nothing: settled again, its trajectory drawn again
    for rel in ("scene2/1/rgb1.png", "scene2/scene.json", "scene2/trajectory.npy"):
        (copy / rel).unlink()
    stats = generate(copy, MICRO, workers=1, progress=False)
    assert stats["samples"] == 1
    assert not _differing(_tree_bytes(copy), _tree_bytes(root)), "same seed, same machine: same bytes"
    with pytest.raises(ManifestMismatchError):
        generate(copy, GeneratorConfig(**{**MICRO.__dict__, "seed": 6}), workers=1, progress=False)


@pytest.mark.slow
def test_same_bytes_with_two_workers(micro_dataset, tmp_path):
    """Two runs of the same seed, one serial and one with two worker processes: every file is
    byte-identical."""
    root, _ = micro_dataset
    generate(tmp_path, MICRO, workers=2, progress=False)
    assert not _differing(_tree_bytes(tmp_path), _tree_bytes(root))


@pytest.mark.slow
def test_ray_path_writes_the_same_bytes_as_the_local_pool(micro_dataset, tmp_path):
    """``--ray``: a local, in-process Ray cluster (bound to 127.0.0.1) generates the same dataset."""
    ray = pytest.importorskip("ray", reason="Ray is the optional extra: pip install '.[ray]'")
    root, _ = micro_dataset
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
    try:
        stats = generate(tmp_path, MICRO, workers=2, ray_address="auto", progress=False)
    finally:
        ray.shutdown()
    assert stats["samples"] == 2 * 2 * 2  # 2 scenes × 2 viewpoints × 2 cameras, all written by actors
    for scene_id in (1, 2):
        for pid in (0, 1):
            ours = {p.relative_to(tmp_path): p.read_bytes() for p in sample_paths(tmp_path, scene_id, pid)}
            ref = {p.relative_to(root): p.read_bytes() for p in sample_paths(root, scene_id, pid)}
            assert ours == ref
    assert (tmp_path / "metadata.json").read_bytes() == (root / "metadata.json").read_bytes()


def test_index_only_makes_the_finished_scenes_readable(micro_dataset, tmp_path):
    """Scenes 1…K that are finished are indexed; a half-written scene K+1 and later ones are not."""
    import shutil

    from sim.generate import index_complete_scenes
    from transcg.layout import read_metadata

    root, _ = micro_dataset
    copy = tmp_path / "partial"
    shutil.copytree(root, copy)
    for meta in [copy / "metadata.json", *copy.glob("scene*/metadata.json")]:
        meta.unlink()
    (copy / "scene2" / "1" / "rgb2.png").unlink()  # scene 2 not finished
    meta = index_complete_scenes(copy, MICRO)
    assert meta["total_scenes"] == 1 and read_metadata(copy)["total_scenes"] == 1
    assert meta["train_samples"] + meta["test_samples"] == 2 * 2  # scene 1: 2 viewpoints × 2 cameras
    with pytest.raises(ManifestMismatchError):
        index_complete_scenes(copy, GeneratorConfig(**{**MICRO.__dict__, "seed": 6}))
    with pytest.raises(FileNotFoundError, match="generation.json"):
        index_complete_scenes(tmp_path / "empty", MICRO)


#: Bounds on the spread between a fresh MICRO run and the reference arrays recorded on another CPU
#: (``sim.generate.reference.spread``, worst of the 8 samples). Beside each bound: the largest spread
#: measured between two runs of the same code on different (real or restricted) CPUs: another AMD
#: EPYC (identical), Dr.Jit at vector width 16 without feature intrinsics, numpy/OpenBLAS/OpenCV
#: without their AVX2 kernels (docs/cpu.md#measured-spreads). The bounds leave room for what those
#: runs could not reproduce of a Xeon (Embree's and Open Image Denoise's AVX-512 kernels): a few
#: pixels whose rays take another path or hit another surface, a stereo pixel a step off.
AT_LEAST = {
    "rgb_psnr_db": 40.0,  # measured: 62.5 dB (denoised RGB; 66.2 before the denoiser); AVX-512 AMD EPYC: 67.6
    "mask_iou": 0.97,  # ~10 of the smallest mask's 331 pixels; measured: 1.0 (identical)
    "d435_label_agreement": 0.98,  # measured: 1.0
    "l515_label_agreement": 0.98,  # measured: 1.0; AVX-512 AMD EPYC: 0.9998
}
AT_MOST = {
    "depth_gt_p99_m": 1e-3,  # 99th percentile |Δ| where both are valid; measured: 0 (identical)
    "depth_gt_frac": 0.01,  # pixels > 1 mm apart or valid in one run only; measured: 0
    "d435_p99_m": 1e-3,  # measured: 0 (identical, OpenCV's SSE4 kernels too)
    "d435_frac": 0.02,  # measured: 0
    "l515_p99_m": 1e-3,  # measured: 0 (max 0.25 mm, one step)
    "l515_frac": 0.02,  # measured: 0 (0.02 % one 0.25 mm step apart)
    "normals_p99_deg": 1.0,  # measured: 0
    "pose_t_m": 1e-5,  # T_cam_obj translation (the goal); measured: 1.1e-16 m (OpenBLAS kernels)
    "pose_r_deg": 1e-3,  # measured: 4.8e-15°
    "layout_t_m": 1e-5,  # settled T_world_obj; measured: 0 (MuJoCo settles alike)
    "layout_r_deg": 1e-3,  # measured: 0
    "trajectory_t_m": 1e-9,  # float64 numpy arithmetic only; measured: 0
}


def test_close_to_the_cpu_reference_arrays(micro_dataset):
    """Any x86-64 CPU: the same dataset as the reference recorded on another CPU, within the bounds
    above (the bytes differ: Dr.Jit, Embree, numpy and OpenBLAS pick kernels for the host CPU)."""
    root, _ = micro_dataset
    ref, header = load_reference(REFERENCE)
    rerecord = "re-record with `python scripts/record_cpu_reference.py` after a deliberate change of the output"
    assert reference_config(header) == MICRO == REFERENCE_CONFIG, f"the reference is of another config: {rerecord}"
    found = spread(reference_arrays(root), ref)
    assert set(found) == set(AT_LEAST) | set(AT_MOST)
    bad = {k: v for k, v in found.items() if (v < AT_LEAST[k] if k in AT_LEAST else v > AT_MOST[k])}
    assert not bad, f"farther from the reference arrays than any two CPUs were: {bad} (all: {found}); {rerecord}"


def test_spread_measures_known_differences():
    """The metrics of the cross-CPU check on known perturbations of the reference itself."""
    ref, _ = load_reference(REFERENCE)
    same = spread(ref, ref)
    assert same["rgb_psnr_db"] == np.inf and same["mask_iou"] == 1.0 and same["d435_label_agreement"] == 1.0
    assert all(same[k] == 0.0 for k in AT_MOST)
    moved = dict(ref)
    key = "s1/p0/c1"
    rgb = ref[f"{key}/rgb"].copy()
    rgb[0, 0, 0] ^= 16  # one channel of one pixel 16 levels off
    moved[f"{key}/rgb"] = rgb
    depth = ref[f"{key}/depth_m"].copy()
    first_valid = np.flatnonzero(depth)[0]
    depth.flat[first_valid] = 0.0  # one pixel lost
    moved[f"{key}/depth_m"] = depth
    T = ref["s2/p1/T_cam_obj"].copy()
    T[0, 1, 3] += 2e-4
    moved["s2/p1/T_cam_obj"] = T
    found = spread(moved, ref)
    assert found["rgb_psnr_db"] == pytest.approx(10 * np.log10(255**2 / (16**2 / rgb.size)))
    assert found["d435_frac"] == pytest.approx(1 / depth.size) and found["l515_frac"] == 0.0
    assert found["pose_t_m"] == pytest.approx(2e-4) and found["pose_r_deg"] == 0.0
    with pytest.raises(ValueError, match="missing"):
        spread({k: v for k, v in ref.items() if k != "s1/trajectory"}, ref)


def test_trials_preset_views_lie_in_its_elevation_range(tmp_path):
    """The 'trials' preset's trajectory looks from 62–85° (±3° jitter) and 0.62–0.78 m (±3 cm),
    as the grasp trials' camera does, instead of the default 30–70°."""
    from sim.generate.worker import build_scene, trajectory_path

    config = preset("trials", scenes=1)
    plan = plan_scenes(config)[0]
    build_scene(tmp_path, plan, config)
    eyes = np.load(trajectory_path(tmp_path, plan.scene_id))[:, :3, 3] - np.array([0.0, 0.0, 0.04])
    radius = np.linalg.norm(eyes, axis=1)
    elevation = np.degrees(np.arcsin(eyes[:, 2] / radius))
    assert len(eyes) == config.perspectives
    assert elevation.min() > 62.0 - 3.5 and elevation.max() < 85.0 + 3.5 and elevation.max() > 75.0
    assert radius.min() > 0.62 - 0.04 and radius.max() < 0.78 + 0.04
    with pytest.raises(ValueError, match="elevation_deg"):
        GeneratorConfig(elevation_deg=(70.0, 30.0))


def test_a_manifest_from_before_a_new_field_still_resumes(micro_dataset):
    """A dataset generated before ``elevation_deg`` existed was generated with its default."""
    from sim.generate.runner import MANIFEST, check_manifest

    root, _ = micro_dataset
    path = root / MANIFEST
    saved = path.read_text()
    old = json.loads(saved)
    del old["config"]["elevation_deg"]
    try:
        path.write_text(json.dumps(old))
        check_manifest(root, MICRO)  # no error: the stored config means the default elevations
        with pytest.raises(ManifestMismatchError):
            check_manifest(root, GeneratorConfig(**{**MICRO.__dict__, "elevation_deg": (50.0, 80.0)}))
        path.write_text(json.dumps({"generator": "transcg-sim"}))  # no configuration at all
        with pytest.raises(ManifestMismatchError):
            check_manifest(root, MICRO)
    finally:
        path.write_text(saved)


def test_record_script_checks_a_dataset_against_a_reference(micro_dataset, tmp_path, capsys):
    """``scripts/record_cpu_reference.py --check --dataset DIR`` prints the spread as JSON: a dataset
    against a reference made from itself is at zero distance."""
    from script_loader import load_script

    from sim.generate.reference import save_reference

    root, _ = micro_dataset
    ref = save_reference(tmp_path / "ref.npz", reference_arrays(root), MICRO)
    script = load_script("record_cpu_reference")
    assert script.main(["--check", "--dataset", str(root), "--reference", str(ref)]) == 0
    found = json.loads(capsys.readouterr().out)
    assert found["rgb_psnr_db"] == float("inf") and found["mask_iou"] == 1.0 and found["pose_t_m"] == 0.0
    again = tmp_path / "again.npz"
    assert script.main(["--dataset", str(root), "--reference", str(again)]) == 0  # record from a dataset
    recorded, first = load_reference(again)[0], load_reference(ref)[0]
    assert recorded.keys() == first.keys() and all(np.array_equal(recorded[k], first[k]) for k in first)
    with pytest.raises(SystemExit, match="error: .*generation.json"):
        script.main(["--dataset", str(tmp_path), "--reference", str(again)])
    (tmp_path / "other.npz").write_bytes(b"not an npz")
    with pytest.raises(SystemExit, match="error:"):
        script.main(["--check", "--dataset", str(root), "--reference", str(tmp_path / "other.npz")])


def test_llvm_target_can_be_restricted():
    """``TRANSCG_LLVM_TARGET`` (``make test-avx2``) makes Dr.Jit compile for the named CPU and width;
    a malformed value is a ValueError that names the variable."""
    import os
    import subprocess
    import sys

    from sim.mitsuba_setup import set_llvm_target

    probe = ("import ctypes, os, drjit as dr; from sim.mitsuba_setup import ensure_variant; ensure_variant('llvm_ad_rgb');"
             "lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), 'libdrjit-core.so'));"
             "cpu = lib._Z19jit_llvm_target_cpuv; cpu.restype = ctypes.c_char_p;"
             "width = lib._Z21jit_llvm_vector_widthv; width.restype = ctypes.c_uint32;"
             "print(cpu().decode(), width())")
    env = {**os.environ, "TRANSCG_LLVM_TARGET": "haswell:16:+avx,+avx2,+fma"}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["haswell", "16"]
    for bad in ("haswell:3", ":8", "haswell:x"):
        with pytest.raises(ValueError, match="TRANSCG_LLVM_TARGET"):
            set_llvm_target(bad)
