"""The DFNet training loss (docs/architecture.md#loss): L = L_d + β·L_s, β = 0.001.

L_d is the mean squared depth error (``LossConfig.depth_norm``: "l1" the mean absolute error,
"huber" squared below ``huber_delta`` and linear beyond) over ``loss_mask`` (valid ground truth inside the depth range,
restricted to the transparent mask in cluttered scenes; the dataset builds that mask). L_s is the
mean of (1 − cos) between the surface normals of the prediction and of the ground truth, both from
back-projected points with the working-resolution intrinsics, over the same mask where the ground
truth's normal is defined. Both terms are averaged per image, then over the images whose mask is
not empty.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from transcg.normals import normal_valid_mask, normals_from_depth
from transcg.table_plane import height_from_depth, pixel_rays


def _masked_image_mean(values: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of (B, H, W) ``values`` over ``mask`` per image (weighted by ``weight`` (B, H, W) if
    given), averaged over non-empty images."""
    m = mask.to(values.dtype)
    count = m.sum(dim=(1, 2))
    w = m if weight is None else m * weight
    per_image = (values * w).sum(dim=(1, 2)) / w.sum(dim=(1, 2)).clamp_min(1e-12)
    nonempty = (count > 0).to(values.dtype)
    return (per_image * nonempty).sum() / nonempty.sum().clamp_min(1.0)


#: The depth term's norms: "mse" (the paper's, m²), "l1" (mean absolute error, m) or "huber"
#: (m², the squared error up to ``huber_delta`` and linear beyond).
DEPTH_NORMS = ("mse", "l1", "huber")


def depth_loss(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, norm: str = "mse",
               weight: torch.Tensor | None = None, huber_delta: float = 0.05,
               front_weight: float = 1.0) -> torch.Tensor:
    """L_d: masked MSE (m²); ``norm="l1"``: the masked mean absolute error (m); ``norm="huber"``:
    e² where |e| ≤ ``huber_delta`` (m), 2·δ·|e| − δ² beyond (twice torch's Huber, so it equals the
    MSE on small errors and the same learning rate suits both).
    pred, gt (B, H, W) metres; mask (B, H, W) bool; weight (B, H, W) per-pixel weights or None;
    ``front_weight`` multiplies the error of pixels predicted in front of the truth (pred < gt)."""
    if norm == "huber":
        per_pixel = 2.0 * torch.nn.functional.huber_loss(pred, gt, reduction="none", delta=huber_delta)
    else:
        diff = pred - gt
        per_pixel = diff ** 2 if norm == "mse" else diff.abs()
    if front_weight != 1.0:
        per_pixel = per_pixel * torch.where(pred < gt, front_weight, 1.0).to(per_pixel.dtype)
    return _masked_image_mean(per_pixel, mask, weight)


def normal_loss(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, fx, fy, cx, cy) -> torch.Tensor:
    """L_s: mean(1 − cos) of surface normals over ``mask`` where the gt normal is defined.

    pred, gt: (B, H, W) metres; fx, fy, cx, cy: (B,) or scalar intrinsics at this resolution.
    """
    n_pred = normals_from_depth(pred.float(), fx, fy, cx, cy)
    n_gt = normals_from_depth(gt.float(), fx, fy, cx, cy)
    cos = (n_pred * n_gt).sum(dim=1)
    return _masked_image_mean(1.0 - cos, mask & normal_valid_mask(gt))


