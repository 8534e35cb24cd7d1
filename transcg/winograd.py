"""DFNet inference with NNPACK's Winograd 3×3 convolutions: the fast fp32 path on AVX2-only CPUs.

On a CPU without AVX-512 or bf16 (an AMD EPYC, an older Intel) oneDNN's direct fp32 convolutions
are near the FLOP bound, and 85 % of DFNet's 22.3 GFLOP a frame are 3×3 stride-1 convolutions.
NNPACK (built into PyTorch's x86 wheels, AVX2+FMA kernels) computes those with the Winograd
transform F(6×6, 3×3), about 5× fewer multiplies, at an fp32 error of about 1e-5 relative per layer
(the metrics stay within 1 % of fp32: ``scripts/bench_dfnet.py`` checks it on every run).

:class:`WinogradDFNet` runs a BatchNorm-folded DFNet in NCHW, the only layout NNPACK takes:

- 3×3 stride-1 convolutions on maps of at least :data:`MIN_WINOGRAD_PIXELS` pixels: NNPACK, then an
  in-place ReLU (PyTorch's wrapper has no activation argument); those with few output channels
  (the dense layers' 48 → 12, a sixth of the FLOPs) as one GEMM over all nine taps plus nine
  shifted additions, which beat NNPACK there; the smallest maps and the stride-2 convolutions:
  PyTorch's ``conv2d``, where neither trick pays;
- 1×1 convolutions: one matrix multiply of (C_out, C_in) by the (C_in, H·W) map, no im2col copy;
- each dense block writes its layers' outputs into channel slices of one preallocated NCHW buffer
  (a channel slice of a batch-1 NCHW tensor is contiguous), instead of a ``torch.cat`` per layer;
- the DUC's output channels are reordered (i, j, c) so that PixelShuffle is one permute-copy.

The maths is DFNet's (:mod:`transcg.model`); only the convolution algorithm differs. Which path runs
where is :func:`transcg.cpu.resolve_conv_path`'s decision (docs/cpu.md has the figures). PyTorch sizes NNPACK's thread pool once
per process, from ``torch.get_num_threads()`` at the first NNPACK convolution: set the thread count
before the first inference.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from transcg.model import CDC, CDCU, DFNet

#: Smallest output map (pixels) whose 3×3 stride-1 convolutions go to NNPACK: at 60×80 and above
#: NNPACK was 1.5–2.5× faster than oneDNN for DFNet's 64-channel convolutions (AVX2, 1 thread).
MIN_WINOGRAD_PIXELS = 2400
#: Smallest map for the shifted-GEMM algorithm (:func:`_conv3x3_shifted_gemm`); below it (15×20)
#: plain ``conv2d`` was faster.
MIN_SHIFTED_GEMM_PIXELS = 600
#: Convolutions with at most this many output channels (the dense layers' 48 → 12) use the
#: shifted GEMM: NNPACK's tiles pay for themselves only with many output channels (it was 1.6–1.9×
#: slower there: 4.1 vs 2.5 ms at 120×160, 1.1 vs 0.6 ms at 60×80).
MAX_SHIFTED_GEMM_CHANNELS = 16


def _conv3x3_shifted_gemm(x: torch.Tensor, taps: torch.Tensor, bias: torch.Tensor, out: torch.Tensor) -> None:
    """A 3×3 stride-1 zero-padded convolution as one GEMM and nine shifted additions, into ``out``.

    x (1, C, h, w) contiguous; taps (9·O, C), rows ordered (ky, kx, o); bias (O,); out (1, O, h, w).
    The GEMM gives every tap's contribution at every pixel, z[ky, kx] (O, h, w); output pixel (y, x)
    sums z[ky, kx] at (y + ky − 1, x + kx − 1) over the taps that fall inside the map.
    """
    _, c, h, w = x.shape
    o = bias.numel()
    z = torch.mm(taps, x.reshape(c, h * w)).view(3, 3, o, h, w)
    acc = out[0]
    torch.add(z[1, 1], bias.view(o, 1, 1), out=acc)
    for ky in range(3):
        for kx in range(3):
            if (ky, kx) == (1, 1):
                continue
            dy, dx = ky - 1, kx - 1  # output (y, x) reads z at (y + dy, x + dx)
            rows_out, cols_out = slice(max(0, -dy), h - max(0, dy)), slice(max(0, -dx), w - max(0, dx))
            rows_in, cols_in = slice(max(0, dy), h - max(0, -dy)), slice(max(0, dx), w - max(0, -dx))
            acc[:, rows_out, cols_out].add_(z[ky, kx, :, rows_in, cols_in])  # not +=: no __setitem__ copy


class _Conv3x3(nn.Module):
    """A folded 3×3 conv + ReLU in NCHW fp32 by the fastest algorithm for its shape (module docstring)."""

    def __init__(self, conv: nn.Conv2d, order: torch.Tensor | None = None):
        super().__init__()
        weight, bias = conv.weight.detach().float(), conv.bias.detach().float()
        if order is not None:
            weight, bias = weight[order], bias[order]
        self.register_buffer("weight", weight.contiguous())
        self.register_buffer("bias", bias.contiguous())
        self.stride, self.padding = list(conv.stride), list(conv.padding)
        self.shifted = (self.stride == [1, 1] and self.padding == [1, 1]
                        and conv.out_channels <= MAX_SHIFTED_GEMM_CHANNELS)
        if self.shifted:  # (O, C, ky, kx) -> rows (ky, kx, o)
            self.register_buffer("taps", weight.permute(2, 3, 0, 1).reshape(-1, conv.in_channels).contiguous())

    def forward(self, x: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """(1, C_in, h, w) contiguous -> ReLU(conv(x)), written into ``out`` when given."""
        pixels = x.shape[-2] * x.shape[-1]
        if self.shifted and pixels >= MIN_SHIFTED_GEMM_PIXELS:
            if out is None:
                out = x.new_empty(1, self.bias.numel(), *x.shape[-2:])
            _conv3x3_shifted_gemm(x, self.taps, self.bias, out)
            return out.relu_()
        if self.stride == [1, 1] and pixels >= MIN_WINOGRAD_PIXELS:
            y = torch._nnpack_spatial_convolution(x, self.weight, self.bias, self.padding, self.stride)
        else:
            y = F.conv2d(x, self.weight, self.bias, self.stride, self.padding)
        return torch.relu_(y) if out is None else torch.clamp_min(y, 0.0, out=out)


class _Conv1x1(nn.Module):
    """A folded 1×1 conv (+ ReLU) as one matrix multiply over a (1, C_in, h, w) contiguous map."""

    def __init__(self, conv: nn.Conv2d, relu: bool = True):
        super().__init__()
        self.register_buffer("weight", conv.weight.detach().float().flatten(1).contiguous())
        self.register_buffer("bias", conv.bias.detach().float().reshape(-1, 1).contiguous())
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, c, h, w = x.shape
        y = torch.mm(self.weight, x.reshape(c, h * w)).add_(self.bias)
        return (y.relu_() if self.relu else y).view(1, -1, h, w)


def _duc_order(out_channels: int) -> torch.Tensor:
    """Channel order (i, j, c) for a PixelShuffle(2) producer with channels (c, i, j)."""
    return torch.arange(out_channels).reshape(out_channels // 4, 4).t().reshape(-1)


def _pixel_shuffle_ijc(y: torch.Tensor) -> torch.Tensor:
    """PixelShuffle(2) of (1, 4C, h, w) whose channels are ordered (i, j, c): (1, C, 2h, 2w) NCHW."""
    n, c4, h, w = y.shape
    return y.view(n, 2, 2, c4 // 4, h, w).permute(0, 3, 4, 1, 5, 2).reshape(n, c4 // 4, 2 * h, 2 * w)


class _Block(nn.Module):
    """A folded :class:`CDC` (conv_in, dense block, conv_out) or :class:`CDCU` (…, DUC) in NCHW."""

    def __init__(self, block: CDC | CDCU):
        super().__init__()
        self.conv_in = _Conv3x3(block.conv_in[0])
        self.squeeze = nn.ModuleList(_Conv1x1(layer[0][0]) for layer in block.dense.layers)
        self.grow = nn.ModuleList(_Conv3x3(layer[1][0]) for layer in block.dense.layers)
        self.hidden = block.conv_in[0].out_channels
        self.growth = block.dense.layers[0][1][0].out_channels
        if isinstance(block, CDCU):
            self.out_conv = _Conv3x3(block.duc[0][0], order=_duc_order(block.duc[0][0].out_channels))
        else:
            self.out_conv = _Conv3x3(block.conv_out[0])
        self.upsample = isinstance(block, CDCU)

    def forward(self, x: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """x (1, C, h, w), depth (1, 1, h, w) -> (1, hidden, h', w') (h' = h/2, h or 2h)."""
        _, _, h, w = x.shape
        # [conv_in output | depth | dense layers 0..L-2]; the last layer's output is not concatenated
        features = x.new_empty(1, self.hidden + 1 + (len(self.grow) - 1) * self.growth, h, w)
        self.conv_in(x, out=features[:, :self.hidden])
        features[:, self.hidden].copy_(depth[:, 0])
        width = self.hidden + 1
        for squeeze, grow in zip(self.squeeze[:-1], self.grow[:-1]):
            grow(squeeze(features[:, :width]), out=features[:, width:width + self.growth])
            width += self.growth
        dense_out = self.grow[-1](self.squeeze[-1](features[:, :width]))
        y = self.out_conv(dense_out)
        return _pixel_shuffle_ijc(y) if self.upsample else y


class WinogradDFNet(nn.Module):
    """An eval-only, fp32, NCHW DFNet on NNPACK's Winograd convolutions (CPU only).

    Same interface as :class:`transcg.model.DFNet` (rgb (B,3,H,W) in [0,1], depth (B,H,W) or
    (B,1,H,W) metres -> (B,H,W) float32 metres, any size), the same padding and validation (it runs
    DFNet's own ``forward``); images of a batch run one at a time (NNPACK's batch-1 kernels). Call it
    under ``torch.inference_mode()``. Built from a trained ``model`` (not modified) after BatchNorm
    folding (``folded``: the output of :func:`transcg.fast_inference.fold_batchnorm`).
    """

    dtype = torch.float32
    forward = DFNet.forward  # validation, padding to multiples of 16 and cropping; calls _forward_padded

    def __init__(self, folded: DFNet):
        super().__init__()
        self.stem = _Conv3x3(folded.stem[0])
        self.skip = nn.ModuleList(_Block(b) for b in folded.skip)
        self.down = nn.ModuleList(_Block(b) for b in folded.down)
        self.bottleneck = _Block(folded.bottleneck)
        self.up = nn.ModuleList(_Block(b) for b in folded.up)
        self.head = _Conv3x3(folded.head[0][0])
        self.final = _Conv1x1(folded.head[1], relu=False)
        self.residual = folded.residual  # DFNet.forward adds the input depth

    def _forward_padded(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """rgb (B,3,H,W), depth (B,1,H,W), sides multiples of 16 -> (B,1,H,W) float32."""
        rgb, depth = rgb.float().contiguous(), depth.float().contiguous()
        return torch.cat([self._one(rgb[i:i + 1], depth[i:i + 1]) for i in range(len(rgb))])

    def _one(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        pyramid = [depth]
        for _ in range(4):  # depth at H/2, H/4, H/8, H/16
            pyramid.append(F.interpolate(pyramid[-1], scale_factor=0.5, mode="nearest"))
        h = self.stem(torch.cat([rgb, depth], dim=1))  # H × W -> H/2
        skips = []
        for level in range(3):
            skips.append(self.skip[level](h, pyramid[level + 1]))
            h = self.down[level](h, pyramid[level + 1])  # -> H/4, H/8, H/16
        h = self.bottleneck(h, pyramid[4])
        h = self.up[0](h, pyramid[4])  # H/16 -> H/8
        for level in range(1, 4):  # H/8 -> H/4 -> H/2 -> H
            h = self.up[level](torch.cat([h, skips[3 - level]], dim=1), pyramid[4 - level])
        return self.final(self.head(h))

