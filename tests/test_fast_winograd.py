"""The NNPACK Winograd DFNet path (transcg.winograd) and how transcg.cpu chooses it."""

import dataclasses

import pytest
import torch

from dfnet_fixtures import dfnet_with_batchnorm_statistics
from transcg import cpu
from transcg.cpu import UnsupportedPrecisionError, resolve_conv_path
from transcg.fast_inference import build_inference_model
from transcg.model import DFNet
from transcg.winograd import MIN_WINOGRAD_PIXELS, WinogradDFNet

requires_nnpack = pytest.mark.skipif(not cpu.cpu_features().nnpack,
                                     reason="PyTorch has no NNPACK here, or NNPACK does not support this CPU")


def _inputs(b, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g), 0.5 + torch.rand(b, h, w, generator=g)


@pytest.fixture(scope="module")
def model():
    """A small DFNet (32 hidden channels: NNPACK; growth 12: shifted GEMM) whose BatchNorms have
    non-trivial statistics and affine terms (folding matters)."""
    return dfnet_with_batchnorm_statistics(*_inputs(2, 96, 128, seed=1), hidden=32, num_layers=2, growth=12)


@requires_nnpack
@pytest.mark.parametrize("b,h,w", [(2, 96, 128), (1, 37, 50)])
def test_winograd_matches_plain_forward(model, b, h, w):
    """Within 1e-3 of the output's spread (measured 5e-6); a wrong weight, channel order or slice
    would be off by the spread itself. 96×128 puts the H/2 level (48×64) and the head on NNPACK."""
    assert 48 * 64 >= MIN_WINOGRAD_PIXELS
    rgb, depth = _inputs(b, h, w, seed=2)
    with torch.inference_mode():
        ref = model(rgb, depth)
        out = build_inference_model(model, "winograd")(rgb, depth)
    assert out.shape == ref.shape == (b, h, w) and out.dtype == torch.float32
    assert (out - ref).abs().max() <= 1e-3 * ref.std()


@requires_nnpack
def test_winograd_does_not_modify_the_model(model):
    before = {k: v.clone() for k, v in model.state_dict().items()}
    net = build_inference_model(model, "winograd")
    assert isinstance(net, WinogradDFNet) and net.dtype == torch.float32
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


def _features(monkeypatch, **changes):
    fake = dataclasses.replace(cpu.cpu_features(), **changes)
    monkeypatch.setattr(cpu, "cpu_features", lambda: fake)


def test_auto_picks_winograd_only_where_it_is_faster_and_bf16_is_not_native(monkeypatch):
    # int8 is off here: where it runs and the weights are calibrated, auto prefers it (tests/test_int8.py)
    _features(monkeypatch, bf16=False, bf16_native=False, nnpack=True, winograd_faster=True, int8=False)
    assert resolve_conv_path("auto") == "winograd"
    assert resolve_conv_path("fp32") == "fp32"  # explicit fp32 stays the direct reference
    _features(monkeypatch, bf16=False, bf16_native=False, nnpack=True, winograd_faster=False, int8=False)
    assert resolve_conv_path("auto") == "fp32"
    _features(monkeypatch, bf16=True, bf16_native=True, nnpack=True, winograd_faster=True, int8=False)
    assert resolve_conv_path("auto") == "bf16"


def test_winograd_without_nnpack_is_a_clear_error_and_auto_falls_back(monkeypatch):
    _features(monkeypatch, bf16=False, bf16_native=False, nnpack=False, winograd_faster=False, int8=False)
    with pytest.raises(UnsupportedPrecisionError, match="NNPACK"):
        resolve_conv_path("winograd")
    assert resolve_conv_path("auto") == "fp32"
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_conv_path("int4")


def test_winograd_is_never_picked_for_cuda_or_compile(monkeypatch):
    _features(monkeypatch, bf16=False, bf16_native=False, nnpack=True, winograd_faster=True)
    with pytest.raises(UnsupportedPrecisionError, match="on a CPU"):
        resolve_conv_path("winograd", "cuda")
    with pytest.raises(ValueError, match="torch.compile"):
        build_inference_model(DFNet(), "winograd", compile=True)


def test_onednn_restriction_decides_winograd():
    flags = ("avx2", "fma", "avx512f")
    assert cpu._onednn_has_avx512(flags, "")
    assert not cpu._onednn_has_avx512(flags, "AVX2")
    assert not cpu._onednn_has_avx512(("avx2", "fma"), "")


@requires_nnpack
def test_depth_completer_auto_runs_winograd_where_it_is_faster(monkeypatch, model):
    from transcg.infer import DepthCompleter

    _features(monkeypatch, bf16=False, bf16_native=False, nnpack=True, winograd_faster=True, int8=False)
    auto = DepthCompleter(model=model, device="cpu", precision="auto", image_size=(128, 96))
    assert auto.precision == "winograd" and isinstance(auto.net, WinogradDFNet)
    fp32 = DepthCompleter(model=model, device="cpu", precision="fp32", image_size=(128, 96))
    g = torch.Generator().manual_seed(4)
    rgb = (255 * torch.rand(96, 128, 3, generator=g)).to(torch.uint8).numpy()
    depth = (0.4 + torch.rand(96, 128, generator=g)).numpy()
    ref, out = fp32.complete(rgb, depth), auto.complete(rgb, depth)
    assert abs(out - ref).max() <= 1e-3 * ref.std()
