"""Visual logs in Rerun (``rerun-sdk``, the optional extra ``.[viz]``): one function per kind of thing.

Every function takes an open :class:`Recording` and the entity path of its root (one root per trial
run, e.g. ``inpaint``), and logs at the recording's current time (:meth:`Recording.at`). The layout
under a root (docs/visual_logs.md):

```
<root>/world                          z up, table top at z = 0 (world frame, metres)
<root>/world/table                    the table top (box)
<root>/world/objects/obj<k>           each object's mesh at its pose (T_world_obj)
<root>/world/camera                   T_world_cam (OpenCV axes)
<root>/world/camera/image             pinhole: the real intrinsics K and the image size
<root>/world/camera/image/rgb         colour image
<root>/world/camera/image/depth_raw   depth images (uint16 millimetres, so the viewer draws each
<root>/world/camera/image/depth_planner   as a point cloud in 3D under the pinhole)
<root>/world/camera/image/depth_gt
<root>/world/camera/image/transparent_mask   segmentation (1 = transparent object)
<root>/world/camera/image/failure_labels     segmentation: sim.sensors.failure.FailureCode per pixel
<root>/world/camera/cloud             the planner's cloud (camera frame)
<root>/world/camera/grasps/candidates the top-k candidate grasps, as gripper boxes
<root>/world/grasp/chosen             the chosen grasp (world frame), coloured by the outcome
<root>/world/robot/link<i>            the arm's DH link frames (i = 0 base .. 6 flange), sampled in motion
<root>/world/robot/skeleton           a line through the link origins
<root>/outcome                        text: outcome kind, stage, contact; <root>/outcome/success scalar
<root>/contact/peak_force_n           scalar (N); <root>/contact/bodies text
```

Rerun is imported lazily: without the extra, :func:`import_rerun` raises :class:`MissingExtraError`,
a ``ValueError`` whose one-line message says ``pip install -e '.[viz]'``.
"""

from __future__ import annotations

import contextlib
import uuid
from pathlib import Path

import numpy as np

from grasping.grasp_collision import GripperGeometry
from grasping.grasp_group import Grasp, GraspGroup
from grasping.robot_model import UR_DH, UR_DH_ALPHA
from transcg.io import atomic_path

VIZ_INSTALL = "pip install -e '.[viz]'"
#: Depth images are stored as uint16 millimetres (the D435 layout's scale): half the bytes of float32.
DEPTH_UNITS_PER_M = 1000.0
#: The gripper drawn for grasps: the planners' collision model (finger width and length, metres).
DRAW_GRIPPER = GripperGeometry()
#: Length (m) of the approach stub drawn behind the palm (graspnetAPI draws one of 4 cm).
TAIL_M = 0.04
#: Names of ``sim.sensors.failure.FailureCode`` (kept here as plain data: the values are the file format).
FAILURE_CLASSES = ((0, "no ground truth", (40, 40, 40)), (1, "correct", (60, 180, 75)), (2, "missing", (230, 25, 75)),
                   (3, "seen through", (0, 130, 200)), (4, "reflection", (245, 130, 48)),
                   (5, "other error", (145, 30, 180)))
MASK_CLASSES = ((0, "background", (0, 0, 0)), (1, "transparent object", (70, 240, 240)))


class MissingExtraError(ImportError, ValueError):
    """Rerun is not installed; the message says how to install the extra (a ValueError, so the
    scripts print it as one ``error:`` line)."""


def import_rerun():
    """The ``rerun`` module, or :class:`MissingExtraError` naming the ``viz`` extra."""
    try:
        import rerun
    except ImportError:
        raise MissingExtraError(f"visual logs need the Rerun SDK: {VIZ_INSTALL}") from None
    return rerun


