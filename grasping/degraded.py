"""Degraded oracles: the simulator's exact depth with controlled, seeded errors (docs/completion_sweep.md).

``DegradedDepth(DegradedConfig(bias_m=0.02))`` is a depth source (``transcg.completion``
protocol, an oracle: ``uses_ground_truth = True``) that starts from the ground truth and adds the
errors a depth-completion network makes, each a named parameter, so that a sweep can measure how
good completed depth must be for a grasp to succeed.

On the transparent mask (the glass):

- ``bias_m``: a shift along the viewing ray, metres; positive moves the surface towards the
  camera (in front of the truth, the shipped DFNet's error), negative away. Depth is z along the
  optical axis, so a shift ``b`` along the ray changes z by ``b·cos θ`` (θ = the pixel's angle
  to the optical axis).
- ``noise_sigma_m``, ``noise_corr_px``: spatially correlated Gaussian noise along the ray, of
  standard deviation σ and correlation length ℓ pixels: its autocorrelation is
  ``exp(-r² / 2ℓ²)`` (white noise blurred with a Gaussian of σ = ℓ/√2, scaled to unit variance).
- ``hole_fraction``: that share of the mask's pixels set to 0 (no measurement), in blobs of
  ``hole_size_px`` correlation length.
- ``boundary_px``: the objects' outlines moved outwards (> 0: the nearest glass depth bleeds
  over the background, as a completion network smears edges) or inwards (< 0: the rim takes the
  depth of the surroundings), in pixels.

Off the mask:

- ``flying_fraction``: that share of the depth-edge pixels (3×3 depth range above
  ``edge_jump_m``) set to a depth between the near and far side, as a blurring network does.
- ``phantom_fraction``: that share of the off-mask pixels, in blobs of ``phantom_size_px``, moved
  towards the camera along the ray by a distance drawn uniformly in ``phantom_range_m``: points in
  front of the true surface that the planner takes for objects.

Every random draw comes from ``(seed, the frame's seed)``, one stream per error kind, so the same
frame gets the same noise field at every level of a sweep (common random numbers) and switching
one error on does not change another's draws. All zero gives exactly the ground truth.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import cv2
import numpy as np

from transcg.completion import GroundTruth

#: Spec-string keys (``degraded:bias=0.02,noise=0.01``) and the fields they set.
SPEC_KEYS = {"bias": "bias_m", "noise": "noise_sigma_m", "corr": "noise_corr_px", "holes": "hole_fraction",
             "hole_px": "hole_size_px", "boundary": "boundary_px", "flying": "flying_fraction",
             "phantom": "phantom_fraction", "phantom_near": "phantom_near_m", "phantom_far": "phantom_far_m",
             "phantom_px": "phantom_size_px", "seed": "seed"}
SPEC_PREFIX = "degraded"


@dataclass(frozen=True)
class DegradedConfig:
    """The errors added to the ground truth (module docstring). Metres, pixels, fractions in [0, 1].

    Attributes:
        bias_m: shift along the ray on the mask, positive towards the camera.
        noise_sigma_m, noise_corr_px: correlated noise on the mask (σ metres, ℓ pixels; ℓ = 0: white).
        hole_fraction, hole_size_px: holes on the mask.
        boundary_px: outlines dilated (> 0) or eroded (< 0).
        flying_fraction, edge_jump_m: flying pixels off the mask at depth edges of that jump.
        phantom_fraction, phantom_near_m, phantom_far_m, phantom_size_px: phantom points off the
            mask, moved towards the camera by U(near, far) metres along the ray. The default near
            distance, 4 cm, puts even a corner pixel's phantom (cos θ ≈ 0.85) more than the trials'
            3 cm phantom margin in front.
        seed: base seed of every draw.
    """

    bias_m: float = 0.0
    noise_sigma_m: float = 0.0
    noise_corr_px: float = 8.0
    hole_fraction: float = 0.0
    hole_size_px: float = 4.0
    boundary_px: int = 0
    flying_fraction: float = 0.0
    edge_jump_m: float = 0.02
    phantom_fraction: float = 0.0
    phantom_near_m: float = 0.04
    phantom_far_m: float = 0.10
    phantom_size_px: float = 4.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("hole_fraction", "flying_fraction", "phantom_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"DegradedConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("noise_sigma_m", "noise_corr_px", "hole_size_px", "phantom_size_px", "edge_jump_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"DegradedConfig.{name} must be >= 0, got {getattr(self, name)}")
        if abs(self.bias_m) > 1.0:
            raise ValueError(f"DegradedConfig.bias_m must be within ±1 m, got {self.bias_m}")
        if not 0.0 <= self.phantom_near_m <= self.phantom_far_m:
            raise ValueError(f"DegradedConfig needs 0 <= phantom_near_m <= phantom_far_m, got "
                             f"{self.phantom_near_m}, {self.phantom_far_m}")
        if int(self.boundary_px) != self.boundary_px or abs(self.boundary_px) > 50:
            raise ValueError(f"DegradedConfig.boundary_px must be an integer within ±50, got {self.boundary_px}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"DegradedConfig.seed must be a non-negative integer, got {self.seed}")

    def spec(self) -> str:
        """The canonical spec string: ``degraded:`` and the parameters that differ from the
        defaults, in :data:`SPEC_KEYS` order (``degraded`` alone = the exact ground truth)."""
        default = DegradedConfig()
        parts = [f"{key}={_fmt(getattr(self, name))}" for key, name in SPEC_KEYS.items()
                 if getattr(self, name) != getattr(default, name)]
        return SPEC_PREFIX + (":" + ",".join(parts) if parts else "")


def _fmt(value) -> str:
    return str(int(value)) if float(value).is_integer() and not isinstance(value, float) else f"{value:g}"


def is_degraded_spec(spec: str) -> bool:
    """Whether ``spec`` names a degraded oracle (``degraded`` or ``degraded:key=value,...``)."""
    return spec == SPEC_PREFIX or spec.startswith(SPEC_PREFIX + ":")


def parse_degraded(spec: str) -> DegradedConfig:
    """``"degraded:bias=0.02,noise=0.01,corr=6"`` -> :class:`DegradedConfig`.

    Keys are those of :data:`SPEC_KEYS` or the field names themselves.

    Raises:
        ValueError: not a degraded spec, an unknown key, a value that is not a number, or a value
            the config refuses (the message names the key).
    """
    if not is_degraded_spec(spec):
        raise ValueError(f"a degraded-oracle spec starts with '{SPEC_PREFIX}:', got {spec!r}")
    body = spec[len(SPEC_PREFIX) + 1:]
    names = {f.name: f.type for f in fields(DegradedConfig)}
    values = {}
    for item in filter(None, (p.strip() for p in body.split(","))):
        key, sep, text = item.partition("=")
        name = SPEC_KEYS.get(key.strip(), key.strip())
        if not sep or name not in names:
            raise ValueError(f"degraded spec {spec!r}: {item!r} is not key=value with a key among "
                             f"{', '.join(SPEC_KEYS)}")
        try:
            number = float(text)
        except ValueError:
            raise ValueError(f"degraded spec {spec!r}: {key}={text!r} is not a number") from None
        values[name] = int(number) if names[name] in ("int", int) and number.is_integer() else number
    return DegradedConfig(**values)


class DegradedDepth:
    """The ground truth with :class:`DegradedConfig`'s errors (a ``transcg.completion`` oracle).

    ``complete(rgb, depth_m, K, truth=GroundTruth(...))`` -> H×W float32 metres; the RGB and the
    raw depth are not looked at.
    """

    uses_ground_truth = True

    def __init__(self, config: DegradedConfig = DegradedConfig()):
        self.degraded = config
        self.name = config.spec()
        self.config = asdict(config)

    def complete(self, rgb, depth_m, K, truth: GroundTruth) -> np.ndarray:
        if truth.mask is None:
            raise ValueError(f"depth source {self.name!r} needs the transparent mask with the ground truth")
        return degrade(truth.depth_m, truth.mask, K, self.degraded, truth.seed)


def degrade(depth_gt: np.ndarray, mask: np.ndarray, K: np.ndarray, config: DegradedConfig,
            frame_seed: int = 0) -> np.ndarray:
    """The errors of ``config`` applied to exact depth.

    Args:
        depth_gt: H×W float metres, 0 = no surface (kept 0).
        mask: H×W bool, the transparent objects' pixels.
        K: 3×3 intrinsics (for the rays' angles).
        frame_seed: the frame's seed (with ``config.seed``, what every draw comes from).
    Returns:
        H×W float32 metres; exactly ``depth_gt`` (as float32) when every error is zero.
    """
    depth = np.array(depth_gt, dtype=np.float32, copy=True)
    mask = np.asarray(mask) > 0
    if depth.ndim != 2 or mask.shape != depth.shape:
        raise ValueError(f"depth_gt must be H×W and mask the same shape, got {depth.shape} and {mask.shape}")
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence([int(config.seed), int(frame_seed)]).spawn(5)]
    valid = depth > 0
    gt = depth.copy()
    if config.boundary_px:
        depth, mask = _move_boundary(depth, mask, valid, int(config.boundary_px))
    cos = ray_cosines(depth.shape, K)
    on = mask & (depth > 0)
    if config.bias_m or config.noise_sigma_m:
        shift = np.full(depth.shape, config.bias_m, np.float64)
        if config.noise_sigma_m:
            shift += config.noise_sigma_m * smooth_field(streams[0], depth.shape, config.noise_corr_px)
        depth[on] = (depth[on] - shift[on] * cos[on]).astype(np.float32)
    if config.hole_fraction:
        depth[_pick(streams[1], on, config.hole_fraction, config.hole_size_px)] = 0.0
    off = ~mask & valid
    if config.flying_fraction:
        depth = _flying(streams[2], depth, gt, off, config)
    if config.phantom_fraction:
        picked = _pick(streams[3], off, config.phantom_fraction, config.phantom_size_px)
        dist = streams[4].uniform(config.phantom_near_m, config.phantom_far_m, int(picked.sum()))
        depth[picked] = (depth[picked] - dist * cos[picked]).astype(np.float32)
    return np.where(depth > 0, depth, 0.0).astype(np.float32)


def ray_cosines(shape, K) -> np.ndarray:
    """H×W cos θ of each pixel's ray to the optical axis (z / distance along the ray)."""
    K = np.asarray(K, dtype=np.float64)
    h, w = shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    return 1.0 / np.sqrt(x * x + y * y + 1.0)


def smooth_field(rng: np.random.Generator, shape, corr_px: float) -> np.ndarray:
    """H×W float64 zero-mean, unit-variance Gaussian field with autocorrelation ``exp(-r²/2ℓ²)``,
    ℓ = ``corr_px`` (white noise blurred with a Gaussian of σ = ℓ/√2; ℓ = 0: white noise)."""
    white = rng.standard_normal(shape).astype(np.float32)
    if corr_px > 0:
        white = cv2.GaussianBlur(white, (0, 0), sigmaX=corr_px / np.sqrt(2.0), borderType=cv2.BORDER_REFLECT)
    field = white.astype(np.float64)
    std = field.std()
    return (field - field.mean()) / (std if std > 0 else 1.0)


def _pick(rng: np.random.Generator, where: np.ndarray, fraction: float, blob_px: float) -> np.ndarray:
    """H×W bool: exactly round(fraction × count) of the ``where`` pixels, in blobs (the lowest
    values of a smooth field of correlation length ``blob_px``)."""
    out = np.zeros(where.shape, bool)
    index = np.flatnonzero(where)
    k = int(round(fraction * len(index)))
    if k == 0:
        return out
    field = smooth_field(rng, where.shape, blob_px).reshape(-1)[index]
    out.reshape(-1)[index[np.argsort(field, kind="stable")[:k]]] = True
    return out


def _move_boundary(depth, mask, valid, px: int):
    """Dilate (px > 0) or erode (px < 0) the mask; the ring takes the nearest (smallest) depth of
    the side it now belongs to within the kernel. Returns (depth, mask)."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(px) + 1, 2 * abs(px) + 1))
    m8 = mask.astype(np.uint8)
    if px > 0:
        new_mask = cv2.dilate(m8, kernel) > 0
        ring, source = new_mask & ~mask, mask & valid
    else:
        new_mask = cv2.erode(m8, kernel) > 0
        ring, source = mask & ~new_mask, ~mask & valid
    nearest = cv2.erode(np.where(source, depth, np.inf).astype(np.float32), kernel)  # min filter
    fill = ring & np.isfinite(nearest)
    out = depth.copy()
    out[fill] = nearest[fill]
    return out, new_mask


def _flying(rng, depth, gt, off, config: DegradedConfig) -> np.ndarray:
    kernel = np.ones((3, 3), np.uint8)
    hi = cv2.dilate(gt, kernel)
    lo = cv2.erode(np.where(gt > 0, gt, np.inf).astype(np.float32), kernel)
    edges = off & np.isfinite(lo) & (hi - lo > config.edge_jump_m)
    picked = _pick(rng, edges, config.flying_fraction, 0.0)
    out = depth.copy()
    t = rng.uniform(0.0, 1.0, int(picked.sum()))
    out[picked] = (lo[picked] + t * (hi[picked] - lo[picked])).astype(np.float32)
    return out
