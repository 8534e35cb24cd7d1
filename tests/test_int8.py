"""The int8 DFNet path (transcg.int8): the traced network, its calibration, the shipped scales, and
how transcg.cpu chooses it. Runs under `make test` and, restricted to AVX2, `make test-avx2`."""

import copy
import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from transcg import cpu, int8
from transcg.benchmark import METRIC_FLOORS, synthetic_batch
from transcg.cpu import UnsupportedPrecisionError, resolve_conv_path
from transcg.fast_inference import build_inference_model, resolve_dfnet_path
from transcg.infer import DepthCompleter, paper_weights_path
from transcg.metrics import METRIC_NAMES, compute_metrics
from dfnet_fixtures import dfnet_with_batchnorm_statistics
from transcg.model import DFNet
from transcg.weights_io import load_dfnet

requires_int8 = pytest.mark.skipif(not cpu.cpu_features().int8, reason=cpu.cpu_features().int8_missing or "no int8")

#: A D435 test-split sample at 320×240 (scripts/export_dfnet_sample.py), also used by test_infer.
SAMPLE = Path(__file__).parent / "data" / "dfnet_sample.npz"


@pytest.fixture(autouse=True)
def _quiet_torch_ao():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)  # torch.ao's own notice
        yield


@pytest.fixture(scope="module")
def tiny():
    """A small DFNet whose BatchNorms have non-trivial statistics and affine terms (folding matters)."""
    return dfnet_with_batchnorm_statistics(*_inputs(2, 64, 80, seed=1), hidden=16, num_layers=2, growth=4)


def _inputs(b, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g), 0.3 + 1.2 * torch.rand(b, h, w, generator=g)


#: Calibration frames for the tiny network (small: the tests stay fast).
TINY_FRAMES = int8.synthetic_frames(2, 80, 64)


@pytest.fixture(scope="module")
def tiny_prepared(tiny):
    """The traced network with its observers filled by TINY_FRAMES (what ``calibrate`` does)."""
    prepared = int8.prepare(tiny)
    with torch.inference_mode():
        for rgb, depth in TINY_FRAMES:
            prepared(rgb, depth[:, None])
    return prepared


@pytest.fixture(scope="module")
def tiny_calibration(tiny, tiny_prepared):
    return int8.calibration_of(tiny_prepared, tiny)


def _features(monkeypatch, **changes):
    fake = dataclasses.replace(cpu.cpu_features(), **changes)
    monkeypatch.setattr(cpu, "cpu_features", lambda: fake)


def test_traced_float_network_matches_dfnet(tiny, tiny_prepared, one_torch_thread):
    """The network that is quantised (BatchNorm folded, fused pairs, DUC channels reordered, each
    block's own resized depth) computes DFNet's function: the prepared graph's observers pass
    values through unchanged."""
    rgb, depth = _inputs(2, 48, 64, seed=2)
    with torch.inference_mode():
        ref = tiny(rgb, depth)
        out = copy.deepcopy(tiny_prepared)(rgb, depth[:, None])[:, 0]  # a copy: running it updates the observers
    assert (out - ref).abs().max() <= 1e-4 * ref.std()


@requires_int8
def test_saved_scales_rebuild_the_calibrated_network_exactly(tiny, tiny_prepared, tmp_path, one_torch_thread):
    """Building from a calibration file gives bit-for-bit the network converted straight after calibrating."""
    from torch.ao.quantization.quantize_fx import convert_fx

    calibration = int8.calibration_of(tiny_prepared, tiny)
    loaded = int8.Int8Calibration.load(calibration.save(tmp_path / "tiny.int8.json"))
    assert loaded.scales == calibration.scales and loaded.fingerprint == int8.weights_fingerprint(tiny)
    with int8.quantized_engine("onednn"):
        direct = convert_fx(copy.deepcopy(tiny_prepared))
    net = int8.build_int8_dfnet(tiny, loaded)
    rgb, depth = _inputs(1, 64, 80, seed=3)
    with torch.inference_mode():
        out, ref = net(rgb, depth), direct(rgb, depth[:, None])[:, 0]
    assert torch.equal(out, ref)
    assert out.shape == (1, 64, 80) and out.dtype == torch.float32


@requires_int8
def test_int8_handles_any_size_and_batches(tiny, tiny_calibration, one_torch_thread):
    net = int8.build_int8_dfnet(tiny, tiny_calibration)
    rgb, depth = _inputs(2, 37, 50, seed=4)
    with torch.inference_mode():
        batch = net(rgb, depth)
        single = torch.cat([net(rgb[i:i + 1], depth[i:i + 1]) for i in range(2)])
    assert batch.shape == (2, 37, 50) and torch.equal(batch, single)