@dataclass(frozen=True)
class LossConfig:
    """β weights the surface-normal term (paper: 0.001); ``depth_norm`` is the depth term's norm;
    ``mask_weight`` weights the transparent mask's pixels against the others' 1 in the depth term.

    "mse" is the paper's. "l1" is for a network too briefly trained to tell glass from what the
    sensor had right (a CPU run): a pixel it cannot place gets the median of its possible
    corrections under L1, which is zero where most pixels need none, but their mean under MSE,
    which shifts the whole table towards the glass's large corrections.

    ``mask_weight`` matters only where the loss covers more than the mask (isolated scenes, or
    ``loss_region="all"``): there the glass is 5–25 % of the pixels, so at 1 (the paper's plain
    mean) the network learns mostly to keep what the sensor had right; above 1 the glass's share
    of the loss grows while every other pixel still pins the output to the truth.

    "huber" bounds what one pixel's gradient can be. With ``loss_region="all"`` on simulated
    scenes, the 1 % of off-glass pixels that no network can place (depth edges, the floor seen
    past the table through the stereo shadow) held 94 % of the off-glass squared error and left
    the glass 13 % of the MSE; with δ = 5 cm the glass holds 35 % (docs/dfnet.md#robust-depth-loss).
    """

    beta: float = 0.001
    depth_norm: str = "mse"
    mask_weight: float = 1.0
    #: Where "huber" turns from squared to linear, metres.
    huber_delta: float = 0.05
    #: Weight of the transparency gate's BCE against the dataset's mask (a network with a gate,
    #: :class:`transcg.gated_dfnet.GatedHeightDFNet`; 0: no such term). The depth term is
    #: metres² (1e-3 at 3 cm), the BCE ~0.1–0.7 nats, so 0.01 already lets the mask lead early on.
    mask_bce_weight: float = 0.0
    #: Weight of a second depth term on a gated network's *ungated* prediction over the transparent
    #: mask ∩ ``loss_mask`` (0: none). Through the gate alone the prediction learns only as fast as
    #: the gate opens; the height target without a gate placed the glass best of all in 60 steps
    #: (docs/dfnet.md#gated-height-dfnet), and this term gives the gated one that gradient.
    prediction_weight: float = 0.0
    #: Weight of a depth error *in front of* the truth (towards the camera) against one behind's 1,
    #: in both depth terms. A point in front of every real surface is a phantom the planner grasps
    #: at nothing; one behind is a surface grasped a little deeper. In the degraded-oracle sweep
    #: (docs/completion_sweep.md) phantoms on 9 % of the cloud already cost the 80.4 % success
    #: rate, and a 4 cm bias towards the camera grasped 0 of 34; the paper's loss is symmetric (1).
    front_weight: float = 1.0
    #: Extra weight of a glass pixel by its true height above the table, in both depth terms:
    #: ``1 + tall_weight·min(h/tall_scale_m, 1)`` (0: none; needs the batch's table plane, a
    #: height target). Trained on crops, both gated networks regress to the mean height: a glass's
    #: foot comes out right and its shoulder 5–15 cm behind the truth above 10 cm
    #: (docs/dfnet.md#the-standing-job, session 17), where the planner sends the fingers into it.
    tall_weight: float = 0.0
    #: The height (metres) at which ``tall_weight`` reaches its full value.
    tall_scale_m: float = 0.15
    #: Weight of a term on the *change* of height from pixel to pixel over the glass: the mean
    #: |Δh − Δh_true| (metres per pixel) of horizontal and vertical neighbours that are both glass
    #: (:func:`height_gradient_loss`; 0: none; a height target's ungated ``height``, and the batch's
    #: table plane). Both depth terms score each pixel on its own, and where a pixel's height is
    #: ambiguous (how tall is this glass?) the best guess regresses to the mean height: the
    #: shoulders of tall glasses came out 5–15 cm low, on training frames as on validation ones
    #: (docs/dfnet.md#a-loss-on-the-heights-slope-session-19). How fast the height grows up a wall
    #: is a local fact of the wall, which this term teaches. Measured (session 19): at 1 it did not
    #: lift the tall glass, it put it 1–3 cm lower; off by default.
    height_grad_weight: float = 0.0
    #: Neighbours whose true heights differ by more than this (metres) are not compared: a rim
    #: against the inside, one glass against the one behind it.
    height_grad_max_step_m: float = 0.01

    def __post_init__(self):
        if not self.beta >= 0:
            raise ValueError(f"LossConfig.beta must be >= 0, got {self.beta}")
        if self.depth_norm not in DEPTH_NORMS:
            raise ValueError(f"LossConfig.depth_norm must be one of {DEPTH_NORMS}, got {self.depth_norm!r}")
        if not self.mask_weight > 0:
            raise ValueError(f"LossConfig.mask_weight must be > 0, got {self.mask_weight}")
        if not self.huber_delta > 0:
            raise ValueError(f"LossConfig.huber_delta must be > 0 m, got {self.huber_delta}")
        if not self.mask_bce_weight >= 0:
            raise ValueError(f"LossConfig.mask_bce_weight must be >= 0, got {self.mask_bce_weight}")
        if not self.prediction_weight >= 0:
            raise ValueError(f"LossConfig.prediction_weight must be >= 0, got {self.prediction_weight}")
        if not self.front_weight > 0:
            raise ValueError(f"LossConfig.front_weight must be > 0, got {self.front_weight}")
        if not (self.tall_weight >= 0 and self.tall_scale_m > 0):
            raise ValueError(f"LossConfig needs tall_weight >= 0 and tall_scale_m > 0 m, got "
                             f"{self.tall_weight}, {self.tall_scale_m}")
        if not (self.height_grad_weight >= 0 and self.height_grad_max_step_m > 0):
            raise ValueError(f"LossConfig needs height_grad_weight >= 0 and height_grad_max_step_m > 0 m, "
                             f"got {self.height_grad_weight}, {self.height_grad_max_step_m}")


