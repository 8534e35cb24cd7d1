"""Clearance of the gripper body and the wrist behind a grasp: the parts a finger check misses.

GraspNet's model-free check (``grasping.grasp_collision``) models two thin fingers, a palm and a narrow
corridor. The Robotiq 2F-85 on a UR5e is bulkier: the linkage knuckles sit between and beside the
fingers from 38 mm behind the open pad tips, and swing to 25–27 mm behind them as the fingers
close (an object standing taller than that between the fingers stops them short of it), the
gripper base (about 84 × 74 mm) from 59 mm, and the UR wrist links from 150 mm. On a tall bottle or flute grasped low or at a tilt, those are what
hit the object. :data:`TWO_F85_BODY` lists them as boxes in the TCP frame (x = approach, y =
closing; measured on the airo-models URDFs with the gripper open, TCP = the open pad tips' centre,
``sim.physics.robot_config``); a grasp keeps clear when no scene point lies in any box and no box
corner is below the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from transcg.geometry import check_shape, frame_coordinates


@dataclass(frozen=True)
class BodyBox:
    """An axis-aligned box in the TCP frame (metres): x in ``x_range``, |y| < y_half, |z| < z_half."""

    x_range: tuple
    y_half: float
    z_half: float


#: Knuckles and outer fingers (their sweep from open to closed), then the gripper base with the UR
#: wrist behind it.
TWO_F85_BODY = (BodyBox((-0.104, -0.025), 0.075, 0.02), BodyBox((-0.31, -0.059), 0.05, 0.055))


def _corners(box: BodyBox) -> np.ndarray:
    xs, ys, zs = box.x_range, (-box.y_half, box.y_half), (-box.z_half, box.z_half)
    return np.array([[x, y, z] for x in xs for y in ys for z in zs])  # (8, 3)


def body_hits(points_world: np.ndarray, T_world_tcp: np.ndarray, boxes=TWO_F85_BODY,
              table_z_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Scene points inside the gripper body and whether the body dips below the table.

    Args:
        points_world: (P, 3) scene cloud in the world frame, metres (the table left out).
        T_world_tcp: (N, 4, 4) TCP poses of the grasps (the arm's goal poses).
        boxes: the body, boxes in the TCP frame.
        table_z_m: world height of the table top.
    Returns:
        ``(counts (N,) int64, below (N,) bool)``.
    """
    pts = np.asarray(points_world, dtype=np.float64)
    check_shape(pts, (None, 3), "points_world")
    T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
    R, t = T[:, :3, :3], T[:, :3, 3]
    x, y, z = frame_coordinates(pts[None] - t[:, None], R)  # (N, P) each: (p - t) R
    counts = np.zeros(len(T), dtype=np.int64)
    below = np.zeros(len(T), dtype=bool)
    for box in boxes:
        inside = (x > box.x_range[0]) & (x < box.x_range[1]) & (np.abs(y) < box.y_half) & (np.abs(z) < box.z_half)
        counts += inside.sum(axis=1)
        corner_z = np.einsum("ij,nj->ni", _corners(box), R[:, 2, :]) + t[:, 2:3]
        below |= corner_z.min(axis=1) < table_z_m
    return counts, below
