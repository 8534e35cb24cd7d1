"""GraspGroup: a set of parallel-jaw grasps in the graspnetAPI row layout.

Each grasp is one row of 17 float64 values
``[score, width, height, depth, R (3×3 row-major), t (3), object_id]`` in the frame the cloud was
given in (usually the OpenCV camera frame), GraspNet convention: the gripper frame's x axis is the
approach direction, y the closing direction, z = x × y. ``t`` is the grasp point, ``width`` the jaw
opening (m), ``height`` the finger height (m) and ``depth`` how far the finger tips reach beyond
``t`` along the approach (m). ``object_id`` is -1 when unknown.

``save_npy`` writes the bare (N, 17) float64 array, exactly what graspnetAPI's
``GraspGroup().from_npy(path)`` reads. Only this module knows the row layout: everything else
takes a :class:`Grasp` (one grasp, typed) or a :class:`GraspGroup` and uses their accessors.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grasping.robot_model import GRASP_HEIGHT_M
from transcg.geometry import make_pose, rotation_angles  # rotation_angles: re-exported, used by the NMS
from transcg.io import atomic_save_npy

ROW_SIZE = 17
SCORE, WIDTH, HEIGHT, DEPTH = 0, 1, 2, 3
ROT = slice(4, 13)
TRANS = slice(13, 16)
OBJECT_ID = 16


class GraspGroupError(ValueError):
    """A grasp array or file does not have the (N, 17) layout."""


def approach_offset(d_m: float) -> np.ndarray:
    """4×4 translation by ``d_m`` metres along a grasp's approach (gripper x) axis: right-multiplied
    onto a grasp or TCP pose it moves the gripper forward (d > 0) or back (d < 0)."""
    return make_pose(np.eye(3), (d_m, 0.0, 0.0))


@dataclass(frozen=True, eq=False)
class Grasp:
    """One parallel-jaw grasp in some frame (GraspNet convention; see the module docstring).

    Attributes:
        pose: (4, 4) float64 ``T_frame_grasp``: x = approach, y = closing, origin at the
            fingertip centre of a zero-depth grasp, metres.
        width_m: jaw opening, metres (>= 0).
        depth_m: how far the fingertips go past ``pose``'s origin along the approach, metres.
        height_m: finger height, metres.
        score: planner score (higher is better).
        object_id: the object aimed at, -1 when unknown.

    Raises GraspGroupError on a pose that is not a finite proper rigid transform, a negative or
    non-finite width, or a non-finite depth.
    """

    pose: np.ndarray
    width_m: float
    depth_m: float
    height_m: float = GRASP_HEIGHT_M
    score: float = 1.0
    object_id: int = -1

    def __post_init__(self) -> None:
        pose = np.array(self.pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise GraspGroupError(f"grasp pose must be a finite 4×4 transform, got shape {pose.shape}")
        R = pose[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) <= 0 \
                or not np.allclose(pose[3], [0, 0, 0, 1]):
            raise GraspGroupError("grasp pose rotation is not a proper rotation (or its last row is not 0 0 0 1)")
        values = [float(v) for v in (self.width_m, self.depth_m, self.height_m, self.score)]
        if not np.all(np.isfinite(values)) or values[0] < 0:
            raise GraspGroupError(f"grasp width must be finite and >= 0 and depth, height, score finite; "
                                  f"got width {self.width_m}, depth {self.depth_m}, height {self.height_m}, "
                                  f"score {self.score}")
        pose.setflags(write=False)
        object.__setattr__(self, "pose", pose)
        for name, value in zip(("width_m", "depth_m", "height_m", "score"), values):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "object_id", int(self.object_id))

    @classmethod
    def from_row(cls, row) -> "Grasp":
        """The grasp of one (17,) GraspGroup row (or a (1, 17) array)."""
        row = np.asarray(row, dtype=np.float64)
        if row.shape == (1, ROW_SIZE):
            row = row[0]
        if row.shape != (ROW_SIZE,):
            raise GraspGroupError(f"a grasp row has {ROW_SIZE} floats [score, width, height, depth, R(9), t(3), "
                                  f"object_id], got shape {row.shape}")
        pose = np.eye(4)
        pose[:3, :3] = row[ROT].reshape(3, 3)
        pose[:3, 3] = row[TRANS]
        return cls(pose, row[WIDTH], row[DEPTH], row[HEIGHT], row[SCORE], int(row[OBJECT_ID]))

    def row(self) -> np.ndarray:
        """The (17,) float64 GraspGroup row of this grasp."""
        return np.concatenate([[self.score, self.width_m, self.height_m, self.depth_m],
                               self.pose[:3, :3].reshape(-1), self.pose[:3, 3], [self.object_id]])

    @property
    def approach(self) -> np.ndarray:
        """(3,) unit approach direction (the gripper's x axis) in the grasp's frame."""
        return self.pose[:3, 0].copy()

    @property
    def closing(self) -> np.ndarray:
        """(3,) unit closing direction (the gripper's y axis) in the grasp's frame."""
        return self.pose[:3, 1].copy()

    def tcp_pose(self) -> np.ndarray:
        """(4, 4) pose of the tool-centre point the arm is sent to: ``pose · Trans(depth, 0, 0)``."""
        return self.pose @ approach_offset(self.depth_m)

    def transformed(self, T_new_frame) -> "Grasp":
        """The same grasp expressed in another frame, given ``T_new_frame`` (4, 4)."""
        T = np.asarray(T_new_frame, dtype=np.float64)
        if T.shape != (4, 4):
            raise GraspGroupError(f"T_new_frame must be 4×4, got {T.shape}")
        return Grasp(T @ self.pose, self.width_m, self.depth_m, self.height_m, self.score, self.object_id)

    def flipped(self) -> "Grasp":
        """The gripper's symmetric twin: turned by π about the approach axis (same contacts)."""
        return Grasp(self.pose @ np.diag([1.0, -1.0, -1.0, 1.0]), self.width_m, self.depth_m, self.height_m,
                     self.score, self.object_id)

    def __repr__(self) -> str:
        t = np.round(self.pose[:3, 3], 4).tolist()
        return f"Grasp(t={t}, width_m={self.width_m:.4f}, depth_m={self.depth_m:.3f}, score={self.score:.3f})"


class GraspGroup:
    """An immutable-by-convention (N, 17) array of grasps; every method returns a new group."""

    def __init__(self, array: np.ndarray | None = None):
        if array is None:
            array = np.zeros((0, ROW_SIZE))
        array = np.asarray(array, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] != ROW_SIZE:
            raise GraspGroupError(f"grasp array must have shape (N, {ROW_SIZE}), got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise GraspGroupError("grasp array contains NaN or inf")
        self.array = array

    @classmethod
    def from_components(cls, scores, widths, heights, depths, rotations, translations, object_ids=None):
        """Build a group from (N,) scores/widths/heights/depths, (N,3,3) rotations, (N,3) translations."""
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        n = len(scores)
        rotations = np.asarray(rotations, dtype=np.float64)
        translations = np.asarray(translations, dtype=np.float64)
        if rotations.shape != (n, 3, 3) or translations.shape != (n, 3):
            raise GraspGroupError(
                f"expected rotations ({n},3,3) and translations ({n},3), got {rotations.shape}, {translations.shape}"
            )
        ids = -1.0 if object_ids is None else object_ids
        cols = [np.broadcast_to(np.asarray(c, dtype=np.float64), (n,)) for c in (scores, widths, heights, depths)]
        array = np.concatenate(
            [np.stack(cols, axis=1), rotations.reshape(n, 9), translations,
             np.broadcast_to(np.asarray(ids, dtype=np.float64), (n,))[:, None]],
            axis=1,
        )
        return cls(array)

    # ---- columns -------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.array.shape[0]

    def __getitem__(self, index) -> "GraspGroup":
        if isinstance(index, (int, np.integer)):
            index = [index]
        return GraspGroup(self.array[index])

    def __repr__(self) -> str:
        return f"GraspGroup({len(self)} grasps)"

    def grasp(self, index: int) -> Grasp:
        """The grasp of row ``index`` as a :class:`Grasp`."""
        return Grasp.from_row(self.array[index])

    def __iter__(self):
        return (Grasp.from_row(row) for row in self.array)

    @classmethod
    def from_grasps(cls, grasps) -> "GraspGroup":
        """A group of an iterable of :class:`Grasp` values (in one frame)."""
        rows = [g.row() for g in grasps]
        return cls(np.stack(rows) if rows else None)

    scores = property(lambda self: self.array[:, SCORE].copy(), doc="(N,) scores")
    widths = property(lambda self: self.array[:, WIDTH].copy(), doc="(N,) jaw widths, m")
    heights = property(lambda self: self.array[:, HEIGHT].copy(), doc="(N,) finger heights, m")
    depths = property(lambda self: self.array[:, DEPTH].copy(), doc="(N,) depths, m")
    rotations = property(lambda self: self.array[:, ROT].reshape(-1, 3, 3).copy(), doc="(N,3,3) R_frame_gripper")
    translations = property(lambda self: self.array[:, TRANS].copy(), doc="(N,3) grasp points, m")
    object_ids = property(lambda self: self.array[:, OBJECT_ID].astype(np.int64), doc="(N,) int object ids")

    def poses(self) -> np.ndarray:
        """(N, 4, 4) float64 poses ``T_frame_gripper``."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, :3, :3] = self.rotations
        T[:, :3, 3] = self.translations
        return T

    def with_column(self, column: int, values) -> "GraspGroup":
        """A copy with one column (e.g. ``SCORE``) replaced by ``values`` (scalar or (N,))."""
        array = self.array.copy()
        array[:, column] = values
        return GraspGroup(array)

    # ---- files ---------------------------------------------------------------------------
    def save_npy(self, path: str | os.PathLike) -> None:
        """Atomically write the (N, 17) float64 array as ``.npy`` (graspnetAPI-readable)."""
        atomic_save_npy(path, self.array)

    @classmethod
    def load_npy(cls, path: str | os.PathLike) -> "GraspGroup":
        """Read a ``.npy`` written by ``save_npy`` or graspnetAPI's ``GraspGroup.save_npy``."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"grasp file {path} does not exist")
        return cls(np.load(path, allow_pickle=False))

    # ---- operations ----------------------------------------------------------------------
    def sort_by_score(self, descending: bool = True) -> "GraspGroup":
        """Grasps sorted by score (stable), best first unless ``descending=False``."""
        order = np.argsort(-self.array[:, SCORE] if descending else self.array[:, SCORE], kind="stable")
        return GraspGroup(self.array[order])

    def top_k(self, k: int) -> "GraspGroup":
        """The ``k`` best-scored grasps (fewer if the group is smaller)."""
        if k < 0:
            raise ValueError(f"k must be >= 0, got {k}")
        return self.sort_by_score()[:k]

    def transform(self, T_new_old: np.ndarray) -> "GraspGroup":
        """Grasps expressed in a new frame: R' = R_T·R, t' = R_T·t + t_T."""
        T = np.asarray(T_new_old, dtype=np.float64)
        if T.shape != (4, 4):
            raise GraspGroupError(f"T_new_old must be 4×4, got {T.shape}")
        array = self.array.copy()
        array[:, ROT] = np.einsum("ij,njk->nik", T[:3, :3], self.rotations).reshape(-1, 9)
        array[:, TRANS] = self.translations @ T[:3, :3].T + T[:3, 3]
        return GraspGroup(array)

    def clip_widths(self, lo: float = 0.0, hi: float = 0.1) -> "GraspGroup":
        """A copy with widths clipped to [lo, hi] metres (the AP protocol does this per view)."""
        return self.with_column(WIDTH, np.clip(self.array[:, WIDTH], lo, hi))

    def nms(self, translation_thresh: float = 0.03, rotation_thresh: float = np.deg2rad(30.0)) -> "GraspGroup":
        """Greedy grasp NMS: keep the best grasp, drop every grasp within both thresholds of a kept one.

        Two grasps are near when their translations are closer than ``translation_thresh`` (m)
        and their rotations differ by less than ``rotation_thresh`` (rad). Output best first.
        """
        ordered = self.sort_by_score()
        t, R = ordered.translations, ordered.rotations
        alive = np.ones(len(ordered), dtype=bool)
        keep = []
        for i in range(len(ordered)):
            if not alive[i]:
                continue
            keep.append(i)
            rest = np.nonzero(alive[i + 1:])[0] + i + 1
            if len(rest) == 0:
                break
            near = np.linalg.norm(t[rest] - t[i], axis=1) < translation_thresh
            near[near] = rotation_angles(R[rest[near]], R[i]) < rotation_thresh
            alive[rest[near]] = False
        return ordered[np.array(keep, dtype=np.int64)]

    def __add__(self, other: "GraspGroup") -> "GraspGroup":
        return GraspGroup(np.concatenate([self.array, other.array], axis=0))


def concatenate(groups) -> GraspGroup:
    """Concatenate an iterable of GraspGroups into one."""
    arrays = [g.array for g in groups]
    return GraspGroup(np.concatenate(arrays, axis=0) if arrays else None)
