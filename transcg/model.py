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

:class:`GatedHeightDFNet` (not in the paper) holds an unchanged DFNet as its backbone, with one
more output channel: a transparency gate and a height-above-the-table target, so that a CPU can
train it (see its section below). Both save and load through :func:`save_weights` /
:func:`load_dfnet`, which read the network's name from the weights' config.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from transcg.config_dict import config_from_dict
from transcg.geometry import D435
from transcg.io import WeightsFileError, atomic_path, atomic_write_text, read_safetensors, read_safetensors_header
from transcg.table_plane import PlaneFitConfig, depth_from_height, fit_table_plane, pixel_rays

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


def weights_config_path(weights_path) -> Path:
    """The JSON config written beside a ``.safetensors`` weights file (same stem, ``.json``)."""
    return Path(weights_path).with_suffix(".json")


#: The safetensors header key holding the weights' config JSON (:func:`save_weights`).
HEADER_CONFIG_KEY = "config"


def save_weights(model: nn.Module, path, metadata: dict | None = None) -> None:
    """Write ``model``'s state dict as safetensors at ``path`` and its config JSON beside it.

    The config (``{"model", "model_config", "metadata"}``; ``metadata`` JSON-serialisable) also goes
    into the safetensors header under ``"config"``, so that the file alone says how to build its
    network: a residual network's weights fit a direct one's shapes, and read as one they would
    return the correction instead of the depth. Both files are written atomically (temp file in
    the same folder, then ``os.replace``).
    """
    from safetensors.torch import save_file

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    name = getattr(model, "model_name", "DFNet")  # a variant around DFNet names itself (GatedHeightDFNet)
    config = {"model": name, "model_config": model.config, "metadata": metadata or {}}
    text = json.dumps(config, indent=2, sort_keys=True)
    with atomic_path(path) as tmp:
        save_file(state, str(tmp), metadata={"format": "pt", "model": name, HEADER_CONFIG_KEY: text})
    atomic_write_text(weights_config_path(path), text)


def _parse_config(text: str, where: str) -> dict:
    try:
        config = json.loads(text)
    except json.JSONDecodeError as err:
        raise WeightsFileError(f"{where} is not valid JSON: {err}") from None
    if not isinstance(config, dict) or not isinstance(config.get("model_config", {}), dict):
        raise WeightsFileError(f"{where} is not a JSON object with a model_config object")
    return config


def weights_config(path, header: dict | None = None) -> dict:
    """The config of a weights file: ``{"model_config": {...}, "metadata": {...}, ...}``.

    From the safetensors header (``header``: its metadata if already read) and the JSON beside the
    file. The header's is bound to the tensors; the JSON may add metadata (a model card), but the
    two must agree on ``model_config`` and ``metadata.input_convention``. Files with neither
    (written before the header held the config, without their JSON) give ``{}``: the default
    network in our convention. Raises WeightsFileError when either cannot be read or they disagree.
    """
    path = Path(path)
    if header is None:
        header = read_safetensors_header(path)
    cfg_path = weights_config_path(path)
    side = _parse_config(cfg_path.read_text(), f"{cfg_path} (the config of {path.name})") if cfg_path.is_file() else None
    own = _parse_config(header[HEADER_CONFIG_KEY], f"{path}'s header config") if HEADER_CONFIG_KEY in header else None
    if own is None or side is None:
        return own or side or {}
    for key, get in (("model_config", lambda c: c.get("model_config", {})),
                     ("metadata.input_convention", lambda c: (c.get("metadata") or {}).get("input_convention"))):
        if get(own) != get(side):
            raise WeightsFileError(f"{cfg_path} says {key} = {get(side)} but {path.name} was saved with "
                                   f"{get(own)}: the JSON belongs to other weights")
    return {**own, "metadata": {**(own.get("metadata") or {}), **(side.get("metadata") or {})}}