def _relative_metric_diffs(metrics: dict, reference: dict) -> dict:
    return {k: abs(metrics[k] - reference[k]) / max(abs(reference[k]), METRIC_FLOORS[k]) for k in METRIC_NAMES}


@requires_int8
def test_shipped_weights_int8_close_to_fp32_on_the_test_sample(one_torch_thread):
    """The packaged scales fit the packaged weights and, on a held-out test frame and its mirror
    image, int8 stays close to fp32. The 1 % bar is on the whole test split (the file records the
    script's comparison: 0.53 % over 228 frames); one frame's metrics move more (δ1.05 counts pixels
    near a threshold), measured 2.5 % and 1.6 %, so a frame gets 3 %."""
    calibration = int8.Int8Calibration.load(int8.packaged_calibration_path())
    comparison = calibration.info["test_comparison"]
    assert comparison["samples"] >= 40 and comparison["max_relative_metric_diff"] < 0.01
    model = load_dfnet(paper_weights_path())
    net = int8.build_int8_dfnet(model)  # finds the packaged scales by the weights' fingerprint
    assert net.calibration.fingerprint == calibration.fingerprint
    sample = np.load(SAMPLE)
    rgb = torch.from_numpy(sample["rgb"]).permute(2, 0, 1)[None].float() / 255
    depth, gt = torch.from_numpy(sample["depth"])[None], torch.from_numpy(sample["depth_gt"])[None]
    mask = torch.from_numpy(sample["mask"])[None] & (gt > 0)
    for flip in (False, True):
        f = (lambda x: x.flip(-1)) if flip else (lambda x: x)
        with torch.inference_mode():
            ref, out = model(f(rgb), f(depth)), net(f(rgb), f(depth))
        diffs = _relative_metric_diffs(compute_metrics(out, f(gt), f(mask)), compute_metrics(ref, f(gt), f(mask)))
        assert max(diffs.values()) < 0.03, diffs
        assert (out - ref).abs()[f(mask)].mean() < 0.010  # metres; measured 5–6 mm


def test_auto_picks_int8_where_it_runs_and_the_weights_are_calibrated(monkeypatch):
    _features(monkeypatch, bf16=False, bf16_native=False, int8=True, nnpack=True, winograd_faster=True)
    assert resolve_conv_path("auto") == "int8"
    assert resolve_conv_path("auto", int8_calibrated=False) == "winograd"
    assert resolve_conv_path("fp32") == "fp32" and resolve_conv_path("int8") == "int8"
    assert resolve_conv_path("auto", compile=True) == "fp32"  # torch.compile traces neither
    _features(monkeypatch, bf16=True, bf16_native=True, int8=True)
    assert resolve_conv_path("auto") == "int8"  # AMX: int8 measured faster than bf16
    assert resolve_conv_path("auto", int8_calibrated=False) == "bf16"
    assert resolve_conv_path("auto", compile=True) == "bf16"
    _features(monkeypatch, bf16=False, bf16_native=False, int8=True, nnpack=False, winograd_faster=False)
    assert resolve_conv_path("auto") == "int8"  # AVX-512 without bf16: measured faster than fp32 too


def test_auto_on_this_cpu_for_the_packaged_dfnet():
    """Under `make test` and `make test-avx2` (int8 on both where it runs): what DepthCompleter runs
    for the packaged exact DFNet, and for the shipped default (a GatedHeightDFNet): int8 where int8
    runs, since its packaged calibration passed the 1 % bar (docs/cpu.md#the-shipped-variant), else
    its fp32 path."""
    f = cpu.cpu_features()
    expected = "int8" if f.int8 else "bf16" if f.bf16_native else "winograd" if f.winograd_faster else "fp32"
    shipped = DepthCompleter(device="cpu", image_size=(64, 48))
    assert shipped.precision == ("int8" if f.int8 else "fp32")
    completer = DepthCompleter(paper_weights_path(), device="cpu", image_size=(64, 48))
    assert completer.precision == expected
    if expected == "int8":
        assert isinstance(completer.net, int8.Int8DFNet)
    if f.onednn_isa.upper() == "AVX2":
        assert expected == "int8"  # the restriction CI uses for AMD/older Intel CPUs


