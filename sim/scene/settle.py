"""Dropping objects on the table and letting them settle with MuJoCo; resting-state checks.

The MuJoCo bodies come from :mod:`sim.physics.mujoco_objects` (``add_object``/``add_table``,
the project's contact settings), so scenes settle with the same physics the robot world uses.
Simulation is single-threaded and deterministic: the same inputs give the same poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.physics.mujoco_objects import add_object, add_table, apply_contact_settings, pos_quat_to_pose


@dataclass(frozen=True)
class SettleConfig:
    """When settling stops: all objects slower than the tolerances for ``quiet_time_s``.

    Attributes:
        max_time_s: simulated time limit, seconds.
        min_time_s: simulate at least this long.
        lin_vel_tol_mps: linear speed below which an object counts as at rest, m/s.
        ang_vel_tol_rps: angular speed tolerance, rad/s.
        quiet_time_s: how long every object must stay at rest, seconds.
    """

    max_time_s: float = 4.0
    min_time_s: float = 0.5
    lin_vel_tol_mps: float = 2e-3
    ang_vel_tol_rps: float = 2e-2
    quiet_time_s: float = 0.2

    def __post_init__(self) -> None:
        if not 0 < self.min_time_s <= self.max_time_s or self.quiet_time_s <= 0:
            raise ValueError("need 0 < min_time_s <= max_time_s and quiet_time_s > 0")
        if self.lin_vel_tol_mps <= 0 or self.ang_vel_tol_rps <= 0:
            raise ValueError("velocity tolerances must be > 0")


@dataclass(frozen=True)
class SettleResult:
    """Final poses (list of 4×4 ``T_world_obj``), whether all came to rest, and the speeds.

    ``restless``: indices (into the specs) of the objects that had not been at rest for
    ``quiet_time_s`` when the time ran out (empty when ``settled``).
    """

    poses: list
    settled: bool
    time_s: float
    max_lin_vel_mps: float
    max_ang_vel_rps: float
    restless: tuple = ()


@dataclass(frozen=True)
class RestReport:
    """Resting-state checks of a set of poses (metres).

    Attributes:
        max_penetration_m: deepest contact penetration (0 if none).
        penetrating_pairs: (name_a, name_b, depth_m) of contacts deeper than the tolerance.
        lowest_z_m: per object, the lowest collision-model point above the table top.
        supported: per object, True when it touches the table or another object.
    """

    max_penetration_m: float
    penetrating_pairs: list
    lowest_z_m: list
    supported: list


def _friction(spec) -> float:
    material = getattr(spec, "material", None)
    return float(getattr(spec, "friction", None) or material.friction)


def build_world(specs, poses, table_size_xy, free: bool = True, margin_m: float = 0.0):
    """Compile a MuJoCo model of the table and the objects at ``poses``; returns (model, data).

    Bodies are named ``obj{i}`` in the order of ``specs``.
    """
    import mujoco

    spec = mujoco.MjSpec()
    apply_contact_settings(spec)
    add_table(spec, size_xy=table_size_xy, height=0.0)
    for i, (obj, T) in enumerate(zip(specs, poses)):
        add_object(spec, f"obj{i}", obj.collision_parts(), obj.mass_kg, obj.inertia,
                   obj.center_of_mass, T, _friction(obj), free=free)
    if margin_m > 0:
        for geom in spec.geoms:
            geom.margin = margin_m
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _body_ids(model, n: int) -> list[int]:
    import mujoco

    return [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"obj{i}") for i in range(n)]


def settle(specs, poses, table_size_xy, config: SettleConfig | None = None) -> SettleResult:
    """Drop the objects from ``poses`` and simulate until they rest (or ``max_time_s``)."""
    import mujoco

    config = config or SettleConfig()
    model, data = build_world(specs, poses, table_size_xy)
    ids = _body_ids(model, len(specs))
    dt = model.opt.timestep
    # each object's time at rest; all of them >= quiet_time_s is the same as all at rest together
    # for that long, and tells which objects keep moving when the time runs out
    quiet, lin, ang = np.zeros(len(ids)), np.inf, np.inf
    chunk = max(1, int(round(0.02 / dt)))
    while data.time < config.max_time_s:
        mujoco.mj_step(model, data, nstep=chunk)
        vel = data.cvel[ids]  # [angular(3), linear(3)] at the body's frame origin
        ang_each, lin_each = np.linalg.norm(vel[:, :3], axis=1), np.linalg.norm(vel[:, 3:], axis=1)
        ang, lin = float(np.max(ang_each)), float(np.max(lin_each))
        at_rest = (lin_each < config.lin_vel_tol_mps) & (ang_each < config.ang_vel_tol_rps)
        quiet = np.where(at_rest, quiet + chunk * dt, 0.0)
        if data.time >= config.min_time_s and quiet.min() >= config.quiet_time_s:
            break
    out = [pos_quat_to_pose(data.xpos[b].copy(), data.xquat[b].copy()) for b in ids]
    restless = tuple(int(i) for i in np.flatnonzero(quiet < config.quiet_time_s))
    return SettleResult(out, not restless, float(data.time), lin, ang, restless)


def rest_report(specs, poses, table_size_xy, tol_m: float = 0.002) -> RestReport:
    """Check penetration and support of objects at ``poses`` (static, no simulation).

    Contacts are found by MuJoCo with a margin of ``tol_m`` (so near-touching pairs report their
    gap); an object is supported when its lowest collision point is within ``tol_m`` of the
    table top or it has a contact (gap < ``tol_m``) with another object.
    """
    import mujoco

    model, data = build_world(specs, poses, table_size_xy, free=True, margin_m=tol_m)  # free: static bodies never collide
    ids = _body_ids(model, len(specs))
    body_to_obj = {b: i for i, b in enumerate(ids)}
    touching = [False] * len(specs)
    pairs, deepest = {}, 0.0
    for c in data.contact[: data.ncon]:
        bodies = [int(model.geom_bodyid[g]) for g in (c.geom1, c.geom2)]
        deepest = max(deepest, -float(c.dist))
        if -c.dist > tol_m:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies]
            key = tuple(sorted(names))
            pairs[key] = max(pairs.get(key, 0.0), -float(c.dist))
        if c.dist < tol_m and all(b in body_to_obj for b in bodies):
            for b in bodies:
                touching[body_to_obj[b]] = True
    lowest = [float(min((np.asarray(p.vertices) @ T[:3, :3].T + T[:3, 3])[:, 2].min()
                        for p in obj.collision_parts())) for obj, T in zip(specs, poses)]
    supported = [touching[i] or abs(lowest[i]) <= tol_m for i in range(len(specs))]
    pair_list = [(a, b, d) for (a, b), d in sorted(pairs.items())]
    return RestReport(max(deepest, 0.0), pair_list, lowest, supported)
