"""The depth-completion protocol: what any depth source of the grasping pipeline implements.

A *depth completion* turns one RGB-D frame into the depth the grasp planner sees::

    class MyNet:
        name = "mynet"                       # the row label of the tables
        config = {"weights": "mynet.pt"}     # JSON-ready facts recorded with every run

        def complete(self, rgb, depth_m, K):  # uint8 H×W×3, float32 H×W metres, 3×3 pixels
            return refined_depth_m           # float32 H×W metres, 0 = no measurement, never NaN

The project's own sources implement it: ``transcg.infer.DepthCompleter`` (DFNet) and, in
``grasping.depth_sources``, the raw sensor depth, OpenCV inpainting, the ground truth and the
degraded oracles (``grasping.degraded``). :func:`check_completion_output` validates what a
source returned and names the source in its error, so a plug-in that returns millimetres, NaN
or the wrong shape fails with a message a user can act on.

**Batches** (optional): a source may also define ``complete_batch(rgbs B×H×W×3, depths B×H×W,
Ks B×3×3) -> B×H×W``; :func:`complete_batch` uses it when present and loops over
:meth:`DepthCompletion.complete` otherwise.

**Ground truth** (oracles only, simulation only): a source that sets the class attribute
``uses_ground_truth = True`` is called as ``complete(rgb, depth_m, K, truth=GroundTruth(...))``
with the simulator's exact depth, transparent mask and a per-frame seed. Every other source is
called with the three arguments only, so a user's plug-in never sees the truth (it cannot cheat
by accident). On the real robot there is no truth: the caller raises before calling an oracle
(:func:`needs_ground_truth` tells which sources are oracles).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

#: Largest plausible median of valid output depth, metres, of a table-top view (the upper bound of
#: ``transcg.infer.PLAUSIBLE_MEDIAN_M``); above it the output is in smaller units. A small median
#: is not refused: a poor network may well return depth near 0, and that is its error, not a unit.
MAX_MEDIAN_M = 5.0
#: Plausible table-top medians, metres, for reading a unit off a median above MAX_MEDIAN_M.
PLAUSIBLE_MEDIAN_M = (0.1, MAX_MEDIAN_M)
#: (unit, metres per unit) tried to explain an output median above MAX_MEDIAN_M.
UNIT_FACTORS = (("millimetres", 0.001), ("centimetres", 0.01), ("decimetres", 0.1))


class CompletionOutputError(ValueError):
    """A depth source returned something that is not H×W float32 metres without NaN."""


@dataclass(frozen=True)
class GroundTruth:
    """What an oracle source (``uses_ground_truth = True``) is given besides the frame.

    Attributes:
        depth_m: H×W float32 exact depth, metres (z along the optical axis), 0 = no surface.
        mask: H×W bool, the transparent objects' pixels (``None`` when the simulator gave none).
        seed: a per-frame seed (non-negative int): an oracle that draws random errors draws them
            from it, so the same frame of the same run gets the same errors.
    """

    depth_m: np.ndarray
    mask: np.ndarray | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        depth = np.asarray(self.depth_m)
        if depth.ndim != 2:
            raise ValueError(f"GroundTruth.depth_m must be H×W, got shape {depth.shape}")
        if self.mask is not None and np.shape(self.mask) != depth.shape:
            raise ValueError(f"GroundTruth.mask must have the depth's shape {depth.shape}, got {np.shape(self.mask)}")
        if int(self.seed) < 0:
            raise ValueError(f"GroundTruth.seed must be >= 0, got {self.seed}")


@runtime_checkable
class DepthCompletion(Protocol):
    """A depth source of the grasping pipeline (see the module docstring).

    Attributes:
        name: short label of the source in tables, file names and JSON (e.g. ``"dfnet"``).
        config: JSON-ready dict of what defines the source (weights path, parameters).
    """

    name: str
    config: dict

    def complete(self, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Completed depth of one frame.

        Args:
            rgb: H×W×3 uint8 RGB. depth_m: H×W float32 raw depth, metres, 0 = missing.
            K: 3×3 float64 intrinsics, pixels.
        Returns:
            H×W float32 metres, 0 = no measurement, never NaN or inf.
        """


def needs_ground_truth(source) -> bool:
    """Whether ``source`` is an oracle that must be called with ``truth=``."""
    return bool(getattr(source, "uses_ground_truth", False))


def source_name(source) -> str:
    """``source.name`` or, for an object without one, its class name (for error messages)."""
    return str(getattr(source, "name", type(source).__name__))