class DFNetLoss(torch.nn.Module):
    """L = L_d + β·L_s on a batch from :class:`transcg.training_data.TransCGDataset`.

    ``forward(pred, batch)``: pred (B, H, W) metres, or a network's parts dict (``depth`` (B, H, W)
    metres and ``mask_logit`` (B, H, W) or None, :class:`transcg.gated_dfnet.GatedHeightDFNet`);
    batch holds ``depth_gt`` (B, H, W), ``loss_mask`` (B, H, W) bool, ``depth_gt_mask`` (B, H, W)
    bool (the transparent mask, read when ``mask_weight`` is not 1 and for the gate's BCE) and
    ``fx, fy, cx, cy`` (B,). Returns ``(loss, parts)`` where parts is ``{"loss": ..,
    "loss_depth": .., "loss_normal": ..}`` (and ``"loss_mask"`` with a gate and
    ``mask_bce_weight`` > 0, ``"loss_prediction"`` with ``prediction_weight`` > 0,
    ``"loss_height_grad"`` with ``height_grad_weight`` > 0) as detached floats.
    """

    def __init__(self, config: LossConfig = LossConfig()):
        super().__init__()
        self.config = config

    def forward(self, pred, batch: dict) -> tuple[torch.Tensor, dict]:
        logit = pred.get("mask_logit") if isinstance(pred, dict) else None
        ungated = pred.get("prediction") if isinstance(pred, dict) and logit is not None else None
        height = pred.get("height") if isinstance(pred, dict) else None
        pred = pred["depth"] if isinstance(pred, dict) else pred
        gt, mask = batch["depth_gt"], batch["loss_mask"].bool()
        weight = None
        if self.config.mask_weight != 1.0:
            weight = 1.0 + (self.config.mask_weight - 1.0) * batch["depth_gt_mask"].to(pred.dtype)
        tall = self._tall_weight(gt, batch)
        if tall is not None:
            weight = tall if weight is None else weight * tall
        l_d = depth_loss(pred, gt, mask, self.config.depth_norm, weight, self.config.huber_delta,
                         self.config.front_weight)
        if self.config.beta > 0:
            l_s = normal_loss(pred, gt, mask, batch["fx"], batch["fy"], batch["cx"], batch["cy"])
        else:
            l_s = torch.zeros((), dtype=pred.dtype, device=pred.device)
        loss = l_d + self.config.beta * l_s
        parts = {"loss_depth": l_d.item(), "loss_normal": l_s.item()}
        if logit is not None and self.config.mask_bce_weight > 0:
            l_m = mask_bce(logit, batch["depth_gt_mask"])
            loss = loss + self.config.mask_bce_weight * l_m
            parts["loss_mask"] = l_m.item()
        if ungated is not None and self.config.prediction_weight > 0:
            glass = mask & batch["depth_gt_mask"].bool()
            l_p = depth_loss(ungated, gt, glass, self.config.depth_norm, tall, self.config.huber_delta,
                             self.config.front_weight)
            loss = loss + self.config.prediction_weight * l_p
            parts["loss_prediction"] = l_p.item()
        if self.config.height_grad_weight > 0:
            l_g = self._height_grad(height, gt, mask, batch)
            loss = loss + self.config.height_grad_weight * l_g
            parts["loss_height_grad"] = l_g.item()
        return loss, {"loss": loss.item(), **parts}

    def _height_grad(self, height, gt: torch.Tensor, mask: torch.Tensor, batch: dict) -> torch.Tensor:
        if height is None or "plane" not in batch:
            raise ValueError("LossConfig.height_grad_weight needs a height target's parts (return_parts) "
                             "and the batch's table plane (with_plane=True)")
        glass = mask & batch["depth_gt_mask"].bool() & batch["plane_ok"].bool().reshape(-1, 1, 1)
        return height_gradient_loss(height, _true_height(gt, batch), glass, self.config.height_grad_max_step_m)

    def _tall_weight(self, gt: torch.Tensor, batch: dict) -> torch.Tensor | None:
        """(B, H, W) ``1 + tall_weight·min(h/tall_scale_m, 1)`` on the glass, 1 elsewhere and on
        images whose plane fit failed; ``None`` when ``tall_weight`` is 0."""
        cfg = self.config
        if cfg.tall_weight == 0:
            return None
        if "plane" not in batch:
            raise ValueError("LossConfig.tall_weight needs the batch's table plane (a height target's "
                             "dataset, with_plane=True)")
        ramp = (_true_height(gt, batch) / cfg.tall_scale_m).clamp(0.0, 1.0)
        on = batch["depth_gt_mask"].bool() & batch["plane_ok"].bool().reshape(-1, 1, 1)
        return 1.0 + cfg.tall_weight * torch.where(on, ramp, torch.zeros_like(ramp))


