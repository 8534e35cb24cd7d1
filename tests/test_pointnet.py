"""PointNet++ operators against brute-force references."""

import numpy as np
import pytest
import torch

from conftest import requires_bf16
from grasping.pointnet import (FeaturePropagation, SetAbstraction, ball_query, farthest_point_sample,
                               three_interpolate, three_nn)


def _fps_reference(xyz, npoint):
    picks, nearest = [0], np.full(len(xyz), np.inf)
    for _ in range(npoint - 1):
        nearest = np.minimum(nearest, ((xyz - xyz[picks[-1]]) ** 2).sum(1))
        picks.append(int(np.argmax(nearest)))
    return np.array(picks)


def _ball_reference(radius, k, xyz, centres):
    out = np.zeros((len(centres), k), dtype=np.int64)
    for i, c in enumerate(centres):
        inside = np.nonzero(np.linalg.norm(xyz - c, axis=1) < radius)[0]
        if len(inside) == 0:
            inside = [int(np.argmin(np.linalg.norm(xyz - c, axis=1)))]
        first = list(inside[:k])
        out[i] = first + [first[0]] * (k - len(first))
    return out


def _cloud(n, seed):
    return np.random.default_rng(seed).uniform(-0.2, 0.2, (n, 3)).astype(np.float32)


def test_fps_matches_reference():
    xyz = _cloud(3000, 0)
    got = farthest_point_sample(torch.from_numpy(np.stack([xyz, xyz[::-1].copy()])), 200).numpy()
    assert np.array_equal(got[0], _fps_reference(xyz, 200))
    assert np.array_equal(got[1], _fps_reference(xyz[::-1].copy(), 200))


def test_fps_rejects_too_many():
    with pytest.raises(ValueError, match="npoint"):
        farthest_point_sample(torch.zeros(1, 5, 3), 6)


@pytest.mark.parametrize("n,radius,k", [(6000, 0.03, 16), (6000, 0.08, 64), (500, 0.01, 8)])
def test_ball_query_matches_reference(n, radius, k):
    xyz = _cloud(n, 1)
    centres = np.concatenate([xyz[:300], [[5.0, 5.0, 5.0]]]).astype(np.float32)  # one far-away centre
    got = ball_query(radius, k, torch.from_numpy(xyz)[None], torch.from_numpy(centres)[None])[0].numpy()
    assert np.array_equal(got, _ball_reference(radius, k, xyz, centres))


def test_three_nn_and_interpolation():
    known, unknown = _cloud(400, 2), _cloud(100, 3)
    dist, idx = three_nn(torch.from_numpy(unknown)[None], torch.from_numpy(known)[None])
    d = np.linalg.norm(unknown[:, None] - known[None], axis=-1)
    ref = np.argsort(d, axis=1)[:, :3]
    assert np.array_equal(idx[0].numpy(), ref)
    assert np.allclose(dist[0].numpy(), np.take_along_axis(d, ref, 1), atol=1e-5)
    const = torch.ones(1, 400, 5) * 2.5
    assert torch.allclose(three_interpolate(const, idx, dist), torch.full((1, 100, 5), 2.5))


def test_layers_shapes_and_device():
    xyz = torch.from_numpy(_cloud(512, 4))[None].repeat(2, 1, 1)
    sa = SetAbstraction(64, 0.1, 16, (3, 16, 32))
    new_xyz, feat, fps = sa(xyz, None)
    assert new_xyz.shape == (2, 64, 3) and feat.shape == (2, 64, 32) and fps.shape == (2, 64)
    assert new_xyz.device == xyz.device
    fp = FeaturePropagation((32 + 8, 24))
    up = fp(xyz, new_xyz, torch.zeros(2, 512, 8), feat)
    assert up.shape == (2, 512, 24)


