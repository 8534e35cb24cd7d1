"""The simulated dataset generator: layout, resume without redoing, determinism, manifest."""

import json

import numpy as np
import pytest

from sim.generate import GeneratorConfig, ManifestMismatchError, generate, preset
from sim.generate.plan import plan_scenes, plan_work
from sim.generate.runner import sample_paths
from sim.sensors import FailureCode
from transcg.training_data import TransCGDataset
from transcg.layout import read_metadata, read_sample

MICRO = GeneratorConfig(scenes=2, perspectives=2, image_size=(96, 54), ir_size=(160, 90), quality="preview",
                        chunk=1, seed=5)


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
    root, _ = micro_dataset
    before = {p: p.read_bytes() for p in sample_paths(root, 2, 1)}
    (root / "scene2" / "1" / "rgb2.png").unlink()  # as if the run had been killed in that sample
    stats = generate(root, MICRO, workers=1, progress=False)
    assert stats["samples"] == 1
    after = {p: p.read_bytes() for p in sample_paths(root, 2, 1)}
    assert after == before, "the redone sample is byte-identical: seeds do not depend on the run"
    with pytest.raises(ManifestMismatchError):
        generate(root, GeneratorConfig(**{**MICRO.__dict__, "seed": 6}), workers=1, progress=False)


@pytest.mark.slow
def test_same_bytes_with_two_workers(micro_dataset, tmp_path):
    root, _ = micro_dataset
    generate(tmp_path, MICRO, workers=2, progress=False)
    for scene_id in (1, 2):
        for pid in (0, 1):
            ours = {p.relative_to(tmp_path): p.read_bytes() for p in sample_paths(tmp_path, scene_id, pid)}
            ref = {p.relative_to(root): p.read_bytes() for p in sample_paths(root, scene_id, pid)}
            assert ours == ref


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


#: sha256 of the MICRO dataset's files, per group (see ``_group_digests``), recorded on the code
#: before the generator captured through ``sim.capture`` (commit 600263f). The same seed must keep
#: giving these bytes. The D435's raw depth and failure labels (``depth1.png``, ``depth1-fail.png``)
#: are pinned apart (:data:`PINNED_D435_DIGEST`): the D435 model is the part being tuned (issue 17).
#: A deliberate change of the output re-records with
#: ``python -m pytest tests/test_generate.py -k pinned -s``, which prints the new digests. "layout"
#: was re-recorded when ``generation.json`` gained ``elevation_deg`` (its default keeps the
#: trajectories' bytes; the other groups did not change).
PINNED_DIGESTS = {
    "rgb": "e248bd8e1b1dc3d54b0cb2da95e14554e40179b9ff9dbe7d2ea587a61d5d4f5f",
    "ground_truth": "a4cf18b44d5ed6ade0f8d636b2659e17b15d84c1b3330193115cc4d2c0388cb2",
    "l515_raw": "84f824cab4dd288fb70cde8e13d3b91cf56b972a79ee001dc5a28b4ff4a65362",
    "layout": "a3c3aad1a42f4c8ecb0b617f64e87c0389f8445d0159625d993712cc2dd5dbf0",
}
#: The D435 group, recorded on the same commit (its sensor model as of issue 17's exposure fix, 8904e00).
PINNED_D435_DIGEST = "270d34a8cf8d76f3763a55c022cbc6077c3d368e1af798f678b99a7a92ba3f0b"


def _group_of(rel: str) -> str:
    name = rel.rsplit("/", 1)[-1]
    if name.startswith("rgb"):
        return "rgb"
    if "-gt" in name or "/pose/" in rel:
        return "ground_truth"
    if name.startswith("depth1"):
        return "d435_raw"
    if name.startswith("depth2"):
        return "l515_raw"
    return "layout"  # metadata, intrinsics, scene.json, trajectory, generation.json, models/


def _group_digests(root) -> dict:
    """{group: sha256 over its files' (relative path, sha256) in path order}."""
    import hashlib

    groups: dict = {}
    for p in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = p.relative_to(root).as_posix()
        groups.setdefault(_group_of(rel), []).append(f"{rel}\0{hashlib.sha256(p.read_bytes()).hexdigest()}\n")
    return {g: hashlib.sha256("".join(lines).encode()).hexdigest() for g, lines in groups.items()}


def test_pinned_bytes_for_the_same_seed(micro_dataset):
    """The generator's output is byte-identical to the recorded one (RGB, ground truth, L515, layout)."""
    root, _ = micro_dataset
    found = _group_digests(root)
    print({g: found[g] for g in PINNED_DIGESTS})
    changed = [g for g, digest in PINNED_DIGESTS.items() if found.get(g) != digest]
    assert not changed, f"the generator's bytes changed for the same seed in {changed}: {found}"


def test_pinned_d435_bytes_for_the_same_seed(micro_dataset):
    """The D435's raw depth and failure labels are byte-identical to the recorded ones; a deliberate
    change of the D435 model re-records :data:`PINNED_D435_DIGEST`."""
    root, _ = micro_dataset
    found = _group_digests(root)["d435_raw"]
    print({"d435_raw": found})
    assert found == PINNED_D435_DIGEST, f"the D435's bytes changed for the same seed: {found}"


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
