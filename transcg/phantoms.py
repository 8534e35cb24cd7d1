"""Phantoms: completed depth in front of every real surface, and where on the image they lie
(docs/dfnet.md#where-the-phantoms-lie-and-a-loss-that-charges-them-session-12).

A pixel is a phantom when its depth lies more than :data:`PHANTOM_MARGIN_M` in front of the true
surface: the grasp planner takes it for an object and closes on nothing. Where it lies says what
made it. On the transparent mask it is glass placed too near. In a ring just outside the mask it
is a gate or a filter bleeding past the glass's outline. Elsewhere it is geometry invented where
the sensor saw the true surface. ``grasping`` counts the same margin over the planner's cloud.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

#: A point more than this in front of the true surface at its pixel is a phantom (metres).
PHANTOM_MARGIN_M = 0.03
#: Width of the ring around the transparent mask, pixels at the working size (320×240).
RING_PX = 8
#: The regions :func:`phantom_counts` splits an image into.
REGIONS = ("glass", "ring", "elsewhere")


def is_phantom(depth_m: np.ndarray, depth_gt: np.ndarray, margin_m: float = PHANTOM_MARGIN_M) -> np.ndarray:
    """Bool array (the inputs' shape): depth present and more than ``margin_m`` in front of a true
    surface (``depth_gt`` > 0), metres."""
    return (depth_gt > 0) & (depth_m > 0) & (depth_m < depth_gt - margin_m)


def phantom_counts(depth_m, depth_gt, mask, valid=None, margin_m: float = PHANTOM_MARGIN_M,
                   ring_px: int = RING_PX) -> dict[str, tuple[int, int]]:
    """Phantom pixels of one image per region, as ``{region: (phantoms, pixels)}``.

    Args:
        depth_m: H×W depth to score, metres (0 = missing, never a phantom).
        depth_gt: H×W exact depth, metres; pixels without one (≤ 0) are not counted.
        mask: H×W transparent mask (bool or 0/1).
        valid: H×W bool of the pixels to count, or None for every pixel with a true depth.
        margin_m: how far in front of the truth a phantom lies; ring_px: the ring's width.
    Returns:
        for each of :data:`REGIONS` (the mask, the ``ring_px`` pixels around it, the rest): the
        number of phantom pixels and of counted pixels.
    """
    depth_m, depth_gt = np.asarray(depth_m, dtype=np.float64), np.asarray(depth_gt, dtype=np.float64)
    mask = np.asarray(mask).astype(bool)
    if not depth_m.shape == depth_gt.shape == mask.shape or depth_m.ndim != 2:
        raise ValueError(f"phantom_counts needs H×W depth, ground truth and mask of one size; got "
                         f"{depth_m.shape}, {depth_gt.shape}, {mask.shape}")
    counted = depth_gt > 0
    if valid is not None:
        counted &= np.asarray(valid).astype(bool)
    phantom = counted & is_phantom(depth_m, depth_gt, margin_m)
    ring = ndimage.binary_dilation(mask, iterations=ring_px) & ~mask if ring_px > 0 and mask.any() else np.zeros_like(mask)
    regions = {"glass": mask, "ring": ring, "elsewhere": ~mask & ~ring}
    return {name: (int((phantom & where).sum()), int((counted & where).sum())) for name, where in regions.items()}
