"""A matrix of bad inputs a user plausibly makes, across DepthCompleter, the weights readers, the
dataset reader and writer, the mesh loader, the scripts and the env. Each row asserts the specific
exception and that its message names the argument or file (and says what was expected)."""

from __future__ import annotations

import json
import pickle

import cv2
import numpy as np
import pytest
import torch
import trimesh

from script_loader import load_script
from sim.objects.user_folder import UserObjectsError, objects_from_folder
from sim.objects.user_mesh import MeshLoadError, MeshRepairError, MeshUnitsError, load_user_mesh
from transcg.layout import DatasetFormatError, read_intrinsics, read_sample, sample_index
from transcg.layout_writer import DatasetWriter
from transcg.geometry import D435
from transcg.infer import DepthCompleter, DepthInputError
from transcg.io import WeightsFileError
from transcg.model import DFNet
from transcg.weights_io import load_dfnet, save_weights

W, H = 32, 24


# ---- DepthCompleter -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def completer():
    torch.manual_seed(0)
    return DepthCompleter(model=DFNet(hidden=16, num_layers=2, growth=4), device="cpu", precision="fp32",
                          image_size=(32, 32))


def _rgb():
    return np.full((H, W, 3), 128, np.uint8)


def _depth(scale=1.0):
    return np.full((H, W), 0.8 * scale, np.float32)


def _nan_rgb():
    rgb = np.full((H, W, 3), 0.5, np.float32)
    rgb[3, 4, 1] = np.nan
    return rgb


def _inf_rgb():
    rgb = np.full((H, W, 3), 0.5, np.float32)
    rgb[0, 0, 0] = np.inf
    return rgb


COMPLETER_ROWS = {
    "depth in millimetres": (_rgb, lambda: _depth(1000), "millimetres"),
    "depth in centimetres": (_rgb, lambda: _depth(100), "centimetres"),
    "depth in decimetres": (_rgb, lambda: _depth(10), "decimetres"),
    "depth 10x too small": (_rgb, lambda: _depth(0.1), "decametres"),
    "swapped width/height": (lambda: np.zeros((W, H, 3), np.uint8), _depth, "differ in size"),
    "uint16 depth PNG values": (_rgb, lambda: (_depth() * 1000).astype(np.uint16), "float metres"),
    "int32 rgb": (lambda: _rgb().astype(np.int32), _depth, "uint8"),
    "float rgb in 0-255": (lambda: _rgb().astype(np.float32), _depth, r"\[0, 1\]"),
    "NaN in rgb": (_nan_rgb, _depth, "NaN"),
    "inf in rgb": (_inf_rgb, _depth, "NaN or inf"),
    "negative depth": (_rgb, lambda: _depth() - 1.0, "negative"),
    "depth with 4 dims": (_rgb, lambda: _depth()[None, None], "shape"),
    "rgb as a list": (lambda: _rgb().tolist(), _depth, "numpy array or torch tensor"),
}


@pytest.mark.parametrize("row", list(COMPLETER_ROWS))
def test_depth_completer_rejects(completer, row):
    rgb, depth, match = COMPLETER_ROWS[row]
    with pytest.raises(DepthInputError, match=match):
        completer.complete(rgb(), depth())


def test_nan_and_inf_depth_are_missing_not_errors(completer):
    depth = _depth()
    depth[1, 1], depth[2, 2], depth[3, 3] = np.nan, np.inf, -np.inf
    out = completer.complete(_rgb(), depth)
    assert out.shape == (H, W) and np.all(np.isfinite(out)) and out.min() >= 0


# ---- weights files ------------------------------------------------------------------------

def _weights_text(tmp_path):
    p = tmp_path / "dfnet.safetensors"
    p.write_text("not weights at all")
    return p


def _weights_truncated(tmp_path):
    p = tmp_path / "dfnet.safetensors"
    save_weights(DFNet(hidden=16, num_layers=2, growth=4), p)
    p.write_bytes(p.read_bytes()[:2000])
    return p


