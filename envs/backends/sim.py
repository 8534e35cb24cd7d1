"""The simulated backend: a settled Mitsuba/MuJoCo (or pybullet) table scene, the UR5e + 2F-85 and
a fixed RGB-D camera with a D435-like or L515-like sensor model.

``SimBackend(SimBackendConfig(...))`` implements :class:`grasping.trials.GraspTable`;
``reset(seed)`` builds a new scene. Objects are keyed by their scene instance number (1..N).
A grasped object is carried to the drop point outside the objects' area and released there (as
the paper's objects leave the table). After every attempt the arm is back at home and the scene
settles: the robot world is rebuilt from the objects' current poses without the one that was
grasped and without any that fell off the table (recorded as lost).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from envs.backends import SIM_IMAGE_SIZE
from grasping.execute import ExecuteConfig, GraspOutcome, execute_grasp, place_at, tcp_goal
from grasping.grasp_group import Grasp
from grasping.trials import AttemptResult
from sim.sim_devices import make_sim_rig
from sim.generate.plan import derive_seed
from sim.capture import QUALITIES, SENSORS, CaptureConfig, SceneCapture
from sim.physics.robot_config import RobotWorldConfig
from sim.scene import fixed_view
from sim.scene.generate import SceneGenerationError, make_scene
from sim.sim_camera import SimCamera, world_objects_from_scene
from transcg.geometry import invert_pose, project, transform_points

SCENE_TYPES = ("isolated", "cluttered")
SPLITS = ("train", "test")


@dataclass(frozen=True)
class SimBackendConfig:
    """What the simulated cell looks like.

    Attributes:
        engine: ``"mujoco"`` or ``"pybullet"``.
        camera: ``"d435"`` (active stereo), ``"l515"`` (time of flight) or ``"ideal"`` (exact
            depth, no sensor model; cheapest): the dataset generator's sensors
            (:meth:`capture_config`).
        quality: Mitsuba preset of the RGB (``preview`` 2 spp, ``default`` 4 spp, both denoised).
        image_size: (width, height) of the camera images (``envs.backends.SIM_IMAGE_SIZE``).
        scene_type, split: as ``sim.scene.make_scene`` (train or test objects).
        num_objects: ``None`` = a dataset-like random scene of ``scene_type``; an int or an
            inclusive (lo, hi) range = that many targets drawn from the split (or objects_dir).
        object_names: place exactly these library objects instead (overrides num_objects).
        opaque: with ``num_objects``, add 2–3 opaque distractors.
        objects_dir: a folder of the user's meshes (OBJ/STL/PLY) used as the targets
            (docs/objects.md#your-own-meshes); with ``num_objects=None`` every usable mesh (up to 12) is placed.
        mesh_scale: metres per file unit of those meshes (None: decided from each mesh's size).
        view: camera (azimuth_deg, elevation_deg, radius_m) around the table centre; azimuth 0
            puts the camera opposite the arm (the arm base is at x = -0.45 m). The default sees
            every object of a 7–8-object scene whole, as an operator places them; from 0.55 m at
            70° a third of them were cut by the image border (tall ones at the far side).
        execute: the grasp execution parameters.
        drop_xyz: world position (metres) where a grasped object is carried and released, outside
            the objects' area (``None``: it vanishes at the lift); it is then taken out of the cell.
        render_rgb: render the camera's RGB; ``False`` captures a black image instead, for depth
            sources that never look at it (the ground truth, the degraded oracles, raw, inpaint):
            the scene, the physics and the depth are the same, the capture several times cheaper.
        rgb_grid: ``None`` path-traces every RGB pixel; (width, height) only those a nearest
            resize to that size reads (``sim.capture.CaptureConfig.rgb_grid``): for depth sources
            that read the RGB only through such a resize, the DFNet rows at
            ``transcg.infer.WORKING_SIZE``.
        reuse_still_m: a capture after an attempt that moved no object point more than this
            (metres) keeps the previous capture's renders and draws only new sensor noise
            (``sim.capture.CaptureConfig.reuse_still_m``: a failed grasp often touches nothing);
            ``None`` renders every capture.
        settle_s: simulated time the scene settles after each rebuild.
        lost_below_m: an object whose origin drops below this z has left the table.
    """

    engine: str = "mujoco"
    camera: str = "d435"
    quality: str = "preview"
    image_size: tuple = SIM_IMAGE_SIZE
    scene_type: str = "cluttered"
    split: str = "test"
    num_objects: int | tuple | None = None
    object_names: tuple | None = None
    opaque: bool = False
    objects_dir: str | None = None
    mesh_scale: float | None = None
    view: tuple = (0.0, 75.0, 0.70)
    # The model's pads stop 1.5 mm apart when closed, so a 1 mm PP rim reads below the default
    # 2 mm "empty" width; the simulated gripper's contacts tell whether something is held.
    execute: ExecuteConfig = field(default_factory=lambda: ExecuteConfig(min_width_m=0.0))
    drop_xyz: tuple | None = (-0.15, 0.40, 0.30)
    render_rgb: bool = True
    rgb_grid: tuple | None = None
    reuse_still_m: float | None = 1e-4
    settle_s: float = 0.3
    lost_below_m: float = -0.03

    def __post_init__(self) -> None:
        checks = (("engine", ("mujoco", "pybullet")), ("camera", SENSORS), ("quality", QUALITIES),
                  ("scene_type", SCENE_TYPES), ("split", SPLITS))
        for name, allowed in checks:
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        w, h = self.image_size
        if not (16 <= int(w) <= 1920 and 16 <= int(h) <= 1080):
            raise ValueError(f"image_size must be (width, height) within 16..1920 × 16..1080, got "
                             f"{self.image_size}")
        n = self.num_objects
        lo, hi = (n, n) if isinstance(n, int) else (n if n is not None else (1, 1))
        if not 1 <= lo <= hi <= 12:
            raise ValueError(f"num_objects must be None, an int or a (lo, hi) range within 1..12, got {n}")
        if self.drop_xyz is not None and len(self.drop_xyz) != 3:
            raise ValueError(f"drop_xyz must be None or (x, y, z) metres, got {self.drop_xyz}")
        if len(self.view) != 3:
            raise ValueError(f"view must be (azimuth_deg, elevation_deg, radius_m), got {self.view}")

    def capture_config(self) -> CaptureConfig:
        """The camera: ``camera``'s sensor as the dataset generator builds it, at ``image_size``
        and ``quality`` (no failure-label references: nothing here writes labels)."""
        return CaptureConfig(sensor=self.camera, quality=self.quality,
                             image_size=(int(self.image_size[0]), int(self.image_size[1])),
                             reuse_still_m=self.reuse_still_m,
                             rgb_grid=None if self.rgb_grid is None else (int(self.rgb_grid[0]), int(self.rgb_grid[1])))


def _box_distance(T_world_obj: np.ndarray, bounds: np.ndarray, p_world: np.ndarray) -> float:
    p = np.linalg.inv(T_world_obj) @ np.append(p_world, 1.0)
    gap = np.maximum(np.maximum(bounds[0] - p[:3], p[:3] - bounds[1]), 0.0)
    return float(np.linalg.norm(gap))


class SimBackend:
    """A simulated table (``GraspTable``) and its devices, rebuilt by :meth:`reset`."""

    def __init__(self, config: SimBackendConfig = SimBackendConfig()):
        self.config = config
        self._user = self._user_objects()
        self.camera = SceneCapture(config.capture_config(), objects=self.lookup)
        self.K = self.camera.K
        self.T_world_cam = fixed_view(*config.view)
        self.scene = self.rig = self.world = self.last_frame = None
        self.arm_observer = None  # ``(t_s, q)`` callback handed to every rebuilt arm (sim.sim_devices.SimArm.observer)
        self._all, self._builds, self._seed, self._moved = (), 0, 0, True

    # -- objects --------------------------------------------------------------------------------
    def _user_objects(self) -> dict:
        if self.config.objects_dir is None:
            return {}
        from sim.objects import objects_from_folder

        n = self.config.num_objects
        needed = 1 if n is None else (n if isinstance(n, int) else n[1])
        specs = objects_from_folder(self.config.objects_dir, mesh_scale=self.config.mesh_scale, min_count=needed)
        return {int(s.id): s for s in specs}

    def lookup(self, object_id):
        """The spec of a library or user object id."""
        from sim.objects import get_object

        return self._user[int(object_id)] if int(object_id) in self._user else get_object(int(object_id))

    def _choose(self, rng: np.random.Generator) -> list | None:
        from sim.objects import distractors, get_object, targets

        c = self.config
        if c.object_names is not None:
            return [get_object(n) for n in c.object_names]
        if c.num_objects is None:
            return list(self._user.values())[:12] if self._user else None
        lo, hi = (c.num_objects, c.num_objects) if isinstance(c.num_objects, int) else c.num_objects
        k = int(rng.integers(lo, hi + 1))
        # Only the split's own objects: a test scene holds novel objects only (the paper's protocol).
        pool = list(self._user.values()) if self._user else list(targets(c.split))
        picked = [pool[i] for i in sorted(rng.choice(len(pool), min(k, len(pool)), replace=False))]
        if c.opaque:
            extra = list(distractors())
            picked += [extra[i] for i in rng.choice(len(extra), int(rng.integers(2, 4)), replace=False)]
        return picked

    def _make_scene(self, seed: int):
        c = self.config
        split = "test" if self._user else c.split
        if c.object_names is not None:
            from sim.objects import get_object

            named = [get_object(n) for n in c.object_names]
            split = "test" if any(s.kind == "target" and s.split == "test" for s in named) else "train"
        last = None
        for retry in range(8):
            # the episode seed is the scene seed; a scene that cannot be built, or whose objects the
            # camera does not see whole, is redrawn from a derived one
            s = int(seed) if retry == 0 else derive_seed(seed, retry) % (1 << 31)
            specs = self._choose(np.random.default_rng(s))
            try:
                scene = make_scene(s, c.scene_type, split, objects=specs)
            except SceneGenerationError as err:
                last = err
                continue
            # the targets (what the protocol counts) must be seen whole; a distractor may be cut
            cut = [o.name for o in scene.objects if getattr(self.lookup(o.object_id), "kind", "target") == "target"
                   and self.fraction_in_view(o) < 0.999]
            if not cut:
                return scene
            last = SceneGenerationError(f"objects {cut} of scene seed {s} are cut by the image border of the "
                                        f"camera at view={c.view}; move it back (view radius) or use fewer objects")
        raise last

    def fraction_in_view(self, obj) -> float:
        """Fraction of a scene object's mesh vertices that project inside the camera image."""
        T_cam_obj = invert_pose(self.T_world_cam) @ np.asarray(obj.T_world_obj, dtype=np.float64)
        p = transform_points(T_cam_obj, np.asarray(self.lookup(obj.object_id).mesh().vertices, dtype=np.float64))
        with np.errstate(divide="ignore", invalid="ignore"):  # points behind the camera are masked below
            u, v = project(p, self.K).T
        w, h = self.config.image_size
        inside = (p[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        return float(inside.mean())

    # -- episode --------------------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """A new settled scene from ``seed`` (same seed -> same scene, frames and physics)."""
        self._seed, self._builds, self._moved = int(seed), 0, True
        self.camera.forget()  # a new episode's first frame does not depend on the one before
        self.scene = self._make_scene(seed)
        self._all = tuple(o.instance for o in self.scene.objects)
        self._build(self.scene)

    def _build(self, scene) -> None:
        c = self.config
        cam_seed = derive_seed(self._seed, self._builds) % (1 << 31)  # Mitsuba seeds are 32-bit
        self._builds += 1
        self.world = None  # let a pybullet world disconnect before the next one connects
        self.rig, self.world = make_sim_rig(
            RobotWorldConfig(engine=c.engine), world_objects_from_scene(scene, self.lookup),
            camera=lambda w: SimCamera(w, scene, self.camera, T_world_cam=self.T_world_cam, seed=cam_seed,
                                       with_ground_truth=True, with_rgb=c.render_rgb))
        self.rig.arm.observer = self.arm_observer
        self.scene = scene
        self.world.step(int(round(c.settle_s / self.world.dt)))

    def objects(self) -> tuple[int, ...]:
        return self._all

    def remaining(self) -> tuple[int, ...]:
        return tuple(o.instance for o in self.scene.objects)

    def object_poses(self) -> dict[int, np.ndarray]:
        """Current ``T_world_obj`` of every object on the table, by instance."""
        return {o.instance: self.world.object_pose(o.instance) for o in self.scene.objects}

    def names(self) -> dict[int, str]:
        return {o.instance: str(o.name) for o in self.scene.objects}

    def describe(self) -> dict:
        return {"object_names": {str(k): v for k, v in self.names().items()}, "scene_seed": self.scene.seed}

    def capture(self):
        """A frame of the current state (the previous one again if nothing has moved since)."""
        if self._moved or self.last_frame is None:
            self.last_frame, self._moved = self.rig.camera.capture(), False
        return self.last_frame

    # -- grasping -------------------------------------------------------------------------------
    def target_of(self, grasp: Grasp, max_dist_m: float = 0.03) -> int | None:
        """The object nearest a world-frame grasp's TCP (within ``max_dist_m`` of its box)."""
        tcp = grasp.tcp_pose()[:3, 3]
        best, key = max_dist_m, None
        for inst, T in self.object_poses().items():
            spec = self.lookup(next(o.object_id for o in self.scene.objects if o.instance == inst))
            d = _box_distance(T, np.asarray(spec.mesh().bounds), tcp)
            if d <= best:
                best, key = d, inst
        return key

    def reachable(self, grasp: Grasp) -> bool:
        """Whether the arm can reach a world-frame grasp (or its π twin) and its pre-grasp."""
        return tcp_goal(self.rig, grasp, self.config.execute.pregrasp_m) is not None

    def attempt(self, grasp: Grasp, frame) -> AttemptResult:
        """Execute one world-frame grasp, then settle the scene (see the module docstring)."""
        target = self.target_of(grasp)
        self.rig.arm.set_target(target)  # the protective stop lets the target be nudged
        outcome = execute_grasp(self.rig, grasp, self.config.execute)
        if outcome.details.get("stage") == "plan":  # refused before anything moved: scene unchanged
            return AttemptResult(outcome, target)
        self._moved = True
        removed = outcome.object_id if outcome.success else None
        if removed is not None and self.config.drop_xyz is not None:
            res = place_at(self.rig, self.config.drop_xyz, self.config.execute, self._carry_z(outcome, removed))
            outcome = dataclasses.replace(outcome, details={**outcome.details, "drop": res.message or "released"})
        poses = self.object_poses()
        lost = tuple(k for k, T in poses.items() if k != removed and T[2, 3] < self.config.lost_below_m)
        keep = tuple(dataclasses.replace(o, T_world_obj=poses[o.instance]) for o in self.scene.objects
                     if o.instance != removed and o.instance not in lost)
        self._build(dataclasses.replace(self.scene, objects=keep))
        return AttemptResult(outcome, target, removed, lost)

    def _carry_z(self, outcome: GraspOutcome, held: int) -> float:
        """TCP height (m) at which the held object clears the tallest object left on the table:
        it hangs at most the grasp's TCP height below the fingers."""
        hang = float(outcome.details["T_world_tcp_goal"][2, 3])
        tallest = max((float(self.lookup(o.object_id).size_m[2]) for o in self.scene.objects
                       if o.instance != held), default=0.0)
        return hang + tallest + 0.03

    def view(self) -> np.ndarray:
        """The latest camera image (H×W×3 uint8), capturing one if none was taken yet."""
        return (self.last_frame or self.capture()).rgb

    def close(self) -> None:
        self.rig = self.world = None

    def __enter__(self) -> "SimBackend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
