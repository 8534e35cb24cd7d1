"""The input convention of a set of DFNet weights: what depth the network was trained to see.

Two conventions exist, and the weights' config JSON (``metadata.input_convention``, written by
:func:`transcg.weights_io.save_weights`) says which one a file follows; a file without the key is ours.

``"metres"`` (ours, :mod:`transcg.training_data`): raw depth in metres at the working size, depth outside
[depth_min, depth_max] set to 0; the network outputs metres.

``"official"`` (the official TransCG ``inference.py`` of the released checkpoint), per image at the
working size (320×240, images resized with nearest neighbour):

1. depth outside [depth_min, depth_max] and NaN set to 0 (missing);
2. depth outside mean ± ``depth_coefficient``·std of the valid pixels set to 0;
3. every missing pixel filled with its nearest valid pixel (``inpainting``; in (row, col) pixel
   space, as ``scipy.interpolate.NearestNDInterpolator`` does);
4. divided by ``depth_norm``, then min–max normalised with a margin of half the image's std:
   ``lo = min − std/2 − 1e-6``, ``hi = max + std/2 + 1e-6``, ``d' = (d − lo) / (hi − lo)``;
5. the network's output is mapped back with ``out·(hi − lo) + lo`` and multiplied by ``depth_norm``.

Not copied: the official ``Inferencer`` never calls ``model.eval()``, so its BatchNorm layers use
the statistics of the one image being completed; we run them in eval mode (running statistics),
as the official ``test.py`` does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from transcg.config_dict import config_from_dict

CONVENTIONS = ("metres", "official")
#: The margin the official normalisation leaves below the minimum and above the maximum, in stds.
OFFICIAL_STD_MARGIN = 0.5
#: Added to the official normalisation's range so that a constant image does not divide by 0.
OFFICIAL_EPS = 1e-6


@dataclass(frozen=True)
class InputConvention:
    """How depth is prepared for a set of DFNet weights (see the module docstring).

    Attributes:
        kind: ``"metres"`` (ours) or ``"official"`` (the official TransCG inference).
        depth_min, depth_max: valid raw depth range, metres; other values are missing.
        depth_norm: official only: depth is divided by it before the normalisation (1.0).
        depth_coefficient: official only: valid depth is within mean ± c·std (10.0).
        inpainting: official only: fill missing pixels by nearest-neighbour interpolation.
    """

    kind: str = "metres"
    depth_min: float = 0.3
    depth_max: float = 1.5
    depth_norm: float = 1.0
    depth_coefficient: float = 10.0
    inpainting: bool = True

    def __post_init__(self):
        if self.kind not in CONVENTIONS:
            raise ValueError(f"InputConvention.kind must be one of {CONVENTIONS}, got {self.kind!r}")
        if not 0 <= self.depth_min < self.depth_max:
            raise ValueError(f"InputConvention: need 0 <= depth_min < depth_max, got {self.depth_min}, {self.depth_max}")
        if not (self.depth_norm > 0 and self.depth_coefficient > 0):
            raise ValueError("InputConvention.depth_norm and depth_coefficient must be > 0")

    @property
    def official(self) -> bool:
        return self.kind == "official"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict, source: str = "input convention") -> "InputConvention":
        """Build from a dict (the weights' JSON) with :func:`transcg.config_dict.config_from_dict`;
        a non-dict or unknown keys are a ValueError naming ``source``."""
        return config_from_dict(cls, values, f"{source}: input_convention")


def read_convention(weights_path) -> InputConvention:
    """The input convention the weights were saved with (:func:`transcg.weights_io.weights_config`:
    the file's header, else the JSON beside it); ours if neither records one."""
    from transcg.weights_io import weights_config

    values = (weights_config(weights_path).get("metadata") or {}).get("input_convention")
    return InputConvention() if values is None else InputConvention.from_dict(values, str(weights_path))


def fill_nearest(depth: np.ndarray) -> np.ndarray:
    """Fill every pixel ≤ 0 of an (H, W) map with the nearest pixel > 0 (Euclidean, pixel units).

    The same KD-tree query that ``scipy.interpolate.NearestNDInterpolator`` makes, so that ties
    go the same way as in the official code. A map without valid pixels is returned unchanged.
    """
    from scipy.spatial import cKDTree  # a project dependency; imported here to keep import cheap

    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy()
    tree = cKDTree(np.argwhere(valid).astype(np.float64))
    holes = np.argwhere(~valid)
    _, nearest = tree.query(holes.astype(np.float64), k=1)
    filled = depth.copy()
    filled[holes[:, 0], holes[:, 1]] = depth[valid][nearest]
    return filled


def official_normalise(depth_m: np.ndarray, convention: InputConvention) -> tuple[np.ndarray, float, float]:
    """Steps 1–4 of the official preprocessing for one (H, W) depth map at the working size.

    Args:
        depth_m: (H, W) float raw depth, metres; 0 or NaN = missing.
        convention: an ``"official"`` convention.

    Returns:
        (normalised (H, W) float32, lo, hi): the network input and the range that maps its output
        back to metres, ``metres = (out·(hi − lo) + lo)·depth_norm`` (see :func:`official_denormalise`).
    """
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    d = np.where((d < convention.depth_min) | (d > convention.depth_max), np.float32(0), d)
    valid = d[d > 0]
    mu, sd = (float(valid.mean()), float(valid.std())) if valid.size else (0.0, 1.0)
    spread = convention.depth_coefficient * sd
    d = np.where((d < mu - spread) | (d > mu + spread), np.float32(0), d)
    if convention.inpainting:
        d = fill_nearest(d)
    d = d / np.float32(convention.depth_norm)
    margin = OFFICIAL_STD_MARGIN * float(d.std())
    lo = float(d.min()) - margin - OFFICIAL_EPS
    hi = float(d.max()) + margin + OFFICIAL_EPS
    return ((d - lo) / (hi - lo)).astype(np.float32), lo, hi


def official_denormalise(out, lo: float, hi: float, convention: InputConvention):
    """Step 5: the network's (H, W) output (numpy or torch) back to metres."""
    return (out * (hi - lo) + lo) * convention.depth_norm

