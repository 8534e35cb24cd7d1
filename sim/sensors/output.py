"""What a sensor capture returns, and the input checks shared by the sensors."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class References:
    """What the tracer knows per colour pixel (H×W float32 z-depth in metres, 0 = nothing there).

    Attributes:
        first_m: depth of the first surface of any kind (glass included) — the ideal depth.
        transparent: bool, the first surface is a dielectric.
        behind_m: first opaque surface along the straight, unrefracted ray (what lies behind glass).
        refracted_m: first opaque surface reached by following refraction only, reported at its path
            length along the pixel ray (the virtual image a sensor sees through the glass).
        refracted_optical_m: the same with the optical path length (n × length inside glass): what
            a time-of-flight sensor measures through the glass.
        reflected_m: first opaque surface reached by the mirror reflection at the first dielectric
            (or mirror) surface, at its path length along the pixel ray (the mirror image).
    """

    first_m: np.ndarray
    transparent: np.ndarray
    behind_m: np.ndarray
    refracted_m: np.ndarray
    refracted_optical_m: np.ndarray
    reflected_m: np.ndarray


@dataclass(frozen=True)
class SensorOutput:
    """One capture, in the colour camera's frame and resolution.

    Attributes:
        depth_m: H×W float32 raw depth (z along the colour camera's optical axis, metres, 0 = missing).
        references: per-pixel tracer knowledge for failure labels (``None`` if not requested).
        timings_s: seconds per stage of this capture.
        ir_left, ir_right: the 8-bit IR images (stereo only; IR resolution).
        disparity_px: float32 disparity of the left IR image (stereo only; ≤ 0 = invalid).
        K_ir: 3×3 IR intrinsics (stereo only).
        amplitude: H×W float32 return strength (time of flight only).
        signal: what the depth was read from before the sensor noise, for the sensor's ``reread``
            (stereo: the left and right IR radiance, float64 at IR resolution, the render's Monte
            Carlo sample included; time of flight: the per-pixel optical range in metres and return
            strength, float64, flat, H·W each).
    """

    depth_m: np.ndarray
    references: References | None = None
    timings_s: dict = field(default_factory=dict)
    ir_left: np.ndarray | None = None
    ir_right: np.ndarray | None = None
    disparity_px: np.ndarray | None = None
    K_ir: np.ndarray | None = None
    amplitude: np.ndarray | None = None
    signal: tuple | None = None


def check_capture_args(scene, T_world_cam, K, size, seed) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Validate the common ``capture`` arguments; returns (T_world_cam, K, (w, h)) as float64/ints."""
    if not hasattr(scene, "ray_intersect"):
        raise TypeError(f"scene must be a loaded mitsuba Scene, got {type(scene).__name__}")
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_world_cam must be a finite 4×4 pose, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("T_world_cam's rotation must be orthonormal with determinant +1")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a 3×3 intrinsic matrix with positive focal lengths, got {K.tolist()}")
    if len(size) != 2 or any(int(s) != s or s < 1 for s in size):
        raise ValueError(f"size must be (width, height) positive integers, got {size}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return T, K, (int(size[0]), int(size[1]))


def check_reread_args(previous: SensorOutput, size, needs: str) -> None:
    """Validate a sensor's ``reread`` arguments: ``previous`` carries its two-part signal (``needs``
    names it, for the error) and was captured at the colour size ``size`` = (w, h)."""
    if previous.signal is None or len(previous.signal) != 2:
        raise ValueError(f"reread needs a previous {needs}")
    if previous.depth_m.shape != (size[1], size[0]):
        raise ValueError(f"reread at size {tuple(size)}, but the previous capture is "
                         f"{previous.depth_m.shape[1]}×{previous.depth_m.shape[0]}")