def run_completion(source, rgb, depth_m, K, truth: GroundTruth | None = None) -> np.ndarray:
    """Call ``source.complete`` as the protocol says and validate the result.

    The truth is passed only to an oracle (:func:`needs_ground_truth`); an oracle without it is
    an error naming the source.

    Raises:
        ValueError: an oracle called without ground truth.
        CompletionOutputError: the result is not H×W float32 metres without NaN.
    """
    if needs_ground_truth(source):
        if truth is None:
            raise ValueError(f"depth source {source_name(source)!r} needs ground-truth depth (simulation "
                             f"only); use raw, inpaint or dfnet on the real robot")
        out = source.complete(rgb, depth_m, K, truth=truth)
    else:
        out = source.complete(rgb, depth_m, K)
    return check_completion_output(out, np.shape(depth_m), source_name(source))


def complete_batch(source, rgbs, depths, Ks) -> np.ndarray:
    """B×H×W float32 completions of a batch (the source's ``complete_batch`` when it has one).

    Oracles are not batched (each frame needs its own truth): call :func:`run_completion`.
    """
    depths = np.asarray(depths)
    if depths.ndim != 3:
        raise ValueError(f"depths must be B×H×W, got shape {depths.shape}")
    if needs_ground_truth(source):
        raise ValueError(f"depth source {source_name(source)!r} uses ground truth: complete its frames one "
                         f"by one with run_completion(..., truth=...)")
    batch = getattr(source, "complete_batch", None)
    if batch is not None:
        out = np.asarray(batch(rgbs, depths, Ks))
        if out.shape != depths.shape:
            raise CompletionOutputError(f"depth source {source_name(source)!r}: complete_batch returned shape "
                                        f"{out.shape}, expected {depths.shape}")
        return np.stack([check_completion_output(o, depths.shape[1:], source_name(source)) for o in out])
    return np.stack([run_completion(source, r, d, k) for r, d, k in zip(rgbs, depths, Ks)])


def check_completion_output(depth, shape, name: str = "depth source") -> np.ndarray:
    """Validate a completed depth map and return it as a float32 array.

    Args:
        depth: what the source returned.
        shape: the expected (H, W) (the input depth's).
        name: the source's name, put in every error message.
    Returns:
        H×W float32 metres (a float64 result is converted; nothing else is changed).
    Raises:
        CompletionOutputError: not a numpy array (a torch tensor is accepted), not floating point,
            the wrong shape, NaN or inf, negative values, or a median above 5 m (millimetres,
            centimetres or decimetres instead of metres).
    """
    if hasattr(depth, "detach") and hasattr(depth, "numpy"):  # a torch tensor, without importing torch
        depth = depth.detach().cpu().numpy()
    if not isinstance(depth, np.ndarray):
        raise CompletionOutputError(f"depth source {name!r} returned {type(depth).__name__}; expected a numpy "
                                    f"array H×W float32 metres")
    if tuple(depth.shape) != tuple(shape):
        raise CompletionOutputError(f"depth source {name!r} returned shape {depth.shape}; expected {tuple(shape)} "
                                    f"(the input depth's H×W)")
    if not np.issubdtype(depth.dtype, np.floating):
        raise CompletionOutputError(f"depth source {name!r} returned dtype {depth.dtype}; expected float32 metres "
                                    f"(a uint16 depth PNG is in millimetres or 0.25 mm units)")
    finite = np.isfinite(depth)
    if not finite.all():
        raise CompletionOutputError(f"depth source {name!r} returned {int((~finite).sum())} NaN/inf pixels; "
                                    f"expected 0 for 'no measurement'")
    if depth.size and depth.min() < 0:
        raise CompletionOutputError(f"depth source {name!r} returned negative depth ({float(depth.min()):g}); "
                                    f"expected metres >= 0")
    _check_units(depth, name)
    return depth.astype(np.float32, copy=False)


def _check_units(depth: np.ndarray, name: str) -> None:
    valid = depth[depth > 0]
    if not valid.size:
        return
    median = float(np.median(valid))
    lo, hi = PLAUSIBLE_MEDIAN_M
    if median <= MAX_MEDIAN_M:
        return
    readings = [unit for unit, f in UNIT_FACTORS if lo <= median * f <= hi]
    hint = f"it looks like {readings[0]}" if readings else "no unit makes it a table-top scene"
    raise CompletionOutputError(f"depth source {name!r} returned depth with median {median:.4g}, above the "
                                f"{hi:g} m of a table-top view; expected metres: {hint}")
