"""Fast DFNet inference paths: BatchNorm folding, channels-last, bf16 (AMX), torch.compile.

:func:`build_inference_model` turns a trained :class:`transcg.model.DFNet` into an inference-only
module with the same interface (rgb (B,3,H,W) in [0,1], depth (B,H,W) metres -> (B,H,W) float32
metres). The maths is unchanged; only the arithmetic precision and memory layout differ, so the
metrics must match fp32 (``scripts/bench_dfnet.py`` checks that they do within 1 %).

Precisions: ``"fp32"`` (reference), ``"bf16"`` (bf16 weights and activations; fast on CPUs with
AMX and on recent GPUs), ``"int8"`` (int8 weights and activations through torch's oneDNN quantized
engine, :mod:`transcg.int8`: the fastest path on every CPU measured, AMX included), ``"winograd"``
(fp32 with NNPACK's Winograd 3×3 convolutions, NCHW, :mod:`transcg.winograd`), ``"auto"`` (int8 on
a CPU where it runs and the weights have an int8 calibration, or, without native bf16, get one
measured and checked within 1 % of fp32 now (:func:`resolve_dfnet_path`); else bf16 where the hardware has
native bf16 arithmetic: a CPU with AMX or AVX512_BF16 or a CUDA GPU with compute capability >= 8;
else winograd on a CPU where it beats oneDNN; else fp32; :func:`transcg.cpu.resolve_conv_path`).
On CPUs without oneDNN's fused ops (or without bf16) the same modules run plain ops.
"""

from __future__ import annotations

import copy
import warnings

import torch
from torch import nn

from transcg.cpu import fused_ops_run, resolve_conv_path
from transcg.int8 import AUTO_TOLERANCE, Int8Calibration, auto_calibrate, build_int8_dfnet, check_failed, find_calibration
from transcg.gated_dfnet import VARIANT_INFERENCE_PATH, GatedHeightDFNet
from transcg.model import DFNet
from transcg.winograd import WinogradDFNet


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """A deep copy of ``model`` (eval mode) with every Conv2d→BatchNorm2d and Linear→BatchNorm1d
    pair inside an ``nn.Sequential`` folded into the conv or linear layer (the BatchNorm becomes
    ``nn.Identity``). DFNet's fast paths and the grasp detector's both start from it."""
    model = copy.deepcopy(model).eval()
    fuse = ((nn.Conv2d, nn.BatchNorm2d, torch.nn.utils.fusion.fuse_conv_bn_eval),
            (nn.Linear, nn.BatchNorm1d, torch.nn.utils.fusion.fuse_linear_bn_eval))
    for module in model.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            for layer_type, bn_type, fused in fuse:
                if isinstance(module[i], layer_type) and isinstance(module[i + 1], bn_type):
                    module[i] = fused(module[i], module[i + 1])
                    module[i + 1] = nn.Identity()
    return model