def _weights_pickle(tmp_path):
    p = tmp_path / "dfnet.pth"
    torch.save({"model_state_dict": DFNet(hidden=16, num_layers=2, growth=4).state_dict()}, p)
    return p


def _weights_other_width(tmp_path):
    """Weights from before the header held the config, their JSON (hidden=32) lost."""
    from safetensors.torch import save_file

    p = tmp_path / "dfnet.safetensors"
    save_file(DFNet(hidden=32).state_dict(), str(p), metadata={"format": "pt", "model": "DFNet"})
    return p


def _weights_bad_json(tmp_path):
    p = tmp_path / "dfnet.safetensors"
    save_weights(DFNet(hidden=16, num_layers=2, growth=4), p)
    p.with_suffix(".json").write_text("{ not json")
    return p


WEIGHTS_ROWS = {
    "text file": (_weights_text, "dfnet.safetensors is not a valid safetensors"),
    "truncated download": (_weights_truncated, "dfnet.safetensors is not a valid safetensors"),
    "pickled .pth": (_weights_pickle, "dfnet.pth .*PyTorch pickle"),
    "other width, no config JSON": (_weights_other_width, "dfnet.safetensors holds DFNet weights of another size"),
    "corrupt config JSON": (_weights_bad_json, r"dfnet.json .*not valid JSON"),
}


@pytest.mark.parametrize("row", list(WEIGHTS_ROWS))
def test_dfnet_weights_rejected(tmp_path, row):
    make, match = WEIGHTS_ROWS[row]
    with pytest.raises(WeightsFileError, match=match):
        load_dfnet(make(tmp_path))


def test_detector_weights_that_are_not_safetensors(tmp_path):
    from grasping.detector import GraspDetector

    path = _weights_text(tmp_path)
    with pytest.raises(WeightsFileError, match="dfnet.safetensors is not a valid safetensors"):
        GraspDetector.load(path)
    with pytest.raises(FileNotFoundError, match="missing.safetensors"):
        GraspDetector.load(tmp_path / "missing.safetensors")


# ---- dataset reader and writer ------------------------------------------------------------

def _write(root, scenes=(("cluttered", "train"), ("isolated", "test")), size=(W, H)):
    w, h = size
    writer = DatasetWriter(root, image_size=size)
    rng = np.random.default_rng(0)
    for scene_id, (kind, split) in enumerate(scenes, start=1):
        for camera in (1, 2):
            depth = rng.uniform(0.5, 1.2, (h, w)).astype(np.float32)
            normals = np.zeros((h, w, 3))
            normals[..., 2] = -1
            writer.write_sample(scene_id, 0, camera, np.zeros((h, w, 3), np.uint8), depth, depth,
                                np.zeros((h, w), bool), normals, {5: np.eye(4)})
        writer.write_scene_metadata(scene_id, kind, split, [5], {1: [0], 2: [0]})
    writer.finalize()
    return root


def _png(root, name):
    return root / "scene1" / "0" / name


def _rewrite_depth(root, name, factor, dtype=np.uint16):
    path = _png(root, name)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float64)
    cv2.imwrite(str(path), np.clip(raw * factor, 0, np.iinfo(dtype).max).astype(dtype))


def _edit_json(path, fn):
    meta = json.loads(path.read_text())
    fn(meta)
    path.write_text(json.dumps(meta))


def _swap_rgb(root):
    path = _png(root, "rgb1.png")
    cv2.imwrite(str(path), np.zeros((W, H, 3), np.uint8))


