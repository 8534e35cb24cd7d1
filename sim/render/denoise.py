"""Intel Open Image Denoise on the CPU: a low-spp render made clean, guided by albedo and normals.

Why: a real D435's colour image has no path-tracing noise, and grain a network can learn from is
a cue that does not exist on the robot. OIDN's ``RT`` filter (a U-Net trained on path-traced
images; its weights are compiled into the ``pyoidn`` wheel, nothing is downloaded) takes the noisy
linear radiance and two feature images of the same samples — albedo and shading normal — and keeps
the edges those features show (glass silhouettes, texture seen through glass) while averaging the
noise away. It runs on any x86-64 CPU (SSE4.1 up to AVX-512/AMX): its output differs in the last
bits between instruction sets, so tests compare it with tolerances, never bytes.
"""

from __future__ import annotations

import numpy as np

#: OIDN filter qualities: ``high`` (the full network), ``balanced`` and ``fast`` (smaller, faster).
QUALITIES = ("high", "balanced", "fast")


def _pyoidn():
    try:
        import pyoidn
    except ImportError as exc:  # pragma: no cover - pinned in pyproject.toml
        raise RuntimeError("RenderConfig(denoise=True) needs Intel Open Image Denoise: "
                           "pip install pyoidn (pinned in pyproject.toml; `make setup`)") from exc
    return pyoidn


def _channels(image: np.ndarray, name: str, shape: tuple, lo: float, hi: float) -> np.ndarray:
    arr = np.asarray(image, dtype=np.float32)
    if arr.shape != shape:
        raise ValueError(f"{name} must have the colour's shape {shape}, got {arr.shape}")
    return np.ascontiguousarray(np.clip(np.nan_to_num(arr, nan=0.0, posinf=hi, neginf=lo), lo, hi))


def denoise(color: np.ndarray, albedo: np.ndarray, normal: np.ndarray, quality: str = "high") -> np.ndarray:
    """Denoise a path-traced image with OIDN's ``RT`` filter (HDR mode) on the CPU.

    Args:
        color: (H, W, 3) linear radiance, >= 0 (any scale: HDR mode; exposure comes after).
        albedo: (H, W, 3) in [0, 1], averaged over the same samples as ``color``.
        normal: (H, W, 3) world-space shading normals in [-1, 1] (averages of unit vectors).
        quality: one of :data:`QUALITIES`.

    Returns:
        (H, W, 3) float32 denoised linear radiance, >= 0.
    """
    if quality not in QUALITIES:
        raise ValueError(f"denoiser quality must be one of {QUALITIES}, got {quality!r}")
    c = np.asarray(color, dtype=np.float32)
    if c.ndim != 3 or c.shape[2] != 3 or min(c.shape[:2]) < 1:
        raise ValueError(f"color must be (H, W, 3), got {c.shape}")
    c = _channels(c, "color", c.shape, 0.0, np.finfo(np.float32).max)
    a = _channels(albedo, "albedo", c.shape, 0.0, 1.0)
    n = _channels(normal, "normal", c.shape, -1.0, 1.0)
    out = _pyoidn().denoise(c, a, n, hdr=True, quality=quality)
    return np.maximum(out, 0.0)
