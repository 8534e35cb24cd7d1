"""GatedHeightDFNet: the paper's DFNet as a backbone, made learnable in CPU hours (docs/dfnet.md#gated-height-dfnet).

Eight CPU runs of DFNet itself placed the glass to 6–7 cm: it must learn from a few thousand
steps where the sensor is wrong *and* what depth to put there, and every pixel it touches off the
glass is a chance to be worse than the sensor. This variant splits the two:

- a **transparency gate** ``m = sigmoid(logit)`` (supervised with the dataset's mask by BCE,
  :class:`transcg.loss.DFNetLoss`): the output is ``base·(1 − m) + m·prediction``, ``base`` the raw
  depth with its holes filled (:func:`transcg.model.fill_missing_depth`), so off-glass depth stays
  the sensor's; segmentation learns far faster than depth;
- **height above the table** as the target (``target="height"``): the table plane is fitted to the
  raw depth (:func:`transcg.table_plane.fit_table_plane`), the network predicts
  ``h = sigmoid(·)·h_max_m`` per pixel and the depth is where the pixel's ray meets the plane
  raised by ``h`` (:func:`transcg.table_plane.depth_from_height`). A glass is 0–0.3 m tall from
  every viewpoint, so every training view teaches the same numbers. Where the plane fit fails or a
  ray runs nearly parallel to the plane, the prediction falls back to ``base`` (flagged in the
  parts, never NaN).

The backbone is :class:`transcg.model.DFNet` unchanged but for its last 1×1 convolution, which
gives one channel per output (prediction, gate logit), so the shipped or the official DFNet
weights start every other layer (:meth:`GatedHeightDFNet.load_backbone`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from transcg.config_dict import config_from_dict
from transcg.geometry import D435
from transcg.model import DFNET_STRIDE, DFNet, fill_missing_depth
from transcg.table_plane import PlaneFitConfig, depth_from_height, fit_table_plane, height_from_depth, pixel_rays

#: What the backbone's first channel predicts: "height" above the table plane (bounded), a
#: "residual" correction added to ``base``, or the "depth" itself.
TARGETS = ("height", "residual", "depth")
#: What the backbone reads in DFNet's depth channel: the raw "depth" (the paper's), or the raw
#: depth's "height" above the fitted table plane, the target's own frame (``target="height"`` only).
BACKBONE_INPUTS = ("depth", "height")
#: A height input reaches the backbone as the depth of that height below a level camera this far
#: above the table (``reference − h``, h clipped to [−0.1 m, h_max_m]): the sign and the range
#: (0.4–0.8 m) of the depths DFNet's weights were trained on, > 0 so that 0 still means "no reading".
HEIGHT_INPUT_REFERENCE_M = 0.7
HEIGHT_INPUT_FLOOR_M = -0.1
#: The model name in the weights' config (:func:`transcg.weights_io.save_weights`).
MODEL_NAME = "GatedHeightDFNet"
#: The inference path a variant gets where DFNet's would be bf16, Winograd or fp32
#: (``transcg.fast_inference.build_inference_model``; those paths are DFNet's own): BatchNorm folded,
#: conv+ReLU fused. Where int8 runs, the backbone runs int8 (``transcg.int8.quantised_part``).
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
        backbone_input: one of :data:`BACKBONE_INPUTS`. ``"height"`` gives the backbone the raw
            depth as height above the table, written as a level camera's depth
            (:meth:`GatedHeightDFNet.backbone_input`), so that input and target share a frame that
            hardly moves with the camera; a missing reading, or every pixel of a frame whose plane
            fit failed, stays 0.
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
    backbone_input: str = "depth"

    def __post_init__(self):
        if self.target not in TARGETS:
            raise ValueError(f"GatedHeightConfig.target must be one of {TARGETS}, got {self.target!r}")
        if self.backbone_input not in BACKBONE_INPUTS:
            raise ValueError(f"GatedHeightConfig.backbone_input must be one of {BACKBONE_INPUTS}, "
                             f"got {self.backbone_input!r}")
        if self.backbone_input == "height" and self.target != "height":
            raise ValueError("GatedHeightConfig.backbone_input='height' needs target='height' (the plane it uses)")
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
        d = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}
        if self.backbone_input == "depth":  # so that the configs of earlier weights stay as they were
            del d["backbone_input"]
        return d

    @classmethod
    def from_dict(cls, values: dict, where: str = "GatedHeightConfig") -> "GatedHeightConfig":
        """Inverse of :meth:`to_dict` (:func:`transcg.config_dict.config_from_dict`: unknown keys
        are a ValueError naming ``where``)."""
        return config_from_dict(cls, values, where)


def intrinsics_rows(K, batch: int = 1, device="cpu") -> torch.Tensor:
    """The ``intrinsics`` argument of :meth:`GatedHeightDFNet.forward`: (batch, 4) float32
    ``fx, fy, cx, cy`` (pixels) of a 3×3 ``K``, the same camera for every image."""
    row = torch.tensor([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]]], dtype=torch.float32, device=device)
    return row.expand(batch, 4)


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
        base = fill_missing_depth(depth[:, None].float())[:, 0]
        frame = self.table_frame(depth, intrinsics, plane) if self.settings.target == "height" else None
        raw = self._backbone(rgb, self.backbone_input(depth, frame)[:, None])
        parts = self._prediction(raw[:, 0].float(), base, frame)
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

    def table_frame(self, depth: torch.Tensor, intrinsics, plane) -> tuple:
        """``(planes (B, 4), ok (B,) bool, rays (B, 3, H, W))`` float32: the given or fitted table
        planes of the raw depth (B, H, W) metres and the pixels' rays."""
        intrinsics = self._intrinsics(intrinsics, depth)
        planes, ok = plane if plane is not None else self.fit_planes(depth, intrinsics)
        like = depth.float()
        rays = pixel_rays(*intrinsics.T, depth.shape[-2], depth.shape[-1], like)
        return planes.to(like), ok.to(depth.device).bool(), rays

    def backbone_input(self, depth: torch.Tensor, frame: tuple | None) -> torch.Tensor:
        """What the backbone reads as its depth (B, H, W) metres: the raw depth itself, or
        (``backbone_input="height"``) each reading's height h above the table as the depth
        ``HEIGHT_INPUT_REFERENCE_M − h`` of a level camera above it (h clipped to
        [``HEIGHT_INPUT_FLOOR_M``, ``h_max_m``]), 0 where there is no reading or no plane."""
        if self.settings.backbone_input == "depth":
            return depth
        planes, ok, rays = frame
        height = height_from_depth(depth.float(), planes, rays).clamp(HEIGHT_INPUT_FLOOR_M, self.settings.h_max_m)
        keep = (depth > 0) & ok[:, None, None]
        return torch.where(keep, HEIGHT_INPUT_REFERENCE_M - height, torch.zeros_like(height)).to(depth.dtype)

    def _prediction(self, value, base, frame) -> dict:
        """The first channel as depth (B, H, W) metres, per ``target``, with its fallbacks."""
        target = self.settings.target
        none = {"height": None, "plane_ok": None, "fallback": torch.zeros_like(base, dtype=torch.bool)}
        if target == "residual":
            return {"prediction": base + value, **none}
        if target == "depth":
            return {"prediction": value, **none}
        planes, ok, rays = frame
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