READER_ROWS = {
    "D435 PNG at the L515's x4000": (lambda r: _rewrite_depth(r, "depth1.png", 4.0), "read_sample",
                                    "depth1.png.*written with the L515's scale"),
    "L515 PNG at the D435's x1000": (lambda r: _rewrite_depth(r, "depth2-gt.png", 0.25), "read_sample2",
                                    "depth2-gt.png.*written with the D435's scale"),
    "depth PNG saved as 8-bit": (lambda r: cv2.imwrite(str(_png(r, "depth1.png")), np.zeros((H, W), np.uint8)),
                                 "read_sample", "depth1.png: expected uint16"),
    "D435 PNG in units of 10 um": (lambda r: _rewrite_depth(r, "depth1.png", 100.0),
                                           "read_sample", "depth1.png: median depth .* implausible"),
    "missing rgb": (lambda r: _png(r, "rgb1.png").unlink(), "read_sample", "missing file .*rgb1.png"),
    "rgb with swapped width/height": (_swap_rgb, "read_sample", r"depth is \(24, 32\) but rgb is \(32, 24\)"),
    "pose file of the wrong shape": (lambda r: np.save(_png(r, "pose") / "5.npy", np.eye(3)), "read_sample",
                                     "5.npy: expected a 4×4 pose"),
    "corrupt metadata.json": (lambda r: (r / "metadata.json").write_text("{\"total_scenes\": 2,"), "index",
                              "metadata.json is not valid JSON"),
    "corrupt scene metadata": (lambda r: (r / "scene1" / "metadata.json").write_text("[1, 2"), "index",
                               "scene1/metadata.json is not valid JSON"),
    "sample count disagrees with the scenes": (
        lambda r: _edit_json(r / "metadata.json", lambda m: m.update(train_samples=5)), "index",
        "metadata.json says 5 train samples, the scene metadata lists 2"),
    "scene listed under the wrong split": (
        lambda r: _edit_json(r / "scene1" / "metadata.json", lambda m: m.update(split="test")), "index",
        "scene1 is listed under 'train' but its metadata says 'test'"),
    "metadata lacks a key": (lambda r: _edit_json(r / "metadata.json", lambda m: m.pop("perspective_num")), "index",
                             "metadata.json lacks the key 'perspective_num'"),
    "intrinsics of the wrong shape": (
        lambda r: [np.save(p, np.eye(4)) for p in (r / "camera_intrinsics").glob("*D435*.npy")], "intrinsics",
        "D435.*expected a finite 3×3 matrix"),
    "NaN in the intrinsics": (
        lambda r: [np.save(p, np.full((3, 3), np.nan)) for p in (r / "camera_intrinsics").glob("*D435*.npy")],
        "intrinsics", "D435.*expected a finite 3×3 matrix"),
    "sized and official intrinsics disagree": (
        lambda r: np.save(r / "camera_intrinsics" / "1-camIntrinsics-D435-32x24.npy", D435.scaled_K(64, 48)),
        "intrinsics", "describe different cameras"),
    "metadata image_size disagrees with the intrinsics files": (
        lambda r: _edit_json(r / "metadata.json", lambda m: m.update(image_size=[64, 48])), "intrinsics_legacy",
        r"says the images are 64×48, but the intrinsics files are for \['1-camIntrinsics-D435-32x24.npy'\]"),
    "no intrinsics at all": (
        lambda r: [p.unlink() for p in (r / "camera_intrinsics").glob("*D435*.npy")], "intrinsics",
        "missing intrinsics for camera 1"),
}


def _legacy_official(root):
    """What an older writer left: the official names holding the written-size intrinsics."""
    for p in (root / "camera_intrinsics").glob("*camIntrinsics-D435.npy"):
        np.save(p, D435.scaled_K(W, H))


@pytest.mark.parametrize("row", list(READER_ROWS))
def test_dataset_reader_rejects(tmp_path, row):
    breaks, reader, match = READER_ROWS[row]
    root = _write(tmp_path / "ds")
    if reader == "intrinsics_legacy":
        _legacy_official(root)
    breaks(root)
    with pytest.raises(DatasetFormatError, match=match):
        if reader.startswith("read_sample"):
            read_sample(root, 1, 0, 2 if reader.endswith("2") else 1)
        elif reader == "index":
            sample_index(root, "train")
        else:
            read_intrinsics(root, 1)


