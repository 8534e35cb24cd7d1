"""PointNet++ building blocks in plain, vectorised PyTorch (no custom CUDA ops).

Everything works on whatever device its inputs live on. Points are channels-last tensors:
xyz (B, N, 3) float32 metres, features (B, N, C).

On the CPU the index searches run in NumPy (farthest-point sampling; a ball query on a uniform
grid of half-radius cells that only looks at the 5×5×5 cells around each centre); elsewhere they
are dense torch ops. Both give exactly the same indices. In eval mode a set abstraction splits its
first layer into a per-point and a per-centre term and runs the rest in row chunks; training uses
the plain formulation (BatchNorm batch statistics are taken over the grouped rows).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from transcg.cpu import fused_ops_run

#: Centroids handled per chunk in the dense ball query (bounds memory at chunk·N floats).
_QUERY_CHUNK = 512
#: Cloud prefix scanned first by the dense ball query (rows it fills need no full scan).
_PREFIX = 4096
#: Centre × candidate pairs per chunk of the grid ball query (bounds memory).
_PAIR_BUDGET = 4_000_000
#: Grouped rows per chunk of the eval-mode set abstraction (bounds the intermediates).
_EVAL_ROWS = 16384


def farthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """Iterative farthest-point sampling starting from point 0.

    Args:
        xyz: (B, N, 3) points.
        npoint: number of points to pick (<= N).

    Returns:
        (B, npoint) int64 indices into N on xyz's device; the loop runs over the picks, each pick
        is vectorised over the points (NumPy on the CPU, torch elsewhere; same squared distances in
        the same order, so the same picks).
    """
    b, n, _ = xyz.shape
    if not 0 < npoint <= n:
        raise ValueError(f"npoint must be in [1, {n}], got {npoint}")
    if xyz.device.type == "cpu":
        pts = xyz.detach().numpy()
        return torch.from_numpy(np.stack([_fps_numpy(p, npoint) for p in pts]))
    return _fps_torch(xyz.detach(), npoint)


def _fps_numpy(xyz: np.ndarray, npoint: int) -> np.ndarray:
    coords = np.ascontiguousarray(xyz.T)  # (3, N)
    n = coords.shape[1]
    picks = np.zeros(npoint, dtype=np.int64)
    nearest = np.full(n, np.inf, dtype=coords.dtype)
    diff, d = np.empty_like(coords), np.empty(n, dtype=coords.dtype)
    current = 0
    for i in range(npoint):
        picks[i] = current
        np.subtract(coords, coords[:, current:current + 1], out=diff)
        np.multiply(diff, diff, out=diff)
        np.add(diff[0], diff[1], out=d)
        np.add(d, diff[2], out=d)
        np.minimum(nearest, d, out=nearest)
        current = int(nearest.argmax())
    return picks


def _fps_torch(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    b, n, _ = xyz.shape
    coords = xyz.transpose(1, 2).contiguous()  # (B, 3, N)
    picks = torch.zeros(b, npoint, dtype=torch.long, device=xyz.device)
    nearest = torch.full((b, n), float("inf"), device=xyz.device, dtype=xyz.dtype)
    batch = torch.arange(b, device=xyz.device)
    current = torch.zeros(b, dtype=torch.long, device=xyz.device)
    for i in range(npoint):
        picks[:, i] = current
        centre = coords[batch, :, current]  # (B, 3)
        d = (coords[:, 0] - centre[:, 0:1]).square_()
        d.add_((coords[:, 1] - centre[:, 1:2]).square_()).add_((coords[:, 2] - centre[:, 2:3]).square_())
        torch.minimum(nearest, d, out=nearest)
        current = nearest.argmax(dim=1)
    return picks


def gather_points(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Gather rows: points (B, N, C), index (B, ...) int64 -> (B, ..., C) (row copies)."""
    b, n, c = points.shape
    flat = index.reshape(b, -1)
    if b > 1:
        flat = flat + torch.arange(b, device=index.device)[:, None] * n
    return points.reshape(b * n, c).index_select(0, flat.reshape(-1)).reshape(*index.shape, c)


