"""The table plane fit (RANSAC) and depth ⇄ height along the rays, on synthetic planes with known answers."""

import numpy as np
import pytest
import torch

from transcg.table_plane import (PlaneFitConfig, depth_from_height, fit_table_plane, height_from_depth,
                                 pixel_rays)

W, H = 80, 60
FX, CX, CY = 70.0, 39.5, 29.5
K = np.array([[FX, 0.0, CX], [0.0, FX, CY], [0.0, 0.0, 1.0]])
#: A table seen from 60° elevation: the normal (away from the camera) tilted 30° from the optical axis.
NORMAL = np.array([0.0, np.sin(np.radians(60.0)), np.cos(np.radians(60.0))])
DIST = 0.6
BOX_H = 0.1


def _rays_np():
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return np.stack([(u - CX) / FX, (v - CY) / FX, np.ones_like(u)], axis=-1)


def _scene():
    """Depth (H, W) of the plane with a box whose top is BOX_H above it (image rows 20–40, cols
    30–50), some holes; the box mask; the true heights."""
    facing = _rays_np() @ NORMAL
    box = np.zeros((H, W), bool)
    box[20:40, 30:50] = True
    height = np.where(box, BOX_H, 0.0)
    depth = ((DIST - height) / facing).astype(np.float32)
    depth[::7, ::5] = 0.0  # sensor holes
    return depth, box, height


def _torch_plane(normal=NORMAL, dist=DIST):
    return torch.tensor([[*normal, dist]], dtype=torch.float64)


def _rays():
    return pixel_rays(torch.tensor([FX]), torch.tensor([FX]), torch.tensor([CX]), torch.tensor([CY]), H, W,
                      torch.zeros((), dtype=torch.float64))


def test_fit_finds_the_table_under_a_box_and_holes():
    depth, box, _ = _scene()
    fit = fit_table_plane(depth, K)
    assert fit.ok
    np.testing.assert_allclose(fit.normal, NORMAL, atol=1e-5)
    assert fit.distance_m == pytest.approx(DIST, abs=1e-5)
    valid = depth > 0
    assert fit.inlier_fraction == pytest.approx((valid & ~box).sum() / valid.sum(), abs=1e-2)
    assert fit == fit_table_plane(depth, K)  # seeded: the same fit every time


def test_fit_ignores_sensor_noise_on_the_table():
    depth, _, _ = _scene()
    noisy = depth + np.random.default_rng(0).normal(0, 0.002, depth.shape).astype(np.float32) * (depth > 0)
    fit = fit_table_plane(noisy, K)
    assert fit.ok and np.degrees(np.arccos(np.clip(np.dot(fit.normal, NORMAL), -1, 1))) < 1.0
    assert fit.distance_m == pytest.approx(DIST, abs=3e-3)


@pytest.mark.parametrize("case", ["empty", "few", "noise", "edge_on"])
def test_a_failed_fit_is_flagged_not_raised(case):
    rng = np.random.default_rng(1)
    depth = np.zeros((H, W), np.float32)
    if case == "few":
        depth[0, :10] = 0.7
    elif case == "noise":
        depth = rng.uniform(0.4, 1.4, (H, W)).astype(np.float32)
    elif case == "edge_on":  # a wall along the optical axis (x = 0.2 m): seen edge-on, never the table
        u = np.arange(W)
        depth[:, u > CX + 5] = (0.2 * FX / (u[u > CX + 5] - CX)).astype(np.float32)
    fit = fit_table_plane(depth, K)
    assert not fit.ok
    assert np.isfinite(fit.as_array()).all()


def test_fit_config_is_validated():
    with pytest.raises(ValueError, match="inlier_m"):
        PlaneFitConfig(inlier_m=0.0)
    with pytest.raises(ValueError, match="min_facing"):
        PlaneFitConfig(min_facing=1.0)


def test_depth_from_height_is_the_closed_form_and_inverts_height_from_depth():
    depth, box, height = _scene()
    valid = torch.from_numpy(depth > 0)[None]
    rays, plane = _rays(), _torch_plane()
    h = height_from_depth(torch.from_numpy(depth).double()[None], plane, rays)
    torch.testing.assert_close(h[valid], torch.from_numpy(height)[None][valid], atol=1e-6, rtol=0)
    z, ok = depth_from_height(torch.from_numpy(height)[None], plane, rays)
    assert ok.all()
    torch.testing.assert_close(z[valid], torch.from_numpy(depth).double()[None][valid], atol=1e-6, rtol=0)
    assert (z[0][torch.from_numpy(box)] < z[0][~torch.from_numpy(box)].max()).all()


def test_grazing_rays_and_heights_at_the_camera_get_no_depth_and_no_nan():
    # a plane whose normal is nearly perpendicular to the optical axis: the upper rays run along it
    normal = np.array([0.0, 0.999, 0.0447])
    plane = _torch_plane(normal / np.linalg.norm(normal), 0.3)
    height = torch.full((1, H, W), 0.05, dtype=torch.float64, requires_grad=True)
    z, ok = depth_from_height(height, plane, _rays())
    assert not ok.all() and ok.any()
    assert torch.isfinite(z).all() and (z[~ok] == 0).all() and (z[ok] > 0).all()
    z.sum().backward()
    assert torch.isfinite(height.grad).all()
    too_high, ok_high = depth_from_height(torch.full((1, H, W), DIST + 0.01, dtype=torch.float64),
                                          _torch_plane(), _rays())
    assert not ok_high.any() and (too_high == 0).all()