def test_intrinsics_as_the_official_loader_reads_them(tmp_path):
    """The official names hold the 1280×720 frame (the official loader scales them by
    image_size / (1280, 720)); ours the written size; an older writer's files still read right."""
    root = _write(tmp_path / "ds", size=(320, 180))
    official = np.load(root / "camera_intrinsics" / "camIntrinsics-D435.npy")
    np.testing.assert_allclose(official, D435.K, atol=1e-9)
    scale = np.diag([320 / 1280, 180 / 720, 1.0])
    np.testing.assert_allclose((scale @ official)[[0, 1], [0, 1]], D435.scaled_K(320, 180)[[0, 1], [0, 1]])
    np.testing.assert_allclose(read_intrinsics(root, 1), D435.scaled_K(320, 180), atol=1e-9)
    (root / "camera_intrinsics" / "1-camIntrinsics-D435-320x180.npy").unlink()
    np.testing.assert_allclose(read_intrinsics(root, 1), D435.scaled_K(320, 180), atol=1e-9)
    for p in (root / "camera_intrinsics").glob("*camIntrinsics-D435.npy"):
        np.save(p, D435.scaled_K(320, 180))  # an older writer's official file
    np.testing.assert_allclose(read_intrinsics(root, 1), D435.scaled_K(320, 180), atol=1e-9)


WRITER_ROWS = {
    "NaN depth": (dict(depth_m=np.full((H, W), np.nan, np.float32)), ValueError, "depth_m contains NaN"),
    "depth in millimetres": (dict(depth_m=np.full((H, W), 800.0, np.float32)), ValueError,
                             r"depth_m must lie in \[0, 65.53\] m for camera 1"),
    "float rgb": (dict(rgb=np.zeros((H, W, 3), np.float32)), TypeError, "rgb must be uint8"),
    "swapped width/height depth": (dict(depth_gt_m=np.zeros((W, H), np.float32)), ValueError, "depth_gt_m"),
}


@pytest.mark.parametrize("row", list(WRITER_ROWS))
def test_dataset_writer_rejects(tmp_path, row):
    change, exc, match = WRITER_ROWS[row]
    args = dict(rgb=np.zeros((H, W, 3), np.uint8), depth_m=np.ones((H, W), np.float32),
                depth_gt_m=np.ones((H, W), np.float32), mask=np.zeros((H, W), bool),
                normals=np.zeros((H, W, 3)), poses={})
    args.update(change)
    with pytest.raises(exc, match=match):
        DatasetWriter(tmp_path, image_size=(W, H)).write_sample(1, 0, 1, **args)


def test_dataset_writer_rejects_bad_intrinsics(tmp_path):
    with pytest.raises(ValueError, match=r"intrinsics\[1\] must be finite with fx, fy > 0"):
        DatasetWriter(tmp_path, intrinsics={1: np.zeros((3, 3))}, image_size=(W, H))


# ---- mesh loader --------------------------------------------------------------------------

def _cube(tmp_path, name="cube.stl", size=0.05):
    trimesh.creation.box((size, size, size)).export(tmp_path / name)
    return tmp_path