def _true_height(gt: torch.Tensor, batch: dict) -> torch.Tensor:
    """(B, H, W) metres above the batch's table plane of each pixel's true point (gt (B, H, W) m)."""
    gt = gt.detach().float()
    rays = pixel_rays(batch["fx"], batch["fy"], batch["cx"], batch["cy"], gt.shape[-2], gt.shape[-1], gt)
    return height_from_depth(gt, batch["plane"].to(gt), rays)


def height_gradient_loss(height: torch.Tensor, true_height: torch.Tensor, mask: torch.Tensor,
                         max_step_m: float = 0.01) -> torch.Tensor:
    """Mean |Δh − Δh_true| (metres per pixel) over the horizontal and vertical neighbour pairs that
    both lie in ``mask`` and whose true heights differ by at most ``max_step_m``; per image, then
    over the images that have such pairs (0 when none has).

    height, true_height: (B, H, W) metres above the table; mask: (B, H, W) bool.
    """
    height, true_height = height.float(), true_height.float()
    total = torch.zeros(height.shape[0], dtype=height.dtype, device=height.device)
    count = torch.zeros_like(total)
    for dim in (-1, -2):
        d_pred, d_true = torch.diff(height, dim=dim), torch.diff(true_height, dim=dim)
        pair = _both(mask, dim) & (d_true.abs() <= max_step_m) & torch.isfinite(d_true)
        error = torch.where(pair, (d_pred - d_true.nan_to_num()).abs(), torch.zeros_like(d_pred))
        total = total + error.sum(dim=(-2, -1))
        count = count + pair.sum(dim=(-2, -1))
    has = count > 0
    if not bool(has.any()):
        return height.sum() * 0.0  # keeps the graph
    return (total[has] / count[has]).mean()


def _both(mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Neighbour pairs along ``dim`` whose two pixels are both in ``mask`` (one shorter along it)."""
    n = mask.shape[dim]
    return mask.narrow(dim, 0, n - 1) & mask.narrow(dim, 1, n - 1)


def mask_bce(logit: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy (nats) of gate logits (B, H, W) against the transparent mask (B, H, W)
    bool, averaged per image over every pixel, then over the images."""
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logit.float(), mask.float(), reduction="none")
    return _masked_image_mean(bce, torch.ones_like(mask, dtype=torch.bool))