class Recording:
    """One ``.rrd`` file being written; a context manager.

    The stream saves to a temporary file beside ``path`` that is renamed into place on
    :meth:`close` (``transcg.io.atomic_path``), so a reader never sees a truncated file.

    Args:
        path: the ``.rrd`` file to write.
        application_id: Rerun's application id (the viewer groups recordings by it).
        recording_id: the recording's id (default: a fresh UUID).
    """

    def __init__(self, path, application_id: str = "transcg_sim", recording_id: str | None = None):
        self.rr = import_rerun()
        self.path = Path(path)
        self._files = contextlib.ExitStack()
        tmp = self._files.enter_context(atomic_path(self.path))
        self.stream = self.rr.RecordingStream(application_id, recording_id=recording_id or str(uuid.uuid4()))
        self.stream.save(tmp)
        self.roots: list[tuple[str, str]] = []

    def add_root(self, root: str, depth: str = "planner") -> None:
        """Show ``root`` in the viewer's layout (:func:`default_blueprint`, one tab per root; ``depth``:
        which depth image the 2D view shows)."""
        if root not in (r for r, _ in self.roots):
            self.roots.append((root, depth))
            self.stream.send_blueprint(default_blueprint(self.roots))

    def at(self, **times) -> None:
        """Set the time of what is logged next: ``attempt=3`` (a sequence) or ``motion_s=1.25``
        (a duration in seconds); a name ending in ``_s`` is a duration, anything else a sequence."""
        for name, value in times.items():
            if name.endswith("_s"):
                self.stream.set_time(name, duration=float(value))
            else:
                self.stream.set_time(name, sequence=int(value))

    def log(self, entity: str, *archetypes, static: bool = False) -> None:
        """``RecordingStream.log`` of one or more archetypes at ``entity``."""
        self.stream.log(entity, archetypes[0], *archetypes[1:], static=static)

    def close(self) -> Path:
        """Finish the file (flush, footer) and move it to ``path``."""
        if self.stream is not None:
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None
            self._files.close()
        return self.path

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()  # what was logged before an error is kept: it is often what explains it


def default_blueprint(roots):
    """The viewer's layout: per root (a tab each), the 3D world (scene, depth clouds, planner cloud,
    grasps, arm) beside the camera image with the mask, one depth image, the outcomes and the
    contact force; the time panel on the ``attempt`` timeline. ``roots``: ``(root, depth name)`` pairs."""
    import rerun.blueprint as rrb

    def layout(root: str, depth: str):
        image = f"{root}/world/camera/image"
        # the depth shown in 2D is drawn in 3D too; the others are there, hidden (their eye icon shows them)
        hidden = {f"{image}/depth_{d}": rrb.EntityBehavior(visible=False) for d in ("raw", "gt", "planner") if d != depth}
        eye = rrb.EyeControls3D(position=(0.75, -0.85, 0.75), look_target=(-0.05, 0.0, 0.1), eye_up=(0, 0, 1)) \
            if depth == "planner" else None  # the trials' world: the table from the front right
        return rrb.Horizontal(
            rrb.Spatial3DView(origin=f"{root}/world", name=f"{root}: 3D", overrides=hidden, eye_controls=eye),
            rrb.Vertical(rrb.Spatial2DView(origin=image, contents=["$origin/rgb", "$origin/transparent_mask"],
                                           name="RGB + transparent mask"),
                         rrb.Spatial2DView(origin=image, contents=[f"$origin/depth_{depth}"], name=f"depth_{depth}"),
                         rrb.Horizontal(rrb.TextLogView(origin=f"{root}/outcome", name="outcome"),
                                        rrb.TimeSeriesView(origin=f"{root}/contact", name="peak force (N)"))),
            column_shares=[3, 2], name=root)

    tabs = [layout(r, d) for r, d in roots]
    main = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs)
    return rrb.Blueprint(main, rrb.TimePanel(timeline="attempt" if roots and roots[0][1] == "planner" else "sample"),
                         collapse_panels=False)