@pytest.fixture
def uncalibrated(monkeypatch, tmp_path, tiny):
    """This CPU as one without native bf16 where int8 runs; the held-out sample as TINY_BATCH; the
    user cache in tmp; ``tiny`` saved as weights of its own (no calibration anywhere)."""
    from transcg.weights_io import save_weights

    _features(monkeypatch, bf16=False, bf16_native=False, int8=True, winograd_faster=cpu.cpu_features().nnpack)
    monkeypatch.setattr(int8, "heldout_batch", lambda path=None: TINY_BATCH)
    monkeypatch.setenv(int8.CACHE_ENV, str(tmp_path / "cache"))
    weights = tmp_path / "run" / "best.safetensors"
    weights.parent.mkdir()
    save_weights(tiny, weights)
    return weights


#: The held-out sample for the tiny network (synthetic, small: the tests stay fast).
TINY_BATCH = synthetic_batch(2, 80, 64, seed=5)


@requires_int8
def test_auto_calibrates_weights_without_scales_once_and_caches_them_beside(uncalibrated, monkeypatch, tiny):
    """Weights the project has never seen get int8 from "auto": calibrated on the held-out sample,
    checked against fp32 (the six metrics), written to <stem>.int8.json with the weights' sha256."""
    monkeypatch.setattr(int8, "AUTO_TOLERANCE", 1.0)  # the check's verdict is the next test's subject
    net = build_inference_model(tiny, "auto", weights_path=uncalibrated)
    assert isinstance(net, int8.Int8DFNet)
    saved = uncalibrated.with_name("best.int8.json")
    loaded = int8.Int8Calibration.load(saved)
    assert loaded.fingerprint == int8.weights_fingerprint(tiny) and loaded.info["data"] == int8.HELDOUT_SAMPLE
    check = loaded.info["auto_check"]
    assert check["passed"] and check["frames"] == 2 and set(METRIC_NAMES) <= set(check["fp32"])
    monkeypatch.setattr(int8, "calibrate", lambda *a, **k: pytest.fail("calibrated a second time"))
    again = DepthCompleter(uncalibrated, device="cpu", image_size=(80, 64))
    assert again.precision == "int8" and again.net.calibration.scales == loaded.scales


@requires_int8
def test_a_failed_check_falls_back_to_fp32_with_a_warning_and_is_remembered(uncalibrated, monkeypatch, tiny):
    monkeypatch.setattr(int8, "AUTO_TOLERANCE", -1.0)  # no int8 is that close
    expected = "winograd" if cpu.cpu_features().nnpack else "fp32"
    with pytest.warns(RuntimeWarning, match=f"off fp32 on 2 held-out frames.*running {expected}"):
        completer = DepthCompleter(uncalibrated, device="cpu", image_size=(80, 64))
    assert completer.precision == expected and not isinstance(completer.net, int8.Int8DFNet)
    assert int8.check_failed(int8.Int8Calibration.load(uncalibrated.with_name("best.int8.json")))
    monkeypatch.setattr(int8, "calibrate", lambda *a, **k: pytest.fail("calibrated a second time"))
    with pytest.warns(RuntimeWarning, match="off fp32"):
        assert resolve_dfnet_path(tiny, "auto", weights_path=uncalibrated) == (expected, None)
    assert isinstance(build_inference_model(tiny, "int8", weights_path=uncalibrated), int8.Int8DFNet)  # asked for


@requires_int8
def test_a_read_only_weights_folder_caches_in_the_user_dir_and_nowhere_is_no_crash(uncalibrated, monkeypatch, tiny,
                                                                                 tmp_path):
    monkeypatch.setattr(int8, "AUTO_TOLERANCE", 1.0)
    save = int8.Int8Calibration.save

    def read_only(folder):
        def fake(self, path):
            if Path(path).parent == folder:
                raise PermissionError(13, "Permission denied", str(path))  # root ignores chmod: refuse here
            return save(self, path)
        return fake

    monkeypatch.setattr(int8.Int8Calibration, "save", read_only(uncalibrated.parent))
    path, calibration = resolve_dfnet_path(tiny, "auto", weights_path=uncalibrated)
    cached = tmp_path / "cache" / f"{int8.weights_fingerprint(tiny)}.int8.json"
    assert path == "int8" and cached.is_file() and not uncalibrated.with_name("best.int8.json").exists()
    assert int8.find_calibration(tiny, uncalibrated).scales == calibration.scales  # found in the cache next time
    cached.unlink()
    monkeypatch.setattr(int8.Int8Calibration, "save", lambda self, path: (_ for _ in ()).throw(OSError(30, "RO", path)))
    with pytest.warns(RuntimeWarning, match="kept in memory"):
        assert resolve_dfnet_path(tiny, "auto", weights_path=uncalibrated)[0] == "int8"