def load_dfnet(path, device: str = "cpu") -> nn.Module:
    """Build a DFNet from a safetensors file written by :func:`save_weights` (eval mode).

    The model config comes from :func:`weights_config` (the file's header, else the JSON beside it,
    else the defaults). Weights saved from :class:`GatedHeightDFNet` (config
    ``"model": "GatedHeightDFNet"``) build that network, so every caller of this function runs them.
    Raises FileNotFoundError for a missing file and WeightsFileError (a
    ValueError) naming the path for a file that is not safetensors, a config that cannot be read or
    disagrees with the other, or weights that do not fit the config (another network).
    """
    path = Path(path)
    state, header = read_safetensors(path)
    cfg_path = weights_config_path(path)
    config = weights_config(path, header)
    model_config = config.get("model_config", {})
    try:
        model = _build(config.get("model", "DFNet"), model_config)
    except (TypeError, ValueError) as err:
        raise WeightsFileError(f"{path}: model_config does not describe a {config.get('model', 'DFNet')}: {err}") from None
    own = model.state_dict()
    wrong = [f"{k}: file {tuple(v.shape)}, DFNet{model_config or ''} {tuple(own[k].shape)}"
             for k, v in state.items() if k in own and tuple(v.shape) != tuple(own[k].shape)]
    if wrong:
        raise WeightsFileError(
            f"{path} holds DFNet weights of another size than {cfg_path.name if cfg_path.is_file() else 'the default config'}"
            f" says ({len(wrong)} tensors differ, e.g. {wrong[0]}); keep the .json written beside the weights")
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise WeightsFileError(
            f"{path} does not hold DFNet{model_config or ''} weights: "
            f"missing {sorted(missing)[:5]}, unexpected {sorted(unexpected)[:5]}"
        )
    return model.to(device).eval()


def _build(name: str, model_config: dict) -> nn.Module:
    """The untrained network a weights config names: DFNet, or a variant built around it."""
    if name == MODEL_NAME:
        return GatedHeightDFNet(GatedHeightConfig.from_dict(model_config))
    if name != "DFNet":
        raise ValueError(f"unknown model {name!r}")
    return DFNet(**model_config)


# --- GatedHeightDFNet: the DFNet backbone made learnable in CPU hours (docs/dfnet.md#gated-height-dfnet) -------
#
# GatedHeightDFNet: the paper's DFNet as a backbone, made learnable in CPU hours (docs/dfnet.md#gated-height-dfnet).
#
# Eight CPU runs of DFNet itself placed the glass to 6–7 cm: it must learn from a few thousand
# steps where the sensor is wrong *and* what depth to put there, and every pixel it touches off the
# glass is a chance to be worse than the sensor. This variant splits the two:
#
# - a **transparency gate** ``m = sigmoid(logit)`` (supervised with the dataset's mask by BCE,
#   :class:`transcg.loss.DFNetLoss`): the output is ``base·(1 − m) + m·prediction``, ``base`` the raw
#   depth with its holes filled (:func:`transcg.model.fill_missing_depth`), so off-glass depth stays
#   the sensor's; segmentation learns far faster than depth;
# - **height above the table** as the target (``target="height"``): the table plane is fitted to the
#   raw depth (:func:`transcg.table_plane.fit_table_plane`), the network predicts
#   ``h = sigmoid(·)·h_max_m`` per pixel and the depth is where the pixel's ray meets the plane
#   raised by ``h`` (:func:`transcg.table_plane.depth_from_height`). A glass is 0–0.3 m tall from
#   every viewpoint, so every training view teaches the same numbers. Where the plane fit fails or a
#   ray runs nearly parallel to the plane, the prediction falls back to ``base`` (flagged in the
#   parts, never NaN).
#
# The backbone is :class:`transcg.model.DFNet` unchanged but for its last 1×1 convolution, which
# gives one channel per output (prediction, gate logit), so the shipped or the official DFNet
# weights start every other layer (:meth:`GatedHeightDFNet.load_backbone`).

#: What the backbone's first channel predicts: "height" above the table plane (bounded), a
#: "residual" correction added to ``base``, or the "depth" itself.
TARGETS = ("height", "residual", "depth")
#: The model name in the weights' config (``transcg.model.save_weights``).
MODEL_NAME = "GatedHeightDFNet"
#: The inference path every precision request gets (``transcg.fast_inference.build_inference_model``):
#: the int8, bf16 and Winograd paths are DFNet's own; BatchNorm folding and conv+ReLU fusion apply.
VARIANT_INFERENCE_PATH = "fp32"
#: The D435's intrinsics as fractions of the image (fx/W, fy/H, cx/W, cy/H): used when a caller
#: gives none (``DepthCompleter.complete`` has no intrinsics); the L515's differ by 3 %, which
#: scales heights by as much and leaves the table where it is.
D435_NORMALISED = (D435.fx / D435.width, D435.fy / D435.height, D435.cx / D435.width, D435.cy / D435.height)