def ball_query(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> torch.Tensor:
    """The first ``nsample`` points (in index order) within ``radius`` of each centre.

    A point is inside when the float32 Euclidean distance sqrt((dx²+dy²)+dz²) < radius. Slots
    beyond the number found repeat the first point found; a centre with no point in the ball gets
    its nearest point (PointNet++ semantics for centres taken from the cloud).

    Args:
        radius: ball radius (m). nsample: neighbours per centre.
        xyz: (B, N, 3) cloud. new_xyz: (B, S, 3) centres.

    Returns:
        (B, S, nsample) int64 indices into N, on xyz's device.
    """
    xyz, new_xyz = xyz.detach(), new_xyz.detach()
    if xyz.device.type == "cpu":
        pts, centres = xyz.numpy(), new_xyz.numpy()
        return torch.from_numpy(np.stack([_grid_ball_query(radius, nsample, p, c) for p, c in zip(pts, centres)]))
    return _dense_ball_query(radius, nsample, xyz, new_xyz)


def _grid_ball_query(radius: float, k: int, xyz: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """ball_query for one cloud on a uniform grid of cells of half the radius (a little more):
    the candidates of a centre are the points of its 5×5×5 cells, 25 runs of cell-sorted points."""
    cell = radius * 1.001 / 2  # a point within the radius is at most two cells away
    lo = xyz.min(0).astype(np.float64) - cell
    ijk = np.floor((xyz - lo) / cell).astype(np.int64)
    dims = ijk.max(0) + 2
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.argsort(key, kind="stable")
    sorted_key, sorted_xyz = key[order], np.ascontiguousarray(xyz[order].T)
    cc = np.clip(np.floor((centres - lo) / cell).astype(np.int64), 0, dims - 1)
    off = np.arange(-2, 3)
    rows = ((cc[:, 0, None, None] + off[:, None]) * dims[1] + cc[:, 1, None, None] + off).reshape(len(centres), -1)
    column = rows * dims[2] + cc[:, 2, None]  # key of the centre's z cell in each of the 25 columns
    starts = np.searchsorted(sorted_key, column - 2)
    counts = np.searchsorted(sorted_key, column + 2, side="right") - starts
    per = counts.sum(1)
    chunk = (np.cumsum(per) - per) // _PAIR_BUDGET
    edges = [0, *(np.flatnonzero(np.diff(chunk)) + 1), len(centres)]
    out = np.concatenate([_first_in_grid_ball(radius, k, starts[s:e], counts[s:e], sorted_xyz, order, centres[s:e])
                          for s, e in zip(edges[:-1], edges[1:])])
    for s in range(0, len(centres), 256):  # centres with an empty ball get their nearest point
        missing = s + np.flatnonzero(out[s:s + 256, 0] < 0)
        if len(missing):
            out[missing, 0] = ((centres[missing, None, :] - xyz[None]) ** 2).sum(-1).argmin(1)
    return np.where(out >= 0, out, out[:, :1])


def _first_in_grid_ball(radius, k, starts, counts, sorted_xyz, order, centres) -> np.ndarray:
    """(S, k) int64: each centre's index-ordered first in-ball points among its candidate runs, -1 after."""
    flat = counts.ravel()
    per = counts.sum(1)
    pos = np.repeat(starts.ravel() - (np.cumsum(flat) - flat), flat)
    pos += np.arange(len(pos))  # positions in the cell-sorted cloud, grouped by centre
    d2 = np.zeros(len(pos), dtype=sorted_xyz.dtype)
    for axis in range(3):
        d = sorted_xyz[axis].take(pos)
        d -= np.repeat(centres[:, axis], per)
        d *= d
        d2 += d
    hit = np.flatnonzero(np.sqrt(d2, out=d2) < radius)
    pair = np.repeat(np.arange(len(centres), dtype=np.int64) << 32, per).take(hit)
    pair |= order.take(pos.take(hit))
    pair.sort()  # by centre, then by point index
    first = np.searchsorted(pair, np.arange(len(centres) + 1, dtype=np.int64) << 32)
    slot = np.arange(k)
    if len(pair) == 0:
        return np.full((len(centres), k), -1, dtype=np.int64)
    picked = pair.take(np.minimum(first[:-1, None] + slot, len(pair) - 1)) & 0xFFFFFFFF
    return np.where(slot < np.diff(first)[:, None], picked, -1)


def _dense_ball_query(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> torch.Tensor:
    """ball_query with distance matrices (for accelerators); same result as the grid search."""
    n = xyz.shape[1]
    k = min(nsample, n)
    chunks = [_first_in_ball(radius, k, xyz, new_xyz[:, s:s + _QUERY_CHUNK])
              for s in range(0, new_xyz.shape[1], _QUERY_CHUNK)]
    idx = torch.cat(chunks, dim=1)
    if k < nsample:
        idx = torch.cat([idx, idx[..., :1].expand(-1, -1, nsample - k)], dim=-1)
    return idx


def _first_in_ball(radius: float, k: int, xyz: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """Exact first-k search: scans a prefix of the cloud, then only the rest for rows not yet full."""
    n = xyz.shape[1]
    prefix = min(n, max(_PREFIX, 4 * k))
    first = _first_k(radius, k, xyz[:, :prefix], centres, n)
    unfilled = first[..., -1] >= n
    if prefix < n and bool(unfilled.any()):
        first = first.clone()
        for b in range(xyz.shape[0]):
            rows = unfilled[b].nonzero(as_tuple=True)[0]
            if len(rows) == 0:
                continue
            rest = _first_k(radius, k, xyz[b:b + 1, prefix:], centres[b:b + 1, rows], n - prefix)[0]
            rest = torch.where(rest < n - prefix, rest + prefix, torch.full_like(rest, float(n)))
            merged = torch.cat([first[b, rows], rest], dim=-1)
            first[b, rows] = torch.topk(merged, first.shape[-1], dim=-1, largest=False, sorted=True).values
    missing = first[..., :1] >= n
    if bool(missing.any()):
        nearest = torch.cdist(centres, xyz).argmin(dim=-1, keepdim=True).to(first.dtype)
        head = torch.where(missing, nearest, first[..., :1])
    else:
        head = first[..., :1]
    return torch.where(first < n, first, head).long()


def _first_k(radius: float, k: int, xyz: torch.Tensor, centres: torch.Tensor, sentinel: int) -> torch.Tensor:
    """Index-ordered first k in-ball points among ``xyz`` (B, M, 3); ``sentinel`` marks empty slots."""
    m = xyz.shape[1]
    order = torch.arange(m, device=xyz.device, dtype=torch.float32)
    diff = centres[:, :, None, :] - xyz[:, None, :, :]
    dist = (diff[..., 0].square() + diff[..., 1].square() + diff[..., 2].square()).sqrt_()
    key = torch.where(dist < radius, order, float(sentinel))
    return torch.topk(key, min(k, m), dim=-1, largest=False, sorted=True).values


def three_nn(unknown: torch.Tensor, known: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Three nearest known points of every unknown point.

    Args:
        unknown: (B, n, 3). known: (B, m, 3) with m >= 3.

    Returns:
        (distances (B, n, 3) Euclidean, ascending; indices (B, n, 3) int64 into m).
    """
    d = torch.cdist(unknown, known)
    dist, idx = torch.topk(d, 3, dim=-1, largest=False, sorted=True)
    return dist, idx


def three_interpolate(features: torch.Tensor, idx: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """Inverse-distance weighted interpolation: features (B, m, C), idx/dist (B, n, 3) -> (B, n, C)."""
    weight = 1.0 / (dist + 1e-8)
    weight = weight / weight.sum(dim=-1, keepdim=True)
    return (gather_points(features, idx) * weight[..., None]).sum(dim=-2)


class SharedMLP(nn.Module):
    """Per-point Linear + BatchNorm + ReLU layers on channels-last tensors (..., C).

    If the layers are converted to a lower precision (e.g. ``.to(torch.bfloat16)`` for fast CPU
    inference), inputs are cast to it and the output comes back as float32.
    """

    def __init__(self, channels: tuple[int, ...] | list[int]):
        super().__init__()
        layers = []
        for c_in, c_out in zip(channels[:-1], channels[1:]):
            layers += [nn.Linear(c_in, c_out, bias=False), _RowBatchNorm(c_out), nn.ReLU(inplace=True)]
        self.net = nn.Sequential(*layers)

    @property
    def dtype(self) -> torch.dtype:
        return self.net[0].weight.dtype

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.dtype == x.dtype:
            return self.net(x)
        return self.net(x.to(self.dtype)).float()

    def first_layer_terms(self, xyz: torch.Tensor, features: torch.Tensor | None, scale: float):
        """The first Linear on [xyz·scale, features] split as a per-point term (..., N, C1) and a
        per-centre map: Linear([(p − c)·scale, f]) = term(p, f) − centre_term(c). float32."""
        first = self.net[0]
        w = first.weight.float()
        bias = first.bias.float() if first.bias is not None else torch.zeros(w.shape[0], device=w.device)
        w_xyz = w[:, :3] * scale
        point = xyz @ w_xyz.T
        if features is not None:
            point = point + features @ w[:, 3:].T
        return point, lambda centres: centres @ w_xyz.T - bias

    def rest(self, h: torch.Tensor) -> torch.Tensor:
        """Every layer after the first Linear, on its float32 output h; returns the MLP's dtype."""
        h = h.to(self.dtype)
        if isinstance(self.net[0], LinearReLU):
            return self.net[3:](h.relu_())
        return self.net[1:](h)


class LinearReLU(nn.Module):
    """Inference-only Linear + ReLU: one oneDNN call with a fused ReLU on the CPU (fewer passes
    over memory and one parallel region instead of three), plain ops elsewhere."""

    def __init__(self, linear: nn.Linear):
        super().__init__()
        self.weight = nn.Parameter(linear.weight.detach().clone(), requires_grad=False)
        bias = linear.bias if linear.bias is not None else torch.zeros(linear.out_features)
        self.bias = nn.Parameter(bias.detach().clone().to(self.weight), requires_grad=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.device.type == "cpu" and fused_ops_run(x.dtype):
            shape = x.shape
            out = torch.ops.mkldnn._linear_pointwise(x.reshape(-1, shape[-1]), self.weight, self.bias, "relu", [], "")
            return out.reshape(*shape[:-1], out.shape[-1])
        return torch.relu_(nn.functional.linear(x, self.weight, self.bias))


class _RowBatchNorm(nn.BatchNorm1d):
    """BatchNorm1d over every leading index of a channels-last tensor."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return super().forward(x.reshape(-1, shape[-1])).reshape(shape)


class SetAbstraction(nn.Module):
    """PointNet++ set abstraction: FPS centres, ball-query grouping, shared MLP, max-pool.

    Relative coordinates are divided by the radius (GraspNet-baseline's ``normalize_xyz``) and
    concatenated before the features. ``fast_eval`` (default on) selects the chunked eval path.
    """

    def __init__(self, npoint: int, radius: float, nsample: int, mlp: tuple[int, ...]):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.mlp = SharedMLP(mlp)
        self.fast_eval = True

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None):
        """xyz (B, N, 3), features (B, N, C) or None -> (new_xyz (B,S,3), new_features (B,S,C'), fps idx (B,S))."""
        fps = farthest_point_sample(xyz, self.npoint)
        new_xyz = gather_points(xyz, fps)
        idx = ball_query(self.radius, self.nsample, xyz, new_xyz)
        if self.fast_eval and not self.training:
            return new_xyz, self._pooled_eval(xyz, features, new_xyz, idx), fps
        grouped = (gather_points(xyz, idx) - new_xyz[:, :, None, :]) / self.radius
        if features is not None:
            grouped = torch.cat([grouped, gather_points(features, idx)], dim=-1)
        return new_xyz, self.mlp(grouped).max(dim=2).values, fps

    def _pooled_eval(self, xyz, features, new_xyz, idx) -> torch.Tensor:
        """Same maths as the plain path: first layer as point term − centre term, then the rest of
        the MLP and the max-pool in chunks of centres."""
        point, centre_term = self.mlp.first_layer_terms(xyz, features, 1.0 / self.radius)
        step = max(1, _EVAL_ROWS // self.nsample)
        pooled = []
        for s in range(0, new_xyz.shape[1], step):
            h = gather_points(point, idx[:, s:s + step]).sub_(centre_term(new_xyz[:, s:s + step])[:, :, None, :])
            pooled.append(self.mlp.rest(h).amax(dim=2))
        return torch.cat(pooled, dim=1).float()


class FeaturePropagation(nn.Module):
    """PointNet++ feature propagation: three-NN interpolation, skip concatenation, shared MLP."""

    def __init__(self, mlp: tuple[int, ...]):
        super().__init__()
        self.mlp = SharedMLP(mlp)

    def forward(self, xyz: torch.Tensor, known_xyz: torch.Tensor, skip: torch.Tensor | None,
                known_features: torch.Tensor) -> torch.Tensor:
        """xyz (B,n,3) targets, known_xyz (B,m,3), skip (B,n,C1) or None, known_features (B,m,C2) -> (B,n,C')."""
        dist, idx = three_nn(xyz, known_xyz)
        up = three_interpolate(known_features, idx, dist)
        if skip is not None:
            up = torch.cat([up, skip], dim=-1)
        return self.mlp(up)
