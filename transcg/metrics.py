"""Depth-completion metrics of the TransCG paper (official ``utils/metrics.py``; docs/architecture.md#metrics).

Every metric is computed per image over ``mask`` (the transparent mask ∩ valid ground truth), then
averaged over the images; images whose mask is empty are skipped. Units: RMSE and MAE in metres,
REL a fraction, δ_t in percent (share of pixels with max(p/g, g/p) < t). A prediction ≤ 0 is a
failure for δ (and still counts at its value in the error metrics).
"""

from __future__ import annotations

import numpy as np
import torch

#: Metric names in the order of the paper's Table II.
METRIC_NAMES = ("rmse", "rel", "mae", "delta_1.05", "delta_1.10", "delta_1.25")
DELTA_THRESHOLDS = (1.05, 1.10, 1.25)


def _as_tensor(x, dtype=None) -> torch.Tensor:
    t = x if isinstance(x, torch.Tensor) else torch.from_numpy(np.asarray(x))
    t = t.detach().cpu()
    return t.to(dtype) if dtype is not None else t


def per_image_metrics(pred, gt, mask) -> dict[str, torch.Tensor]:
    """Per-image metrics for a batch.

    Args:
        pred, gt: (B, H, W) or (H, W) depth in metres (tensor or array).
        mask: same shape, bool: pixels to evaluate. Pixels with gt ≤ 0 are always excluded.

    Returns:
        dict name -> (B,) float64 tensor for every name in :data:`METRIC_NAMES`, plus
        ``"count"`` (B,) int64 pixels evaluated; entries of images with count 0 are NaN.
    """
    pred, gt = _as_tensor(pred, torch.float64), _as_tensor(gt, torch.float64)
    mask = _as_tensor(mask).bool()
    if pred.shape != gt.shape or mask.shape != gt.shape:
        raise ValueError(f"pred {tuple(pred.shape)}, gt {tuple(gt.shape)} and mask {tuple(mask.shape)} must match")
    if gt.dim() == 2:
        pred, gt, mask = pred[None], gt[None], mask[None]
    mask = mask & (gt > 0)
    m = mask.double()
    count = m.sum(dim=(1, 2))
    denom = torch.where(count > 0, count, torch.full_like(count, float("nan")))
    err = pred - gt
    safe_gt = torch.where(mask, gt, torch.ones_like(gt))
    out = {
        "rmse": torch.sqrt((err**2 * m).sum(dim=(1, 2)) / denom),
        "rel": ((err.abs() / safe_gt) * m).sum(dim=(1, 2)) / denom,
        "mae": (err.abs() * m).sum(dim=(1, 2)) / denom,
    }
    positive = pred > 0
    safe_pred = torch.where(positive, pred, torch.ones_like(pred))
    ratio = torch.maximum(safe_pred / safe_gt, safe_gt / safe_pred)
    for t in DELTA_THRESHOLDS:
        hit = (ratio < t) & positive & mask
        out[f"delta_{t:.2f}"] = 100.0 * hit.double().sum(dim=(1, 2)) / denom
    out["count"] = count.long()
    return out


class MetricAccumulator:
    """Accumulates per-image metrics over batches; :meth:`compute` averages over images.

    >>> acc = MetricAccumulator(); acc.update(pred, gt, mask); acc.compute()["rmse"]
    """

    def __init__(self):
        self._sums = {name: 0.0 for name in METRIC_NAMES}
        self.num_images = 0
        self.num_skipped = 0

    def update(self, pred, gt, mask) -> None:
        """Add a batch (shapes as :func:`per_image_metrics`)."""
        values = per_image_metrics(pred, gt, mask)
        keep = values["count"] > 0
        self.num_images += int(keep.sum())
        self.num_skipped += int((~keep).sum())
        for name in METRIC_NAMES:
            self._sums[name] += float(values[name][keep].sum())

    def merge_sums(self) -> torch.Tensor:
        """The running sums and counts as a float64 tensor (for all-reduce across processes)."""
        return torch.tensor([self._sums[n] for n in METRIC_NAMES] + [self.num_images, self.num_skipped], dtype=torch.float64)

    def load_sums(self, packed: torch.Tensor) -> None:
        """Replace the running sums with a tensor produced by :meth:`merge_sums` (e.g. after all-reduce)."""
        values = packed.tolist()
        self._sums = dict(zip(METRIC_NAMES, values[: len(METRIC_NAMES)]))
        self.num_images, self.num_skipped = int(values[-2]), int(values[-1])

    def compute(self) -> dict[str, float]:
        """Mean of each metric over the images with a non-empty mask (NaN if there were none)."""
        n = self.num_images
        result = {name: (self._sums[name] / n if n else float("nan")) for name in METRIC_NAMES}
        result["num_images"] = n
        result["num_skipped"] = self.num_skipped
        return result


def compute_metrics(pred, gt, mask) -> dict[str, float]:
    """Metrics of one batch or image, averaged over its images (see :class:`MetricAccumulator`)."""
    acc = MetricAccumulator()
    acc.update(pred, gt, mask)
    return acc.compute()


def _band_edges(values, name: str, unit: str) -> np.ndarray:
    """``values`` as (N >= 2,) float64 increasing band edges, else ValueError naming ``name``."""
    edges = np.asarray(values, dtype=np.float64)
    if edges.ndim != 1 or len(edges) < 2 or not np.all(np.diff(edges) > 0):
        raise ValueError(f"{name} must be increasing band edges in {unit}, got {values}")
    return edges