def _lattice(step, n_side):
    g = np.arange(n_side, dtype=np.float32) * np.float32(step)
    x, y, z = np.meshgrid(g, g, g[:3], indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def test_fps_numpy_and_torch_loops_agree_with_ties():
    from grasping.pointnet import _fps_torch

    for xyz in (_cloud(2000, 5), _lattice(0.01, 12)):  # a lattice has many equal distances
        pts = torch.from_numpy(xyz)[None]
        got = farthest_point_sample(pts, 150)
        assert got.dtype == torch.int64 and torch.equal(got, _fps_torch(pts, 150))
        assert np.array_equal(got[0].numpy(), _fps_reference(xyz, 150))


@pytest.mark.parametrize("case", ["lattice_at_radius", "dense_cluster", "k_above_n", "duplicates"])
def test_grid_and_dense_ball_query_match_reference(case):
    from grasping.pointnet import _dense_ball_query

    rng = np.random.default_rng(7)
    radius, k = 0.02, 16
    if case == "lattice_at_radius":  # neighbours exactly one radius away are outside (strict <)
        xyz = _lattice(radius, 10)
    elif case == "dense_cluster":  # far more points in a ball than slots, plus sparse outliers
        xyz = np.concatenate([rng.normal(0, 0.005, (3000, 3)), rng.uniform(-1, 1, (200, 3))]).astype(np.float32)
    elif case == "k_above_n":
        xyz, k = _cloud(10, 8), 32
    else:
        xyz = np.repeat(_cloud(300, 9), 3, axis=0)
    centres = np.concatenate([xyz[rng.choice(len(xyz), 64)], rng.uniform(-0.3, 0.3, (16, 3)),
                              [[3.0, -2.0, 9.0]]]).astype(np.float32)
    ref = _ball_reference(radius, k, xyz, centres)
    pts, cen = torch.from_numpy(xyz)[None], torch.from_numpy(centres)[None]
    assert np.array_equal(ball_query(radius, k, pts, cen)[0].numpy(), ref)
    assert np.array_equal(_dense_ball_query(radius, k, pts, cen)[0].numpy(), ref)


def test_ball_query_chunked_search_is_the_same(monkeypatch):
    import grasping.pointnet as pointnet

    xyz, centres = _cloud(4000, 10), _cloud(500, 11)
    whole = ball_query(0.05, 24, torch.from_numpy(xyz)[None], torch.from_numpy(centres)[None])
    monkeypatch.setattr(pointnet, "_PAIR_BUDGET", 5000)  # many chunks of candidate pairs
    chunked = ball_query(0.05, 24, torch.from_numpy(xyz)[None], torch.from_numpy(centres)[None])
    assert torch.equal(whole, chunked)
    assert np.array_equal(whole[0].numpy(), _ball_reference(0.05, 24, xyz, centres))


def _with_statistics(module, *inputs):
    """Run one training-mode pass (non-trivial BatchNorm running statistics), return in eval mode."""
    with torch.no_grad():
        module.train()(*inputs)
    return module.eval()


@pytest.mark.parametrize("with_features", [False, True])
def test_set_abstraction_eval_path_matches_plain(with_features, monkeypatch):
    import grasping.pointnet as pointnet

    torch.manual_seed(3)
    xyz = torch.from_numpy(_cloud(1500, 12) + np.float32(0.6))[None].repeat(2, 1, 1)  # offset: cancellation
    feats = torch.randn(2, 1500, 8) if with_features else None
    sa = _with_statistics(SetAbstraction(128, 0.08, 16, (3 + (8 if with_features else 0), 32, 48)), xyz, feats)
    monkeypatch.setattr(pointnet, "_EVAL_ROWS", 300)  # several chunks of centres
    with torch.no_grad():
        fast = sa(xyz, feats)
        sa.fast_eval = False
        plain = sa(xyz, feats)
    assert torch.equal(fast[2], plain[2]) and torch.equal(fast[0], plain[0])
    torch.testing.assert_close(fast[1], plain[1], atol=1e-5, rtol=1e-5)


def _linear_relu_case():
    from grasping.pointnet import LinearReLU

    torch.manual_seed(4)
    linear = torch.nn.Linear(24, 40)
    x = torch.randn(5, 7, 24)
    return LinearReLU(linear), x, torch.relu(linear(x)).detach()


def test_linear_relu_matches_linear_then_relu():
    fused, x, ref = _linear_relu_case()
    with torch.no_grad():
        torch.testing.assert_close(fused(x), ref, atol=1e-5, rtol=1e-5)


def test_linear_relu_without_onednn_fused_ops_matches(without_fast_cpu_paths):
    fused, x, ref = _linear_relu_case()
    with torch.no_grad():
        torch.testing.assert_close(fused(x), ref, atol=1e-5, rtol=1e-5)


@requires_bf16
def test_linear_relu_bf16_close_to_fp32():
    fused, x, ref = _linear_relu_case()
    with torch.no_grad():
        low = fused.to(torch.bfloat16)(x.bfloat16()).float()
    assert low.shape == ref.shape and (low >= 0).all()
    torch.testing.assert_close(low, ref, atol=0.05, rtol=0.05)