@dataclass(frozen=True)
class GatedHeightConfig:
    """The variant's settings (frozen; saved in the weights' config as ``model_config``).

    Attributes:
        hidden, num_layers, growth: the DFNet backbone's (the paper's 64, 5, 12).
        target: one of :data:`TARGETS`.
        gate: blend ``base`` and the prediction with the transparency gate (else the prediction alone).
        h_max_m: the largest height ``target="height"`` can predict, metres.
        gate_bias: the gate logit's initial bias: −3 gives m ≈ 0.05, so that an untrained network
            returns nearly the sensor's depth.
        gate_cutoff: a gate below this is 0 (the sensor's depth exactly): a soft gate of a few
            percent off the glass blends centimetres of the prediction into every pixel.
        default_intrinsics: (fx/W, fy/H, cx/W, cy/H) for callers that pass no intrinsics.
    """

    hidden: int = 64
    num_layers: int = 5
    growth: int = 12
    target: str = "height"
    gate: bool = True
    h_max_m: float = 0.3
    gate_bias: float = -3.0
    gate_cutoff: float = 0.0
    default_intrinsics: tuple[float, float, float, float] = D435_NORMALISED

    def __post_init__(self):
        if self.target not in TARGETS:
            raise ValueError(f"GatedHeightConfig.target must be one of {TARGETS}, got {self.target!r}")
        if not self.h_max_m > 0:
            raise ValueError(f"GatedHeightConfig.h_max_m must be > 0 m, got {self.h_max_m}")
        if not 0.0 <= self.gate_cutoff < 1.0:
            raise ValueError(f"GatedHeightConfig.gate_cutoff must be in [0, 1), got {self.gate_cutoff}")
        if min(self.hidden, self.num_layers, self.growth) < 1:
            raise ValueError("GatedHeightConfig: hidden, num_layers and growth must be >= 1")
        if len(self.default_intrinsics) != 4 or min(self.default_intrinsics) <= 0:
            raise ValueError(f"GatedHeightConfig.default_intrinsics must be 4 positive fractions, "
                             f"got {self.default_intrinsics}")

    @property
    def outputs(self) -> int:
        """Channels of the backbone's last convolution."""
        return 1 + int(self.gate)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict, where: str = "GatedHeightConfig") -> "GatedHeightConfig":
        """Inverse of :meth:`to_dict` (:func:`transcg.config_dict.config_from_dict`: unknown keys
        are a ValueError naming ``where``)."""
        return config_from_dict(cls, values, where)