#: Height bands (metres above the table) of :class:`HeightBandErrors`: a glass's foot, its lower
#: body, and the upper body and necks of the tall ones.
HEIGHT_BANDS_M = (0.0, 0.03, 0.06, 0.10, 0.15, 0.20, float("inf"))


class HeightBandErrors:
    """Signed depth errors of the glass pixels, pooled by the truth's height above the table.

    A network that cannot tell how tall a glass is regresses to the mean height: the foot of a
    bottle comes out right and its shoulder centimetres too low, that is behind the truth, where
    the grasp planner then sends the fingers. Per band the pooled pixels give their share, RMSE,
    median signed error (prediction − truth: positive is behind the truth) and the share more
    than ``far_m`` behind the truth.

    >>> bands = HeightBandErrors(); bands.update(pred, gt, mask, height_gt); bands.compute()
    """

    def __init__(self, edges_m=HEIGHT_BANDS_M, far_m: float = 0.03):
        self.edges, self.far_m = _band_edges(edges_m, "edges_m", "metres"), float(far_m)
        self._errors: list[list[np.ndarray]] = [[] for _ in range(len(self.edges) - 1)]

    def update(self, pred, gt, mask, height_gt) -> None:
        """Add one image or a batch: depths ``pred``, ``gt`` (metres), ``mask`` (bool, the glass)
        and ``height_gt`` (metres above the table of each pixel's true point), all one shape.
        Pixels with gt ≤ 0 or a non-finite height are left out; heights below the first edge (a
        table point a fit puts a millimetre under its plane) count in the first band."""
        pred, gt, height = (_as_tensor(v, torch.float64).numpy() for v in (pred, gt, height_gt))
        mask = _as_tensor(mask).bool().numpy()
        if not (pred.shape == gt.shape == mask.shape == height.shape):
            raise ValueError(f"pred {pred.shape}, gt {gt.shape}, mask {mask.shape} and height_gt "
                             f"{height.shape} must match")
        keep = mask & (gt > 0) & np.isfinite(height)
        band = np.searchsorted(self.edges, np.maximum(height[keep], self.edges[0]), side="right") - 1
        error = (pred - gt)[keep]
        for b in range(len(self._errors)):
            self._errors[b].append(error[band == b])

    def compute(self) -> list[dict]:
        """One dict per band: ``from_m``, ``to_m``, ``share`` of the pooled pixels, ``pixels``,
        ``rmse``, ``median_error`` and ``share_behind`` (NaN for an empty band)."""
        pooled = [np.concatenate(e) if e else np.zeros(0) for e in self._errors]
        total = max(sum(len(e) for e in pooled), 1)
        nan = float("nan")
        return [{"from_m": float(lo), "to_m": float(hi), "share": len(e) / total, "pixels": len(e),
                 "rmse": float(np.sqrt(np.mean(e ** 2))) if len(e) else nan,
                 "median_error": float(np.median(e)) if len(e) else nan,
                 "share_behind": float(np.mean(e > self.far_m)) if len(e) else nan}
                for lo, hi, e in zip(self.edges[:-1], self.edges[1:], pooled)]


TILT_BANDS_DEG = (0.0, 10.0, 20.0, 30.0, 45.0, 60.0, 90.0)


class TiltBandErrors:
    """Glass RMSE per image, averaged over the images whose camera tilt (degrees between the optical
    axis and the table's normal, :func:`transcg.table_plane.camera_tilt_deg`) falls in each band:
    the error of a completion that sees the glass from above differs from its error from the side.

    >>> tilts = TiltBandErrors(); tilts.update(pred, gt, mask, tilt_deg); tilts.compute()
    """

    def __init__(self, edges_deg=TILT_BANDS_DEG):
        self.edges = _band_edges(edges_deg, "edges_deg", "degrees")
        self._rmse: list[list[float]] = [[] for _ in range(len(self.edges) - 1)]

    def update(self, pred, gt, mask, tilt_deg: float) -> None:
        """Add one image: depths ``pred``, ``gt`` (H, W) metres, ``mask`` (H, W) bool (the glass) and
        its camera's tilt in degrees. An image without a glass pixel of valid truth, or with a
        non-finite tilt (the plane fit failed), is left out."""
        pred, gt = (_as_tensor(v, torch.float64).numpy() for v in (pred, gt))
        mask = _as_tensor(mask).bool().numpy()
        if not (pred.shape == gt.shape == mask.shape) or pred.ndim != 2:
            raise ValueError(f"pred {pred.shape}, gt {gt.shape} and mask {mask.shape} must be one (H, W) image")
        keep = mask & (gt > 0)
        if not keep.any() or not np.isfinite(tilt_deg):
            return
        band = int(np.clip(np.searchsorted(self.edges, tilt_deg, side="right") - 1, 0, len(self._rmse) - 1))
        self._rmse[band].append(float(np.sqrt(np.mean((pred - gt)[keep] ** 2))))

    def compute(self) -> list[dict]:
        """One dict per band: ``from_deg``, ``to_deg``, ``frames`` and ``rmse`` (the mean of the
        images' glass RMSE; NaN for an empty band)."""
        return [{"from_deg": float(lo), "to_deg": float(hi), "frames": len(r),
                 "rmse": float(np.mean(r)) if r else float("nan")}
                for lo, hi, r in zip(self.edges[:-1], self.edges[1:], self._rmse)]