def entity_name(text: str) -> str:
    """``text`` as one entity-path part (a plug-in name ``pkg.mod:make`` keeps its letters)."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in str(text)) or "_"


# -- the scene -------------------------------------------------------------------------------------
def log_world(rec: Recording, root: str, table_size_xy=(0.8, 0.8)) -> None:
    """Static: the world's axes (z up) and the table top (a 2 cm slab under z = 0)."""
    rr = rec.rr
    rec.log(f"{root}/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    sx, sy = (float(v) for v in table_size_xy)
    rec.log(f"{root}/world/table", rr.Boxes3D(centers=[[0, 0, -0.01]], half_sizes=[[sx / 2, sy / 2, 0.01]],
                                              colors=[(150, 120, 90)], fill_mode="solid"), static=True)


def log_object_mesh(rec: Recording, root: str, key: int, name: str, vertices, faces,
                    colour=(170, 220, 255, 140)) -> None:
    """One object's mesh (vertices (V, 3) m in the object frame, faces (F, 3)) at ``objects/obj<key>``."""
    rr = rec.rr
    rec.log(f"{root}/world/objects/obj{int(key)}",
            rr.Mesh3D(vertex_positions=np.asarray(vertices, np.float32), triangle_indices=np.asarray(faces, np.uint32),
                      albedo_factor=colour), rr.AnyValues(object_name=str(name)))


def log_object_pose(rec: Recording, root: str, key: int, T_world_obj, axes_m: float | None = None) -> None:
    """An object's pose ``T_world_obj`` (4×4), with its axes drawn ``axes_m`` long if given."""
    extra = () if axes_m is None else (rec.rr.TransformAxes3D(float(axes_m)),)
    rec.log(f"{root}/world/objects/obj{int(key)}", _transform(rec, T_world_obj), *extra)


def clear_object(rec: Recording, root: str, key: int) -> None:
    """An object has left the table (grasped or lost): it disappears from here on."""
    rec.log(f"{root}/world/objects/obj{int(key)}", rec.rr.Clear(recursive=False))


# -- the camera ------------------------------------------------------------------------------------
def log_camera(rec: Recording, root: str, K, T_world_cam, size_wh) -> None:
    """The camera pose and its pinhole (real intrinsics ``K`` 3×3 px, image ``(width, height)``)."""
    rr = rec.rr
    rec.log(f"{root}/world/camera", _transform(rec, T_world_cam))
    rec.log(f"{root}/world/camera/image",
            rr.Pinhole(image_from_camera=np.asarray(K, np.float64), resolution=[int(size_wh[0]), int(size_wh[1])],
                       camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1))


def log_rgb(rec: Recording, root: str, rgb) -> None:
    """The colour image (H×W×3 uint8 RGB)."""
    rec.log(f"{root}/world/camera/image/rgb", rec.rr.Image(np.asarray(rgb, np.uint8)))


def log_depth(rec: Recording, root: str, name: str, depth_m) -> None:
    """A depth image (H×W float32 metres, 0 = missing) at ``image/depth_<name>``, stored as uint16
    millimetres so that the viewer back-projects it through the pinhole."""
    d = np.nan_to_num(np.asarray(depth_m, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    mm = np.clip(np.round(d * DEPTH_UNITS_PER_M), 0, 65535).astype(np.uint16)
    rec.log(f"{root}/world/camera/image/depth_{name}", rec.rr.DepthImage(mm, meter=DEPTH_UNITS_PER_M,
                                                                         colormap="turbo"))


def log_label_classes(rec: Recording, root: str) -> None:
    """Static: the class names and colours of the mask and of the failure labels."""
    rr = rec.rr
    for entity, classes in (("transparent_mask", MASK_CLASSES), ("failure_labels", FAILURE_CLASSES)):
        rec.log(f"{root}/world/camera/image/{entity}",
                rr.AnnotationContext([rr.AnnotationInfo(id=i, label=n, color=c) for i, n, c in classes]), static=True)


def log_labels(rec: Recording, root: str, mask=None, failure=None) -> None:
    """The transparent mask (H×W, nonzero = transparent) and the failure labels (H×W uint8
    ``FailureCode``) as segmentation images; either may be ``None``."""
    rr = rec.rr
    if mask is not None:
        rec.log(f"{root}/world/camera/image/transparent_mask",
                rr.SegmentationImage((np.asarray(mask) > 0).astype(np.uint8), opacity=0.5))
    if failure is not None:
        rec.log(f"{root}/world/camera/image/failure_labels",
                rr.SegmentationImage(np.asarray(failure, np.uint8), opacity=0.5))


def log_cloud(rec: Recording, root: str, cloud_cam) -> None:
    """The planner's point cloud (N×3 metres, camera frame)."""
    rec.log(f"{root}/world/camera/cloud", rec.rr.Points3D(np.asarray(cloud_cam, np.float32), radii=0.0015,
                                                          colors=[(200, 200, 200)]))


# -- grasps ----------------------------------------------------------------------------------------
def gripper_boxes(grasp: Grasp, geometry: GripperGeometry = DRAW_GRIPPER) -> tuple[np.ndarray, np.ndarray]:
    """The gripper of ``grasp`` as 4 boxes in the grasp's frame: two fingers, the palm, the approach stub.

    The planners' model (``grasping.grasp_collision``): with x the approach and the grasp's
    translation at the origin, the fingers span x in (depth − finger_length, depth) at |y| in
    (width/2, width/2 + finger_width), the palm lies behind them, all ``height`` thick in z.

    Returns:
        (centres (4, 3), half sizes (4, 3)) in metres, grasp frame.
    """
    w, h, d = grasp.width_m, grasp.height_m, grasp.depth_m
    fl, fw = geometry.finger_length, geometry.finger_width
    x0 = d - fl  # where the fingers meet the palm
    centres = np.array([[d - fl / 2, w / 2 + fw / 2, 0], [d - fl / 2, -(w / 2 + fw / 2), 0],
                        [x0 - fw / 2, 0, 0], [x0 - fw - TAIL_M / 2, 0, 0]])
    halves = np.array([[fl / 2, fw / 2, h / 2], [fl / 2, fw / 2, h / 2], [fw / 2, w / 2 + fw, h / 2],
                       [TAIL_M / 2, fw / 4, fw / 4]])
    return centres, halves


def quaternion_xyzw(R) -> np.ndarray:
    """The unit quaternion (4,) ``x, y, z, w`` of a 3×3 rotation matrix (Shepperd's method; here
    rather than scipy's, whose import alone costs a tiny trial about a second)."""
    R = np.asarray(R, dtype=np.float64)
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-12))
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i], q[j], q[k] = s / 4, (R[j, i] + R[i, j]) / s, (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _gripper_arrays(grasps: list[Grasp]):
    centres, halves, quats = [], [], []
    for g in grasps:
        c, hs = gripper_boxes(g)
        R = g.pose[:3, :3]
        centres.append(c @ R.T + g.pose[:3, 3])
        halves.append(hs)
        quats.append(np.repeat(quaternion_xyzw(R)[None], len(c), axis=0))
    return np.concatenate(centres), np.concatenate(halves), np.concatenate(quats)


def log_grasps(rec: Recording, entity: str, grasps: list[Grasp], colours, labels=None) -> None:
    """Grasps (in the frame of ``entity``'s parent) as gripper boxes, one colour per grasp."""
    rr = rec.rr
    if not grasps:
        rec.log(entity, rr.Clear(recursive=False))
        return
    centres, halves, quats = _gripper_arrays(grasps)
    colours = np.repeat(np.asarray(colours, np.uint8).reshape(len(grasps), -1), 4, axis=0)
    kwargs = {} if labels is None else {"labels": [lab for lab in labels for _ in range(4)], "show_labels": False}
    rec.log(entity, rr.Boxes3D(centers=centres, half_sizes=halves, quaternions=[rr.Quaternion(xyzw=q) for q in quats],
                               colors=colours, fill_mode="solid", **kwargs))


def log_candidates(rec: Recording, root: str, grasps: GraspGroup, top_k: int = 10) -> None:
    """The ``top_k`` best candidate grasps (camera frame), yellow to grey by rank, labelled with scores."""
    n = min(int(top_k), len(grasps))
    chosen = [grasps.grasp(i) for i in range(n)]
    shade = np.linspace(1.0, 0.35, max(n, 1))[:n, None]
    colours = np.concatenate([shade * np.array([[255, 220, 0]]), np.full((n, 1), 200)], axis=1)
    log_grasps(rec, f"{root}/world/camera/grasps/candidates", chosen, colours,
               [f"#{i + 1} score {g.score:.2f}" for i, g in enumerate(chosen)])


def log_chosen(rec: Recording, root: str, grasp: Grasp | None, success: bool | None = None) -> None:
    """The chosen grasp (world frame): blue while planned, then green (success) or red (failure)."""
    colour = (40, 120, 255) if success is None else ((40, 200, 60) if success else (230, 40, 40))
    log_grasps(rec, f"{root}/world/grasp/chosen", [] if grasp is None else [grasp], [colour])


# -- the arm ---------------------------------------------------------------------------------------
def link_frames(q, model: str = "ur5e") -> np.ndarray:
    """(7, 4, 4) the UR arm's DH frames in its base frame: 0 = base, 6 = flange (``tool0``); the
    last is ``grasping.robot_model.forward_kinematics(q)``."""
    q = np.asarray(q, dtype=np.float64).reshape(6)
    d, a = (np.asarray(v, dtype=np.float64) for v in UR_DH[model])
    frames = [np.eye(4)]
    for i in range(6):
        ct, st = np.cos(q[i]), np.sin(q[i])
        ca, sa = np.cos(UR_DH_ALPHA[i]), np.sin(UR_DH_ALPHA[i])
        step = np.array([[ct, -st * ca, st * sa, a[i] * ct], [st, ct * ca, -ct * sa, a[i] * st],
                         [0.0, sa, ca, d[i]], [0.0, 0.0, 0.0, 1.0]])
        frames.append(frames[-1] @ step)
    return np.stack(frames)


def log_arm_style(rec: Recording, root: str) -> None:
    """Static: the link frames' axes and the skeleton's look (the poses come with :func:`log_arm`)."""
    rr = rec.rr
    for i in range(7):
        rec.log(f"{root}/world/robot/link{i}", rr.TransformAxes3D(0.05), static=True)
    rec.log(f"{root}/world/robot/skeleton", rr.LineStrips3D.from_fields(radii=0.02, colors=[(120, 120, 140)]),
            static=True)


def log_arm(rec: Recording, root: str, q, T_world_base, model: str = "ur5e") -> None:
    """The arm at joint angles ``q`` (6,) rad now: each link frame (``robot/link<i>``) and a skeleton line."""
    frames = np.asarray(T_world_base, np.float64) @ link_frames(q, model)
    for i, T in enumerate(frames):
        rec.log(f"{root}/world/robot/link{i}", _transform(rec, T))
    rec.log(f"{root}/world/robot/skeleton", rec.rr.LineStrips3D([frames[:, :3, 3]]))


def log_arm_path(rec: Recording, root: str, motion_s, qs, T_world_base, attempt: int, model: str = "ur5e") -> None:
    """The arm through a motion: joint angles ``qs`` (N, 6) rad at ``motion_s`` (N,) seconds of the
    ``motion_s`` timeline, all at step ``attempt``; sent as columns (one call per entity, not per pose)."""
    rr = rec.rr
    qs = np.asarray(qs, dtype=np.float64).reshape(-1, 6)
    if not len(qs):
        return
    frames = np.asarray(T_world_base, np.float64) @ np.stack([link_frames(q, model) for q in qs])  # (N, 7, 4, 4)
    index = [rr.TimeColumn("motion_s", duration=np.asarray(motion_s, dtype=np.float64)),
             rr.TimeColumn("attempt", sequence=np.full(len(qs), int(attempt)))]
    for i in range(frames.shape[1]):
        rec.stream.send_columns(f"{root}/world/robot/link{i}", indexes=index, columns=rr.Transform3D.columns(
            translation=frames[:, i, :3, 3], mat3x3=frames[:, i, :3, :3]))
    strips = rr.LineStrips3D.columns(strips=[f[:, :3, 3] for f in frames]).partition(np.ones(len(qs), dtype=np.int64))
    rec.stream.send_columns(f"{root}/world/robot/skeleton", indexes=index, columns=strips)


# -- the outcome -----------------------------------------------------------------------------------
def log_outcome(rec: Recording, root: str, kind: str, success: bool, text: str = "") -> None:
    """The attempt's outcome: a text line and a 0/1 scalar."""
    rr = rec.rr
    level = "INFO" if success else "WARN"
    rec.log(f"{root}/outcome", rr.TextLog(f"{kind}{': ' + text if text else ''}", level=level))
    rec.log(f"{root}/outcome/success", rr.Scalars(float(bool(success))))


def log_contact(rec: Recording, root: str, peak_force_n: float, bodies: str) -> None:
    """The attempt's peak summed contact force (N) and the ``link <-> body`` pairs touched."""
    rr = rec.rr
    rec.log(f"{root}/contact/peak_force_n", rr.Scalars(float(peak_force_n)))
    rec.log(f"{root}/contact/bodies", rr.TextLog(bodies or "(no contact)"))


def _transform(rec: Recording, T):
    T = np.asarray(T, dtype=np.float64)
    return rec.rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])