MESH_ROWS = {
    "garbage .obj (trimesh IndexError)": (lambda p: (p / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n"),
                                          "bad.obj", MeshLoadError, "bad.obj: not a readable mesh"),
    "random bytes .stl": (lambda p: (p / "bad.stl").write_bytes(bytes(range(256)) * 3), "bad.stl", MeshLoadError,
                          "bad.stl"),
    "NaN vertex": (lambda p: (p / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"), "nan.obj",
                   MeshLoadError, "nan.obj"),
    "5 m wide (no unit fits)": (lambda p: _cube(p, "huge.stl", 5000.0), "huge.stl", MeshUnitsError,
                                "huge.stl: largest extent 5000"),
    "edge on three faces": (lambda p: trimesh.util.concatenate([
        trimesh.creation.box((0.05, 0.05, 0.05)),
        trimesh.Trimesh([[0.025, 0.025, 0.025], [0.025, -0.025, 0.025], [0.06, 0, 0.06]], [[0, 1, 2]])]).export(
        p / "fin.stl"), "fin.stl", MeshRepairError, "fin.stl: not a closed surface"),
    "missing file": (lambda p: None, "nope.obj", FileNotFoundError, "nope.obj"),
}


@pytest.mark.parametrize("row", list(MESH_ROWS))
def test_mesh_loader_rejects(tmp_path, row):
    make, name, exc, match = MESH_ROWS[row]
    make(tmp_path)
    with pytest.raises(exc, match=match):
        load_user_mesh(tmp_path / name)


FOLDER_ROWS = {
    "corrupt objects.yaml": (lambda p: (p / "objects.yaml").write_text("cube.stl: [unclosed\n"), {},
                             "objects.yaml is not valid YAML"),
    "negative mass in a sidecar": (lambda p: (p / "cube.yaml").write_text("mass_kg: -1\n"), {},
                                   "cube.yaml: mass_kg must be a number > 0"),
    "mesh scale 0": (lambda p: None, {"mesh_scale": 0.0}, "scale must be a number > 0"),
    "fewer meshes than asked": (lambda p: None, {"min_count": 3}, r"has 1 usable mesh\(es\) of 1, 3 needed"),
    "unknown up axis": (lambda p: (p / "cube.yaml").write_text("up: sideways\n"), {}, "cube.yaml: up must be one of"),
}


@pytest.mark.parametrize("row", list(FOLDER_ROWS))
def test_mesh_folder_rejects(tmp_path, row):
    breaks, kwargs, match = FOLDER_ROWS[row]
    _cube(tmp_path)
    breaks(tmp_path)
    with pytest.raises((UserObjectsError, ValueError), match=match):
        objects_from_folder(tmp_path, strict=True, **kwargs)


# ---- scripts (main(argv)): one line naming the path, exit status non-zero ------------------

def _a_file(tmp_path):
    p = tmp_path / "a_file"
    p.write_text("x")
    return p


SCRIPT_ROWS = {
    "eval_dfnet: missing data root": ("eval_dfnet", lambda t: ["--data-root", str(t / "no_data")], "no_data"),
    "calibrate_int8: missing data root": (
        "calibrate_int8", lambda t: ["--data-root", str(t / "no_data"), "--out", str(t / "c.json")], "no_data"),
    "export_dfnet_sample: missing data root": (
        "export_dfnet_sample", lambda t: ["--data-root", str(t / "no_data"), "--out", str(t / "s.npz")], "no_data"),
    "train_dfnet: missing data root": (
        "train_dfnet", lambda t: ["--data-root", str(t / "no_data"), "--out-dir", str(t / "run")], "no_data"),
    "convert_official_dfnet: missing checkpoint": (
        "convert_official_dfnet", lambda t: [str(t / "ckpt.pth"), "--out", str(t / "w.safetensors")], "ckpt.pth"),
    "export_objects: output under a file": (
        "export_objects", lambda t: ["--out", str(_a_file(t) / "objects")], "a_file"),
    "generate_dataset: --workers 0": (
        "generate_dataset", lambda t: ["--out", str(t / "ds"), "--workers", "0"], "workers must be an int >= 1"),
    "generate_dataset: --workers -3": (
        "generate_dataset", lambda t: ["--out", str(t / "ds"), "--workers", "-3"], "got -3"),
    "grasp_trials: missing --objects-dir": (
        "grasp_trials", lambda t: ["--objects-dir", str(t / "no_meshes"), "--no-progress"], "no_meshes"),
    "ship_dfnet: missing eval file": (
        "ship_dfnet", lambda t: ["--run", str(t), "--eval", str(t / "eval.json"), "--out", str(t / "w.safetensors")],
        "eval.json|best"),
    "ship_dfnet: weights that do not record their run": (
        "ship_dfnet", lambda t: ["--run", str(t), "--weights", str(_bare_weights(t)), "--eval", str(t / "eval.json"),
                                 "--out", str(t / "w.safetensors")], "does not record its training run"),
}


def _bare_weights(tmp_path):
    """Weights saved without a training run's metadata, as a checkpoint's model.safetensors is."""
    path = tmp_path / "model.safetensors"
    save_weights(DFNet(hidden=8, num_layers=1, growth=4), path, metadata={"epoch": 3})
    return path


@pytest.mark.parametrize("row", list(SCRIPT_ROWS))
def test_scripts_print_one_line_naming_the_path(tmp_path, row):
    import re
    import signal

    name, argv, match = SCRIPT_ROWS[row]
    handler = signal.getsignal(signal.SIGTERM)  # generate_dataset installs its own
    try:
        with pytest.raises(SystemExit) as info:
            load_script(name).main(argv(tmp_path))
    finally:
        signal.signal(signal.SIGTERM, handler)
    message = str(info.value.code)
    assert message.startswith("error: ") and "\n" not in message and re.search(match, message), message


# ---- the gymnasium env --------------------------------------------------------------------

@pytest.fixture(scope="module")
def env():
    from envs.transparent_grasp import TransparentGraspEnv

    e = TransparentGraspEnv(camera="ideal", image_size=(64, 36), scene_type="isolated", num_objects=1, max_steps=3)
    e.reset(seed=0)
    yield e
    e.close()


def _action(**changes):
    a = np.array([0.0, 0.0, 0.5, 0, 0, 1, 0, 1, 0, 0.05, 0.0], dtype=np.float32)
    for index, value in changes.items():
        a[int(index[1:])] = value
    return a


ENV_ROWS = {
    "width 0.5 m (outside the space)": (_action(i9=0.5), r"action\[9\] \(width\) = 0.5 is outside"),
    "position 3 m away": (_action(i2=3.0), r"action\[2\] \(tz\) = 3 is outside"),
    "wrong shape": (np.zeros(5, np.float32), r"shape \(11,\)"),
    "NaN": (_action(i4=np.nan), r"NaN or inf at \['4 \(ay\)'\]"),
    "zero approach axis": (_action(i5=0.0), "approach axis"),
    "closing parallel to approach": (np.array([0, 0, 0.5, 0, 0, 1, 0, 0, 1, 0.05, 0], np.float32), "parallel"),
    "string dtype": (np.array(["a"] * 11), "real numbers"),
}


@pytest.mark.parametrize("row", list(ENV_ROWS))
def test_env_rejects_actions_without_counting_them(env, row):
    from envs.action_check import InvalidActionError

    action, match = ENV_ROWS[row]
    before = env.unwrapped.state.attempts
    with pytest.raises(InvalidActionError, match=match):
        env.step(action)
    assert env.unwrapped.state.attempts == before


def test_generate_rejects_worker_counts(tmp_path):
    from sim.generate import generate, preset

    with pytest.raises(ValueError, match="workers must be an int >= 1, got 0"):
        generate(tmp_path, preset("tiny"), workers=0)


def test_cli_error_line_names_the_path():
    from transcg.cli import error_line

    err = PermissionError(13, "Permission denied", "/data/out/x.png")
    assert error_line(err) == "error: Permission denied: /data/out/x.png"
    assert error_line(ValueError("--objects must be N")) == "error: --objects must be N"


def test_pickle_is_never_executed(tmp_path):
    class Boom:
        def __reduce__(self):
            return (exec, ("raise SystemExit('executed')",))

    p = tmp_path / "evil.safetensors"
    p.write_bytes(pickle.dumps(Boom(), protocol=2))
    with pytest.raises(WeightsFileError, match="evil.safetensors"):
        load_dfnet(p)