@requires_int8
def test_auto_calibrates_on_the_frames_the_user_passes(uncalibrated, monkeypatch, tiny):
    monkeypatch.setattr(int8, "AUTO_TOLERANCE", 1.0)
    frames = int8.synthetic_frames(1, 80, 64, seed=9)
    completer = DepthCompleter(uncalibrated, device="cpu", image_size=(80, 64), int8_frames=frames)
    assert completer.precision == "int8"
    assert completer.net.calibration.info["data"] == "frames passed by the caller"
    assert completer.net.calibration.info["frames"] == 1


def test_the_held_out_sample_is_packaged_and_reads_as_a_batch():
    batch = int8.heldout_batch()
    n, _, h, w = batch["rgb"].shape
    assert (h, w) == (240, 320) and n >= 8 and batch["mask"].dtype == torch.bool
    assert batch["depth"].shape == batch["depth_gt"].shape == batch["mask"].shape == (n, h, w)
    assert 0.3 < float(batch["depth_gt"][batch["mask"]].median()) < 1.5 and batch["mask"].any(dim=(1, 2)).all()


@requires_int8
def test_explicit_int8_without_scales_still_uses_synthetic_frames(monkeypatch, tiny):
    _features(monkeypatch, bf16=False, bf16_native=False, int8=True, winograd_faster=cpu.cpu_features().nnpack)
    monkeypatch.setattr(int8, "synthetic_frames", lambda: TINY_FRAMES)  # the 320×240 ones take longer
    with pytest.warns(RuntimeWarning, match="calibrate_int8"):
        explicit = build_inference_model(tiny, "int8")
    assert isinstance(explicit, int8.Int8DFNet) and explicit.calibration.info["data"] == "transcg.int8.synthetic_frames"


def test_int8_where_it_cannot_run_is_a_clear_error_and_auto_falls_back(monkeypatch):
    _features(monkeypatch, bf16=False, bf16_native=False, int8=False, int8_missing="oneDNN int8 convolution failed",
              nnpack=True, winograd_faster=True)
    with pytest.raises(UnsupportedPrecisionError, match="oneDNN int8 convolution failed"):
        resolve_conv_path("int8")
    assert resolve_conv_path("auto") == "winograd"
    _features(monkeypatch, int8=True)
    with pytest.raises(UnsupportedPrecisionError, match="on a CPU"):
        resolve_conv_path("int8", "cuda")
    with pytest.raises(ValueError, match="torch.compile"):
        build_inference_model(DFNet(), "int8", compile=True)


@requires_int8
def test_scales_of_other_weights_or_files_are_refused(tiny, tiny_calibration, tmp_path):
    other = DFNet(hidden=16, num_layers=2, growth=4).eval()
    with pytest.raises(int8.Int8CalibrationError, match="other weights"):
        int8.build_int8_dfnet(other, tiny_calibration)
    bad = tmp_path / "bad.int8.json"
    bad.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(int8.Int8CalibrationError, match="bad.int8.json"):
        int8.Int8Calibration.load(bad)
    wider = DFNet(hidden=16, num_layers=3, growth=4).eval()  # another graph: more observers
    wrong_graph = dataclasses.replace(tiny_calibration, fingerprint=int8.weights_fingerprint(wider))
    with pytest.raises(int8.Int8CalibrationError, match="calibrate_int8"):
        int8.build_int8_dfnet(wider, wrong_graph)
    assert int8.find_calibration(tiny) is None
    assert int8.calibration_path("runs/x/best.safetensors") == Path("runs/x/best.int8.json")


def test_the_probe_runs_under_the_avx2_restriction():
    """oneDNN has int8 kernels for every x86-64 ISA from SSE4.1 up; the probe must say so where
    ONEDNN_MAX_CPU_ISA=AVX2 (the CI restriction) as unrestricted."""
    f = cpu.cpu_features()
    assert f.int8 == (not f.int8_missing)
    assert "int8" in f.to_dict()
    if f.onednn_isa.upper() == "AVX2":
        assert f.int8, f.int8_missing


@pytest.fixture(scope="module")
def tiny_variant(tiny):
    """A GatedHeightDFNet on the tiny backbone, its output conv perturbed so that gate and height vary."""
    from transcg.gated_dfnet import GatedHeightConfig, GatedHeightDFNet

    net = GatedHeightDFNet(GatedHeightConfig(hidden=16, num_layers=2, growth=4))
    net.load_backbone(tiny)
    with torch.no_grad():
        torch.manual_seed(3)
        net.backbone.head[-1].weight.normal_(0, 0.05)
    return net.eval()


