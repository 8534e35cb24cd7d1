"""DFNet, the TransCG paper's depth-completion network (docs/architecture.md#dfnet).

The network is a U-Net of dense blocks. Every "conv" is 3×3 conv + BatchNorm + ReLU. The depth
map, downsampled to the scale of each block, is concatenated to the input of every dense block.

    stem:        conv stride 2, 4 → 64                                  (H/2)
    down  ×3:    CDCD = conv, DenseBlock(+depth), conv 12 → 64 stride 2  (H/2 → H/16)
    skip  ×3:    CDC  = conv, DenseBlock(+depth), conv 12 → 64          (H/2, H/4, H/8)
    bottleneck:  CDC at H/16
    up    ×4:    CDCU = [cat skip], conv → 64, DenseBlock(+depth), DUC ×2 (H/16 → H)
    head:        conv 64 → 64, 1×1 conv 64 → 1

Input sides must be multiples of 16 for the network itself; :class:`DFNet` pads other sizes
(replicate) and crops the output back, so any size works.

Beside it: :mod:`transcg.gated_dfnet` (a variant, not in the paper, with this DFNet as its
backbone) and :mod:`transcg.weights_io` (saving and loading either network's weights).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

#: The spatial stride of the deepest feature map; the network's input sides must divide by it.
DFNET_STRIDE = 16
#: Initialisations :class:`DFNet` offers (``init=``).
INITS = ("default", "official")


def conv_bn_relu(in_ch: int, out_ch: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """``kernel``×``kernel`` conv (same padding) + BatchNorm (default eps) + ReLU."""
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, kernel, stride=stride, padding=kernel // 2),
        nn.BatchNorm2d(out_ch),
        nn.ReLU(inplace=True),
    )


class DenseBlock(nn.Module):
    """DenseNet block whose input is ``cat(features, depth)``; returns only the last layer's output.

    Layer i sees ``in_ch + 1 + i·k`` channels and applies 1×1 conv → 4k, BN, ReLU, 3×3 conv → k,
    BN, ReLU. Input (B, in_ch + 1, h, w), output (B, k, h, w).
    """

    def __init__(self, in_ch: int, num_layers: int = 5, growth: int = 12):
        super().__init__()
        self.layers = nn.ModuleList()
        for i in range(num_layers):
            width = in_ch + 1 + i * growth
            self.layers.append(
                nn.Sequential(conv_bn_relu(width, 4 * growth, kernel=1), conv_bn_relu(4 * growth, growth))
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = [x]
        out = x
        for layer in self.layers:
            out = layer(torch.cat(features, dim=1) if len(features) > 1 else x)
            features.append(out)
        return out


class CDC(nn.Module):
    """conv → DenseBlock(+depth) → conv 12 → 64 (``stride`` 2 makes it the down-path CDCD)."""

    def __init__(self, in_ch: int, hidden: int, num_layers: int, growth: int, stride: int = 1):
        super().__init__()
        self.conv_in = conv_bn_relu(in_ch, hidden)
        self.dense = DenseBlock(hidden, num_layers, growth)
        self.conv_out = conv_bn_relu(growth, hidden, stride=stride)

    def forward(self, x: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self.conv_out(self.dense(torch.cat([self.conv_in(x), depth], dim=1)))


class CDCU(nn.Module):
    """conv → DenseBlock(+depth) → DUC (3×3 conv 12 → 4·64, BN, ReLU, PixelShuffle(2))."""

    def __init__(self, in_ch: int, hidden: int, num_layers: int, growth: int):
        super().__init__()
        self.conv_in = conv_bn_relu(in_ch, hidden)
        self.dense = DenseBlock(hidden, num_layers, growth)
        self.duc = nn.Sequential(conv_bn_relu(growth, 4 * hidden), nn.PixelShuffle(2))

    def forward(self, x: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self.duc(self.dense(torch.cat([self.conv_in(x), depth], dim=1)))


class DFNet(nn.Module):
    """Depth Filler Network (TransCG, Fang et al. 2022), 1,251,197 parameters at the defaults.

    Args:
        hidden: feature channels between blocks (64).
        num_layers: layers per dense block, L (5).
        growth: dense-block growth rate, k (12).
        init: ``"default"`` (PyTorch's initialisation) or ``"official"`` (the official code's: every
            dense-block convolution xavier-normal with zero bias, the rest PyTorch's; see
            :func:`official_init`). Only matters when training from scratch.
        residual: predict a correction added to the input depth, its holes filled
            (:func:`fill_missing_depth`), instead of the depth itself (not in the paper; off by
            default and for the official checkpoint). The last convolution starts at zero, so an
            untrained residual DFNet returns the sensor's depth with its holes filled, and training
            only has to learn where the sensor is wrong: on a 2-core CPU,
            where the paper's 42k steps are out of reach, the direct output stayed centimetres
            off on the table that the sensor had right (docs/dfnet.md#residual-output).

    ``forward(rgb, depth)``:
        rgb: (B, 3, H, W) float in [0, 1].
        depth: (B, H, W) or (B, 1, H, W) float metres, 0 = missing.
        returns: (B, H, W) refined depth in metres (same dtype as the input features; float32 or
            wider for a residual DFNet, whose output adds the input depth).
    """

    def __init__(self, hidden: int = 64, num_layers: int = 5, growth: int = 12, init: str = "default",
                 residual: bool = False):
        super().__init__()
        if init not in INITS:
            raise ValueError(f"DFNet init must be one of {INITS}, got {init!r}")
        self.config = {"hidden": hidden, "num_layers": num_layers, "growth": growth}
        if residual:  # only then, so that the configs of direct weights stay as they were
            self.config["residual"] = True
        self.residual = bool(residual)
        args = (hidden, num_layers, growth)
        self.stem = conv_bn_relu(4, hidden, stride=2)
        self.down = nn.ModuleList(CDC(hidden, *args, stride=2) for _ in range(3))
        self.skip = nn.ModuleList(CDC(hidden, *args) for _ in range(3))
        self.bottleneck = CDC(hidden, *args)
        self.up = nn.ModuleList([CDCU(hidden, *args)] + [CDCU(2 * hidden, *args) for _ in range(3)])
        self.head = nn.Sequential(conv_bn_relu(hidden, hidden), nn.Conv2d(hidden, 1, kernel_size=1))
        if init == "official":
            official_init(self)
        if residual:
            self.zero_output()

    def zero_output(self) -> None:
        """Zero the last convolution: a residual DFNet then returns its input depth, holes filled."""
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        if depth.dim() == 3:
            depth = depth.unsqueeze(1)
        if rgb.dim() != 4 or rgb.shape[1] != 3 or depth.dim() != 4 or depth.shape[1] != 1:
            raise ValueError(
                f"DFNet expects rgb (B,3,H,W) and depth (B,H,W) or (B,1,H,W); "
                f"got rgb {tuple(rgb.shape)}, depth {tuple(depth.shape)}"
            )
        if rgb.shape[0] != depth.shape[0] or rgb.shape[-2:] != depth.shape[-2:]:
            raise ValueError(f"rgb {tuple(rgb.shape)} and depth {tuple(depth.shape)} differ in batch or size")
        height, width = depth.shape[-2:]
        pad_h, pad_w = (-height) % DFNET_STRIDE, (-width) % DFNET_STRIDE
        if pad_h or pad_w:
            rgb = F.pad(rgb, (0, pad_w, 0, pad_h), mode="replicate")
            depth = F.pad(depth, (0, pad_w, 0, pad_h), mode="replicate")
        out = self._forward_padded(rgb, depth.to(rgb.dtype))
        if self.residual:  # the filled input depth in float32, not at the features' precision
            out = out + fill_missing_depth(depth)
        return out[:, 0, :height, :width]

    def _forward_padded(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        pyramid = [depth]
        for _ in range(4):  # depth at H/2, H/4, H/8, H/16
            pyramid.append(F.interpolate(pyramid[-1], scale_factor=0.5, mode="nearest"))
        if rgb.is_contiguous(memory_format=torch.channels_last) and not rgb.is_contiguous():
            pyramid = [_channels_last_strides(d) for d in pyramid]
        h = self.stem(torch.cat([rgb, depth], dim=1))
        skips = []
        for level in range(3):
            skips.append(self.skip[level](h, pyramid[level + 1]))
            h = self.down[level](h, pyramid[level + 1])
        h = self.bottleneck(h, pyramid[4])
        h = self.up[0](h, pyramid[4])
        for level in range(1, 4):
            h = self.up[level](torch.cat([h, skips[3 - level]], dim=1), pyramid[4 - level])
        return self.head(h)


def fill_missing_depth(depth: torch.Tensor) -> torch.Tensor:
    """Missing pixels (0) filled from their nearest valid surroundings, coarse to fine (push-pull).

    The base a residual DFNet corrects: with holes left at 0 the network would have to produce the
    whole depth there from a zero start. Valid pixels are kept exactly; a hole takes the mean of
    the valid depth in the smallest 2^k block around it that has any. depth: (B, 1, H, W) metres,
    0 = missing -> (B, 1, H, W) float32 metres; an image with no valid pixel stays 0.
    """
    depth = depth.float()
    levels, d, w = [], depth, (depth > 0).float()
    while max(d.shape[-2:]) > 1 and bool((w == 0).any()):
        levels.append((d, w))
        kernel = tuple(2 if side > 1 else 1 for side in d.shape[-2:])
        weight = F.avg_pool2d(w, kernel, ceil_mode=True)
        d = F.avg_pool2d(d * w, kernel, ceil_mode=True) / weight.clamp_min(1e-12)
        w = (weight > 0).float()
    for fine, valid in reversed(levels):
        d = torch.where(valid > 0, fine, F.interpolate(d, size=fine.shape[-2:], mode="nearest"))
    return d


def official_init(model: nn.Module) -> None:
    """Re-initialise ``model`` in place as the official code does: the 1×1 and 3×3 convolutions
    of every :class:`DenseBlock` xavier-normal (gain 1) with zero bias (official ``dense.py`` with
    ``weight_init.xavier_init``); every other layer keeps PyTorch's default initialisation."""
    for block in model.modules():
        if isinstance(block, DenseBlock):
            for conv in (m for m in block.modules() if isinstance(m, nn.Conv2d)):
                nn.init.xavier_normal_(conv.weight, gain=1.0)
                nn.init.zeros_(conv.bias)


def _channels_last_strides(depth: torch.Tensor) -> torch.Tensor:
    """View a (B, 1, H, W) map with NHWC strides so that ``torch.cat`` with channels-last features
    stays channels-last (a 1-channel tensor is ambiguous and would make the result NCHW, costing a
    copy before every convolution)."""
    b, _, h, w = depth.shape
    return depth.contiguous().as_strided(depth.shape, (h * w, 1, w, 1))


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters (BatchNorm running statistics excluded)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
