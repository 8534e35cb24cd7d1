"""CloudCrop of GraspNet-baseline: cylinder grouping around each seed and max-pooled features.

For every seed, the first ``crop_candidates`` cloud points (index order) within reach of the seed
are moved into the gripper frame of the seed's approach; a point belongs to depth d's cylinder
when y² + z² < radius² and hmin < x < d. Each depth pools the shared MLP of its first
``crop_nsample`` members (x, y, z divided by the radius), empty slots being the zero point.

:func:`pool_plain` is the straightforward grouping (used for training: BatchNorm batch statistics
are taken over those grouped rows); :func:`pool_used_slots` gives the same result with the MLP run
once per candidate slot that some depth uses (about 2.6× fewer rows for GraspNet-baseline's 4
depths × 64 points).
"""

from __future__ import annotations

import numpy as np
import torch

from grasping.pointnet import SharedMLP, ball_query, gather_points

#: Candidate rows per chunk of the shared MLP in :func:`pool_used_slots` (bounds the intermediates).
ROWS_PER_CHUNK = 16384


def crop_index(cfg, points: torch.Tensor, seed_xyz: torch.Tensor) -> torch.Tensor:
    """(B,S,K) int64 candidate indices: the ball query of radius hypot(radius, max reach)."""
    reach = float(np.hypot(cfg.crop_radius, max(max(cfg.depths), -cfg.crop_hmin)))
    return ball_query(reach, cfg.crop_candidates, points, seed_xyz)


def cylinder_members(cfg, points, seed_xyz, rot, idx, depth_values):
    """Candidates in the gripper frame, local (B,S,K,3), and membership inside (B,S,D,K) bool."""
    local = (gather_points(points, idx) - seed_xyz[:, :, None, :]) @ rot
    radial = local[..., 1] ** 2 + local[..., 2] ** 2 < cfg.crop_radius ** 2
    x = local[..., 0][:, :, None, :]
    inside = radial[:, :, None, :] & (x > cfg.crop_hmin) & (x < depth_values[None, None, :, None])
    return local, inside


def pool_plain(mlp: SharedMLP, cfg, local: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
    """(B,S,D,F): group the first ``crop_nsample`` members of each depth, MLP, max-pool."""
    k = local.shape[2]
    order = torch.arange(k, device=local.device, dtype=torch.float32)
    key = torch.where(inside, order, float(k))
    first = torch.topk(key, min(cfg.crop_nsample, k), dim=-1, largest=False).values
    found = first < k
    pick = torch.where(found, first, torch.zeros_like(first)).long()
    grouped = torch.gather(local[:, :, None].expand(-1, -1, inside.shape[2], -1, -1), 3,
                           pick[..., None].expand(-1, -1, -1, -1, 3))
    grouped = torch.where(found[..., None], grouped, torch.zeros_like(grouped)) / cfg.crop_radius
    return mlp(grouped).max(dim=3).values


def pool_used_slots(mlp: SharedMLP, cfg, local: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
    """:func:`pool_plain`'s result (eval mode, increasing depths) with one MLP row per used slot.

    The cylinders are nested, so slot s is pooled for the depths L..Q with L the first depth
    whose cylinder holds it and Q the last whose first ``crop_nsample`` members reach past it:
    one max per (seed, L, Q) over the slots' features, then per depth a max over the (L, Q) with
    L <= depth <= Q, and the zero point's feature where a depth has fewer members than slots.
    Features are >= 0 (the MLP ends with a ReLU), so 0 is a neutral start for the maxima.
    """
    b, s, d, k = inside.shape
    n = cfg.crop_nsample
    member = inside.to(torch.int16)
    count = member.cumsum(-1, dtype=torch.int16)  # members up to and including each slot
    below = (count - member) < n  # (B,S,D,K): the slot comes before the depth's n-th member
    levels, reach = member.sum(2, dtype=torch.int16), below.sum(2, dtype=torch.int16)  # D − L, Q + 1
    used = (levels + reach > d).flatten().nonzero().squeeze(1)  # flat (seed, slot) with L <= Q
    seg = ((used // k) * d + d - levels.flatten()[used]) * d + reach.flatten()[used] - 1  # (seed, L, Q)
    order = torch.argsort(seg, stable=True)
    seg = seg[order]
    rows = local.reshape(-1, 3).index_select(0, used[order]).to(mlp.dtype) / cfg.crop_radius
    width = cfg.crop_mlp[-1]
    out = torch.zeros(b * s * d * d, width, dtype=mlp.dtype, device=local.device)
    for lo in range(0, len(rows), ROWS_PER_CHUNK):
        feat = mlp.net(rows[lo:lo + ROWS_PER_CHUNK])
        out.scatter_reduce_(0, seg[lo:lo + ROWS_PER_CHUNK, None].expand(-1, width), feat, "amax")
    g = out.view(b, s, d, d, width)  # [L, Q]
    for q in range(d - 2, -1, -1):  # g[L, q] = max over Q >= q
        torch.maximum(g[:, :, :, q], g[:, :, :, q + 1], out=g[:, :, :, q])
    for l in range(1, d):  # then g[L, q] = max over L' <= L as well
        torch.maximum(g[:, :, l], g[:, :, l - 1], out=g[:, :, l])
    pooled = torch.diagonal(g, dim1=2, dim2=3).transpose(2, 3).float()  # (B,S,D,F): L <= depth <= Q
    zero = mlp(torch.zeros(1, 3, device=local.device))[0]
    short = count[..., -1] < n  # (B,S,D): the pool includes empty (zero) slots
    return torch.where(short[..., None], torch.maximum(pooled, zero), pooled)