@requires_int8
def test_a_variant_runs_its_backbone_in_int8_close_to_fp32(tiny_variant, one_torch_thread):
    """Calibration and fingerprint are the backbone's; the table plane, gate and height stay fp32."""
    calibration = int8.calibrate(tiny_variant, TINY_FRAMES)
    assert calibration.fingerprint == int8.weights_fingerprint(tiny_variant.backbone)
    net = int8.build_int8_dfnet(tiny_variant, calibration)
    assert isinstance(net.backbone, int8.Int8DFNet) and not isinstance(tiny_variant.backbone, int8.Int8DFNet)
    rgb, depth = TINY_FRAMES[0]
    with torch.inference_mode():
        ref, out = tiny_variant(rgb, depth), net(rgb, depth)
    assert out.shape == ref.shape and (out - ref).abs().mean() < 0.02  # metres, on random weights


@requires_int8
def test_a_height_input_variant_is_calibrated_on_the_heights_its_backbone_reads(tiny, one_torch_thread):
    from transcg.gated_dfnet import GatedHeightConfig, GatedHeightDFNet

    net = GatedHeightDFNet(GatedHeightConfig(hidden=16, num_layers=2, growth=4, backbone_input="height"))
    net.load_backbone(tiny)
    net.eval()
    heights = []
    for rgb, depth in TINY_FRAMES:
        frame = net.table_frame(depth, None, None)
        assert frame[1].all()  # the synthetic table is found
        heights.append((rgb, net.backbone_input(depth, frame)))
    scales = int8.calibrate(net, TINY_FRAMES).scales
    assert scales == int8.calibrate(net.backbone, heights).scales
    assert scales != int8.calibrate(net.backbone, TINY_FRAMES).scales


@requires_int8
def test_auto_gives_a_variant_int8_only_for_a_calibration_that_passed(tiny_variant, tmp_path, monkeypatch):
    from transcg.weights_io import save_weights

    weights = tmp_path / "variant.safetensors"
    save_weights(tiny_variant, weights)
    monkeypatch.setattr(int8, "calibrate", lambda *a, **k: pytest.fail("auto calibrated a variant"))
    assert resolve_dfnet_path(tiny_variant, "auto", weights_path=weights) == ("fp32", None)
    assert not int8.calibration_path(weights).exists()
    monkeypatch.undo()
    calibration = int8.calibrate(tiny_variant, TINY_FRAMES)
    for diff, expected in ((0.004, "int8"), (0.025, "fp32")):
        calibration.info["test_comparison"] = {"samples": 12, "max_relative_metric_diff": diff}
        calibration.save(int8.calibration_path(weights))
        assert resolve_dfnet_path(tiny_variant, "auto", weights_path=weights)[0] == expected
    # asked for, int8 runs whatever the comparison said
    assert isinstance(build_inference_model(tiny_variant, "int8", weights_path=weights).backbone, int8.Int8DFNet)


def test_a_failed_packaged_comparison_counts_as_a_failed_check():
    calibration = int8.Int8Calibration("0" * 64, {}, {}, int8.Int8Config(), {})
    assert not int8.check_failed(calibration)
    calibration.info["test_comparison"] = {"max_relative_metric_diff": int8.AUTO_TOLERANCE + 0.001}
    assert int8.check_failed(calibration)
    calibration.info["auto_check"] = {"passed": True}  # the check made on this machine decides
    assert not int8.check_failed(calibration)


@requires_int8
def test_depth_completer_hands_the_int8_variant_the_intrinsics(tiny_variant, tmp_path, one_torch_thread):
    """The int8 variant rays its table plane through the caller's K like the fp32 one."""
    from transcg.weights_io import save_weights

    weights = tmp_path / "variant.safetensors"
    save_weights(tiny_variant, weights)
    int8.calibrate(tiny_variant, TINY_FRAMES).save(int8.calibration_path(weights))
    rgb = (TINY_FRAMES[0][0][0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    K = np.array([[60.0, 0, 40], [0, 60.0, 32], [0, 0, 1]])  # not the D435's default
    v, u = np.mgrid[0:64, 0:80]
    depth = (0.7 / (0.5 * (v - 32) / 60.0 + 0.866)).astype(np.float32)  # a table tilted 30° seen through K
    depth[20:40, 30:50] = 0  # a hole for the height head to fill
    runs = {p: DepthCompleter(weights, device="cpu", precision=p, image_size=(80, 64)) for p in ("fp32", "int8")}
    assert runs["int8"].precision == "int8"
    with_k = {p: c.complete(rgb, depth, K) for p, c in runs.items()}
    without = runs["int8"].complete(rgb, depth)
    assert np.abs(with_k["int8"] - with_k["fp32"]).mean() < np.abs(with_k["int8"] - without).mean()