class GatedHeightDFNet(nn.Module):
    """DFNet backbone + transparency gate + height target (see the module docstring).

    ``forward(rgb, depth, intrinsics=None, plane=None, return_parts=False)``:
        rgb (B, 3, H, W) in [0, 1]; depth (B, H, W) or (B, 1, H, W) metres, 0 = missing;
        intrinsics (B, 4) ``fx, fy, cx, cy`` pixels at H×W (None: ``config.default_intrinsics``);
        plane (B, 4) ``[n, d]`` and the fits' flags, as ``(plane, ok (B,) bool)`` (None: fitted
        here from ``depth``; only ``target="height"`` uses it).
        Returns (B, H, W) float32 metres, or with ``return_parts`` a dict: ``depth``, ``base``,
        ``prediction`` (B, H, W) metres, ``mask_logit`` (B, H, W) or None, ``height`` (B, H, W)
        metres or None, ``fallback`` (B, H, W) bool (pixels that kept ``base`` for want of a
        plane or a ray that meets it), ``plane_ok`` (B,) bool or None.
    """

    model_name = MODEL_NAME

    def __init__(self, config: GatedHeightConfig = GatedHeightConfig()):
        super().__init__()
        self.settings = config
        self.config = config.to_dict()  # what save_weights records, as DFNet.config
        self.residual = False  # the fast paths' flag for DFNet; this network adds its base itself
        self.backbone = DFNet(config.hidden, config.num_layers, config.growth)
        self.backbone.head[-1] = nn.Conv2d(config.hidden, config.outputs, kernel_size=1)
        self._init_output()

    def _init_output(self) -> None:
        """Zero the last convolution (a residual starts at ``base``), the gate's bias at ``gate_bias``."""
        conv = self.backbone.head[-1]
        nn.init.zeros_(conv.weight)
        nn.init.zeros_(conv.bias)
        if self.settings.target == "depth":
            nn.init.constant_(conv.bias[:1], 0.9)  # the middle of the working range
        if self.settings.gate:
            nn.init.constant_(conv.bias[1:2], self.settings.gate_bias)

    def load_backbone(self, dfnet: DFNet) -> None:
        """Every backbone layer from a (direct) DFNet of the same size but the last convolution,
        which stays this network's start (:meth:`_init_output`)."""
        state = {k: v for k, v in dfnet.state_dict().items() if not k.startswith("head.1.")}
        own = self.backbone.state_dict()
        wrong = [k for k, v in state.items() if k in own and v.shape != own[k].shape]
        missing, unexpected = set(own) - set(state), set(state) - set(own)
        if wrong or unexpected or missing != {"head.1.weight", "head.1.bias"}:
            raise ValueError(f"DFNet{dfnet.config} does not fit GatedHeightDFNet{self.config}: "
                             f"{len(wrong)} tensors of another shape, missing {sorted(missing)[:4]}, "
                             f"unexpected {sorted(unexpected)[:4]}")
        self.backbone.load_state_dict({**state, **{k: own[k] for k in missing}})

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor, intrinsics: torch.Tensor | None = None,
                plane=None, return_parts: bool = False):
        depth = depth[:, 0] if depth.dim() == 4 else depth
        if rgb.dim() != 4 or rgb.shape[1] != 3 or depth.dim() != 3 or rgb.shape[-2:] != depth.shape[-2:]:
            raise ValueError(f"GatedHeightDFNet expects rgb (B,3,H,W) and depth (B,H,W) of the same size; "
                             f"got rgb {tuple(rgb.shape)}, depth {tuple(depth.shape)}")
        raw = self._backbone(rgb, depth[:, None])
        base = fill_missing_depth(depth[:, None].float())[:, 0]
        parts = self._prediction(raw[:, 0].float(), base, depth, intrinsics, plane)
        logit = raw[:, 1].float() if self.settings.gate else None
        if logit is None:
            out = parts["prediction"]
        else:
            gate = torch.sigmoid(logit)
            if self.settings.gate_cutoff > 0:
                gate = torch.where(gate < self.settings.gate_cutoff, torch.zeros_like(gate), gate)
            out = base * (1.0 - gate) + gate * parts["prediction"]
        if not return_parts:
            return out
        return {"depth": out, "base": base, "mask_logit": logit, **parts}

    def _backbone(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """The backbone's (B, outputs, H, W) on any size (replicate-padded to multiples of 16)."""
        height, width = depth.shape[-2:]
        pad_h, pad_w = (-height) % DFNET_STRIDE, (-width) % DFNET_STRIDE
        if pad_h or pad_w:
            rgb = F.pad(rgb, (0, pad_w, 0, pad_h), mode="replicate")
            depth = F.pad(depth, (0, pad_w, 0, pad_h), mode="replicate")
        return self.backbone._forward_padded(rgb, depth.to(rgb.dtype))[:, :, :height, :width]

    def _prediction(self, value, base, depth, intrinsics, plane) -> dict:
        """The first channel as depth (B, H, W) metres, per ``target``, with its fallbacks."""
        target = self.settings.target
        none = {"height": None, "plane_ok": None, "fallback": torch.zeros_like(base, dtype=torch.bool)}
        if target == "residual":
            return {"prediction": base + value, **none}
        if target == "depth":
            return {"prediction": value, **none}
        intrinsics = self._intrinsics(intrinsics, depth)
        planes, ok = plane if plane is not None else self.fit_planes(depth, intrinsics)
        planes, ok = planes.to(base), ok.to(base.device).bool()
        rays = pixel_rays(*intrinsics.T, depth.shape[-2], depth.shape[-1], base)
        height = torch.sigmoid(value) * self.settings.h_max_m
        from_height, valid = depth_from_height(height, planes, rays)
        valid = valid & ok[:, None, None]
        return {"prediction": torch.where(valid, from_height, base), "height": height, "plane_ok": ok,
                "fallback": ~valid}

    def _intrinsics(self, intrinsics, depth: torch.Tensor) -> torch.Tensor:
        """(B, 4) float32 ``fx, fy, cx, cy`` at the depth's size."""
        b, h, w = depth.shape
        if intrinsics is None:
            fx, fy, cx, cy = self.settings.default_intrinsics
            intrinsics = torch.tensor([fx * w, fy * h, cx * w, cy * h])
        intrinsics = torch.as_tensor(intrinsics, dtype=torch.float32, device=depth.device).reshape(-1, 4)
        return intrinsics.expand(b, 4) if len(intrinsics) == 1 else intrinsics

    @staticmethod
    def fit_planes(depth: torch.Tensor, intrinsics: torch.Tensor,
                   config: PlaneFitConfig = PlaneFitConfig()) -> tuple[torch.Tensor, torch.Tensor]:
        """Table planes (B, 4) and flags (B,) bool of raw depth (B, H, W) metres (numpy RANSAC)."""
        planes, flags = [], []
        for d, (fx, fy, cx, cy) in zip(depth.detach().float().cpu().numpy(), intrinsics.cpu().numpy()):
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
            fit = fit_table_plane(d, K, config)
            planes.append(fit.as_array())
            flags.append(fit.ok)
        return torch.from_numpy(np.stack(planes)).to(depth.device), torch.tensor(flags, device=depth.device)
