"""Path tracing only the pixels a nearest-neighbour resize reads.

Why: the completion networks read the colour image at their working size (320×240,
``transcg.infer.WORKING_SIZE``) through a nearest-neighbour resize, so of a 640×360 image they see
one pixel in three. Rendering those pixels alone, each over its own footprint at the same samples
per pixel as a full render, costs a third of the path tracing and of the denoiser, and the network
reads what a full render would have given it at those pixels up to the Monte Carlo sample and the
denoiser's view of the neighbourhood (it sees the rendered grid, whose neighbours are one to two
pixels apart).
"""

from __future__ import annotations

import numpy as np


def nearest_source_indices(n_in: int, n_out: int) -> np.ndarray:
    """(n_out,) int64 source indices a nearest-neighbour resize from ``n_in`` to ``n_out`` samples
    reads along one axis: ``floor(i · n_in / n_out)`` in float32, clipped to ``n_in − 1``, as
    ``torch.nn.functional.interpolate(mode="nearest")`` and ``cv2.INTER_NEAREST`` compute it."""
    if not (int(n_in) == n_in >= 1 and int(n_out) == n_out >= 1):
        raise ValueError(f"sizes must be positive integers, got {n_in} -> {n_out}")
    if n_out == n_in:
        return np.arange(n_in, dtype=np.int64)
    scale = np.float32(n_in) / np.float32(n_out)
    idx = np.floor(np.arange(n_out, dtype=np.float32) * scale).astype(np.int64)
    return np.minimum(idx, n_in - 1)


def check_grid(size: tuple[int, int], grid: tuple[int, int]) -> tuple[int, int]:
    """``grid`` as (width, height) ints, ValueError unless 1 <= grid <= size on both axes."""
    if len(grid) != 2 or any(int(g) != g for g in grid):
        raise ValueError(f"grid must be (width, height) integers, got {grid}")
    gw, gh = int(grid[0]), int(grid[1])
    if not (1 <= gw <= size[0] and 1 <= gh <= size[1]):
        raise ValueError(f"grid {grid} must be within 1..{size[0]} × 1..{size[1]} (the image size)")
    return gw, gh


def grid_pixels(size: tuple[int, int], grid: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The image columns and rows (pixel indices at ``size`` = (width, height)) that a nearest
    resize to ``grid`` = (width, height) reads."""
    gw, gh = check_grid(size, grid)
    return nearest_source_indices(size[0], gw), nearest_source_indices(size[1], gh)


def expand_grid(values: np.ndarray, cols: np.ndarray, rows: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The (H, W, ...) image at ``size`` whose pixel (rows[i], cols[j]) is ``values[i, j]`` and
    whose every other pixel copies the rendered pixel at or before it on both axes (so a nearest
    resize to the grid gives ``values`` back exactly)."""
    col_of = np.searchsorted(cols, np.arange(size[0]), side="right") - 1
    row_of = np.searchsorted(rows, np.arange(size[1]), side="right") - 1
    return values[row_of][:, col_of]


def jittered_rays(T_world_cam: np.ndarray, K: np.ndarray, cols: np.ndarray, rows: np.ndarray, spp: int,
                  near_clip_m: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """World-frame origins and unit directions, (len(rows)·len(cols)·spp, 3) float64, of ``spp``
    rays per grid pixel, each uniformly jittered over its pixel's footprint (OpenCV pixel (u, v)
    spans u ± 0.5, v ± 0.5), starting on the near-clip plane ``z = near_clip_m`` of the camera.
    Order: row-major over the grid, a pixel's samples consecutive."""
    n = len(rows) * len(cols) * spp
    u = np.repeat(np.tile(cols, len(rows)), spp) + rng.random(n) - 0.5
    v = np.repeat(np.repeat(rows, len(cols)), spp) + rng.random(n) - 0.5
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(n)], axis=1)
    origins = T_world_cam[:3, 3] + near_clip_m * d_cam @ T_world_cam[:3, :3].T  # z = near_clip_m
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    return origins, d_cam @ T_world_cam[:3, :3].T