class OffsetOutputConv(nn.Module):
    """The last (64 → 1) conv in low precision with the output rounded relative to ``offset_m``.

    A bf16 depth of about 1 m is rounded to steps of 4–8 mm. Here the conv's bias is shifted by
    ``offset_m`` (the middle of the working range) so that oneDNN rounds y − offset_m (|y − 0.9| ≤
    0.6 m in the range: ≤ 1.2 mm), then the offset and the bias's own rounding error are added back
    in float32. Output float32 (B, 1, H, W).
    """

    def __init__(self, conv: nn.Conv2d, dtype: torch.dtype, offset_m: float = 0.9):
        super().__init__()
        shifted = conv.bias.detach().float() - offset_m
        self.weight = nn.Parameter(conv.weight.detach().to(dtype), requires_grad=False)
        self.bias = nn.Parameter(shifted.to(dtype), requires_grad=False)
        correction = offset_m + (shifted - shifted.to(dtype).float())
        self.register_buffer("correction", correction.reshape(1, -1, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.conv2d(x, self.weight, self.bias).float() + self.correction


class ConvReLU(nn.Module):
    """Conv2d followed by ReLU as one oneDNN call (post-op fusion) on CPU; plain ops elsewhere."""

    def __init__(self, conv: nn.Conv2d):
        super().__init__()
        self.weight = nn.Parameter(conv.weight.detach().clone(), requires_grad=False)
        self.bias = nn.Parameter(conv.bias.detach().clone(), requires_grad=False)
        self.stride, self.padding = list(conv.stride), list(conv.padding)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.device.type == "cpu" and fused_ops_run(x.dtype):
            return torch.ops.mkldnn._convolution_pointwise(
                x, self.weight, self.bias, self.padding, self.stride, [1, 1], 1, "relu", [], "")
        return torch.relu_(torch.nn.functional.conv2d(x, self.weight, self.bias, self.stride, self.padding))


class ChannelsLastPixelShuffle(nn.Module):
    """PixelShuffle(2) for NHWC tensors whose channels are ordered (i, j, c) instead of (c, i, j).

    With that order the shuffle is one vectorised permute of contiguous C-element rows;
    :func:`_reorder_for_shuffle` permutes the producing conv's output channels to match.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, c4, h, w = x.shape
        c = c4 // 4
        y = x.permute(0, 2, 3, 1).reshape(n, h, w, 2, 2, c).permute(0, 1, 3, 2, 4, 5)
        return y.reshape(n, 2 * h, 2 * w, c).permute(0, 3, 1, 2)


def _reorder_for_shuffle(conv: nn.Conv2d) -> nn.Conv2d:
    """Copy of ``conv`` with output channel c·4 + i·2 + j moved to (i·2 + j)·C + c."""
    out = copy.deepcopy(conv)
    c = conv.out_channels // 4
    order = torch.arange(conv.out_channels).reshape(c, 4).t().reshape(-1)
    out.weight.data = conv.weight.data[order].clone()
    out.bias.data = conv.bias.data[order].clone()
    return out


def fuse_for_inference(folded: nn.Module) -> nn.Module:
    """Replace (conv, Identity, ReLU) triples of a BN-folded DFNet with :class:`ConvReLU` and each
    DUC's (conv-ReLU, PixelShuffle) with a channel-reordered conv + :class:`ChannelsLastPixelShuffle`.
    Modifies and returns ``folded``."""
    for module in list(folded.modules()):
        if not isinstance(module, nn.Sequential):
            continue
        if len(module) == 2 and isinstance(module[1], nn.PixelShuffle) and _is_conv_relu(module[0]):
            if module[1].upscale_factor == 2:
                module[0] = ConvReLU(_reorder_for_shuffle(module[0][0]))
                module[1] = ChannelsLastPixelShuffle()
            continue
    for module in list(folded.modules()):
        for name, child in list(module.named_children()):
            if _is_conv_relu(child):
                setattr(module, name, ConvReLU(child[0]))
    return folded


def _is_conv_relu(m: nn.Module) -> bool:
    return (isinstance(m, nn.Sequential) and len(m) == 3 and isinstance(m[0], nn.Conv2d)
            and isinstance(m[1], nn.Identity) and isinstance(m[2], nn.ReLU) and m[0].bias is not None)


class InferenceDFNet(nn.Module):
    """An eval-only DFNet in a chosen dtype and memory layout; float32 metres out.

    Call it under ``torch.inference_mode()`` (it does not track gradients for you).

    Args:
        model: a trained DFNet (not modified).
        dtype: torch.float32 or torch.bfloat16 for weights and activations.
        channels_last: use NHWC activations (faster with oneDNN on CPU and cuDNN on GPU).
        fuse: fuse conv+ReLU (oneDNN post-op) and reorder the DUC shuffle (channels-last only).
    """

    def __init__(self, model: DFNet, dtype: torch.dtype = torch.float32, channels_last: bool = True,
                 fuse: bool = True):
        super().__init__()
        memory_format = torch.channels_last if channels_last else torch.contiguous_format
        net = fold_batchnorm(model)
        final_conv = copy.deepcopy(net.head[-1]).float()
        net = (fuse_for_inference(net) if channels_last and fuse else net).to(dtype=dtype, memory_format=memory_format)
        if dtype != torch.float32:
            # a residual DFNet's last conv gives a correction around 0 m, which bf16 rounds finely
            offset_m = 0.0 if net.residual else 0.9
            net.head[-1] = OffsetOutputConv(final_conv, dtype, offset_m).to(memory_format=memory_format)
        self.net = net
        self.dtype = dtype
        self.memory_format = memory_format

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        rgb = rgb.to(self.dtype).contiguous(memory_format=self.memory_format)
        # depth stays float32: DFNet.forward casts it to the features' dtype, and a residual DFNet
        # adds it in float32 (in bf16 it would be rounded to 4–8 mm)
        return self.net(rgb, depth.float()).float()


class VariantInference(nn.Module):
    """A :class:`transcg.gated_dfnet.GatedHeightDFNet` for inference at ``VARIANT_INFERENCE_PATH`` (fp32):
    BatchNorm folded, conv+ReLU fused, NHWC; its ``forward`` without ``return_parts``."""

    def __init__(self, model: GatedHeightDFNet):
        super().__init__()
        self.net = fuse_for_inference(fold_batchnorm(model)).to(memory_format=torch.channels_last)
        self.dtype = torch.float32

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor, intrinsics=None, plane=None) -> torch.Tensor:
        rgb = rgb.float().contiguous(memory_format=torch.channels_last)
        return self.net(rgb, depth.float(), intrinsics, plane)


def takes_intrinsics(net: nn.Module) -> bool:
    """Whether an inference network is a variant's (fp32 :class:`VariantInference` or its int8
    ``GatedHeightDFNet``), whose forward rays the table plane through the camera's intrinsics."""
    return isinstance(net, (VariantInference, GatedHeightDFNet))


def auto_calibrates(device: str | torch.device = "cpu", compile: bool = False) -> bool:
    """Whether ``precision="auto"`` calibrates int8 for weights that carry no calibration here
    (:func:`resolve_dfnet_path`): where int8 runs and the path without it would be fp32 or winograd
    (no native bf16), int8 is the fast path."""
    return (resolve_conv_path("auto", device, compile) == "int8"
            and resolve_conv_path("auto", device, compile, int8_calibrated=False) in ("winograd", "fp32"))


def resolve_dfnet_path(model: DFNet, precision: str = "auto", device: str | torch.device = "cpu",
                       compile: bool = False, int8_calibration: Int8Calibration | None = None, weights_path=None,
                       int8_frames=None) -> tuple[str, Int8Calibration | None]:
    """The inference path of ``model`` (one of :data:`transcg.cpu.CONV_PATHS`) and, for "int8",
    its activation scales.

    "auto" where int8 runs (:func:`transcg.cpu.resolve_conv_path`): the weights' calibration
    (``int8_calibration``, else :func:`transcg.int8.find_calibration` beside ``weights_path``, packaged
    or cached); weights without one, on a CPU without native bf16, are calibrated now
    (:func:`transcg.int8.auto_calibrate`: on ``int8_frames`` or the packaged held-out sample, checked
    against fp32 within 1 %, cached beside the weights, once). A calibration whose check failed gives
    the fastest fp32 path with a RuntimeWarning. Explicit precisions are
    :func:`transcg.cpu.resolve_conv_path`'s. A ``GatedHeightDFNet``: :func:`_variant_path`.
    """
    device = torch.device(device)
    if isinstance(model, GatedHeightDFNet):
        return _variant_path(model, precision, device, compile, int8_calibration, weights_path)
    if precision != "auto" or resolve_conv_path("auto", device, compile) != "int8":
        path = resolve_conv_path(precision, device, compile, int8_calibrated=int8_calibration is not None)
        if path == "int8" and int8_calibration is None:
            int8_calibration = find_calibration(model, weights_path)  # None: build_int8_dfnet's synthetic frames
        return path, int8_calibration
    calibration = int8_calibration or find_calibration(model, weights_path)
    without = resolve_conv_path("auto", device, compile, int8_calibrated=False)
    if calibration is None and auto_calibrates(device, compile):
        try:
            calibration = auto_calibrate(model, weights_path, int8_frames)
        except OSError as err:  # an install without the held-out sample: the fp32 path, not a crash
            warnings.warn(f"no int8 calibration for these DFNet weights and none could be measured ({err}); "
                          f"running {without}", RuntimeWarning, stacklevel=3)
            return without, None
    if calibration is not None and check_failed(calibration):
        auto = "auto_check" in calibration.info
        check = calibration.info["auto_check" if auto else "test_comparison"]
        frames = f"{check['frames']} held-out" if auto else f"{check['samples']} test"
        warnings.warn(f"int8 DFNet of these weights is {100 * check['max_relative_metric_diff']:.1f} % off fp32 on "
                      f"{frames} frames (more than {100 * AUTO_TOLERANCE:.0f} %); running "
                      f"{without} instead (scripts/calibrate_int8.py calibrates on your own data)",
                      RuntimeWarning, stacklevel=3)
        return without, None
    return resolve_conv_path("auto", device, compile, int8_calibrated=calibration is not None), calibration


def _variant_path(model, precision, device, compile, int8_calibration, weights_path) -> tuple[str, Int8Calibration | None]:
    """A ``GatedHeightDFNet``'s path: "int8" (its backbone, :func:`transcg.int8.quantised_part`) when
    asked for, or for "auto" where int8 runs and the weights carry a calibration whose recorded
    comparison with fp32 passed (:func:`transcg.int8.check_failed`); else fp32 (DFNet's bf16 and
    Winograd paths are DFNet's own). "auto" never calibrates a variant on the fly: its gate
    makes int8 drift past the 1 % bar more often than DFNet (docs/cpu.md)."""
    if precision == "int8":
        resolve_conv_path("int8", device, compile)  # raises where int8 cannot run
        return "int8", int8_calibration or find_calibration(model, weights_path)
    if precision == "auto" and resolve_conv_path("auto", device, compile, int8_calibrated=True) == "int8":
        calibration = int8_calibration or find_calibration(model, weights_path)
        if calibration is not None and not check_failed(calibration):
            return "int8", calibration
    return VARIANT_INFERENCE_PATH, None


def build_inference_model(
    model: DFNet, precision: str = "auto", device: str | torch.device = "cpu", compile: bool = False,
    int8_calibration: Int8Calibration | None = None, weights_path=None, int8_frames=None,
) -> nn.Module:
    """An inference module for ``model`` on ``device`` at ``precision`` (see module docstring).

    ``compile=True`` wraps it in ``torch.compile`` (inductor; needs a C++ compiler on CPU, and the
    first call takes about a minute on 2 cores); it compiles the oneDNN network, so with it "auto"
    never picks int8 or winograd. ``int8_calibration``: the int8 path's activation scales; None:
    found beside ``weights_path``, packaged or cached, and for "auto" on a CPU without native bf16
    measured once on ``int8_frames`` or the held-out sample (:func:`resolve_dfnet_path`). The
    module's ``dtype`` is float32 or bfloat16.
    """
    device = torch.device(device)
    path, int8_calibration = resolve_dfnet_path(model, precision, device, compile, int8_calibration, weights_path,
                                                int8_frames)
    if path == "int8":
        return build_int8_dfnet(model, int8_calibration, weights_path)
    if isinstance(model, GatedHeightDFNet):  # DFNet's bf16 and Winograd paths are DFNet's own
        return VariantInference(model).to(device).eval()
    if path == "winograd":
        return WinogradDFNet(fold_batchnorm(model)).eval()
    dtype = torch.bfloat16 if path == "bf16" else torch.float32
    # torch.compile does its own conv+ReLU fusion; it gets the plain folded network
    fast = InferenceDFNet(model, dtype=dtype, channels_last=True, fuse=not compile).to(device).eval()
    if compile:
        import torch._inductor.config as inductor_config

        inductor_config.freezing = True
        fast = torch.compile(fast)
    return fast
