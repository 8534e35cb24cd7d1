"""One simulated camera view of a scene state: RGB, raw depth of a modeled sensor, ground truth.

Every simulated frame is made here, so that "D435 depth" is one sensor whoever asks for it: the
dataset generator (:mod:`sim.generate.worker`), the robot's camera (:class:`sim.sim_camera.SimCamera`,
behind ``envs.backends.sim`` and the trials) and the grasp detector's training and evaluation views
(:mod:`sim.grasp_views`). One frozen :class:`CaptureConfig` says which sensor, at which render
quality and image size, with which IR size and light transport; its defaults are the generator's
settings, so the trials and the grasp scripts see the sensor the dataset (and DFNet) was made with.

Seed policy: a capture takes one non-negative integer seed. The path-traced RGB uses it modulo
2**31 (Mitsuba's sampler seeds are 32-bit), the sensor model the seed itself. Callers derive it from
their own keys (the generator from (seed, scene, viewpoint, camera), a robot camera from its episode
and capture count), so the same seed gives the same bytes (with ``reuse_still_m``, the same
sequence of captures since the last ``forget`` does).

Still scenes: with ``CaptureConfig.reuse_still_m`` a capture of the state the previous one saw
keeps its renders (the RGB, the ground truth and the sensor's light transport, Monte Carlo sample
included) and reads the sensor's signal again with the new seed's noise
(``ActiveStereoSensor.reread``, ``TimeOfFlightSensor.reread``): the trials re-capture after every
attempt, and a grasp that closed on nothing has usually moved nothing.

Mitsuba scenes: the RGB and the ground truth are rendered on the lit scene, the IR sensors see the
scene without the visible lights (``Renderer.mitsuba_scene(..., include_lights=False)``); the
renderer keeps both loaded, so a state is loaded at most once lit and once unlit.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field

import numpy as np

from grasping.device_protocols import Frame
from sim.render import GroundTruth, RenderConfig, Renderer
from sim.render.pixel_grid import check_grid
from sim.sensors import ActiveStereoSensor, References, StereoConfig, TimeOfFlightSensor, ToFConfig
from transcg.geometry import camera_by_name

#: ``d435``: D435-like active stereo; ``l515``: L515-like time of flight; ``ideal``: the exact
#: rendered depth (no sensor model, the cheapest).
SENSORS = ("d435", "l515", "ideal")
QUALITIES = ("default", "preview")
TRANSPORTS = ("photon", "straight")
#: The D435 model's IR resolution in every preset of the generator: its native 640×360 whatever the
#: colour size (docs/sensors.md: the stereo precision scales with the IR focal length, so a
#: smaller colour image must not shrink it).
D435_IR_SIZE = (640, 360)


@dataclass(frozen=True)
class CaptureConfig:
    """What a simulated camera is (defaults: the dataset generator's D435 at 640×360).

    Attributes:
        sensor: one of :data:`SENSORS`.
        quality: the renderer's preset (``"default"`` 4 spp, ``"preview"`` 2 spp, both denoised; RGB only: the
            sensor models do not depend on it).
        image_size: (width, height) of the colour image and of every depth map (aligned to colour).
        ir_size: (width, height) of the D435 model's IR images; the generator's rule is
            :data:`D435_IR_SIZE` at any ``image_size``.
        transport: the D435 model's IR light transport: ``"photon"`` (photon pass + refraction,
            the generator's) or ``"straight"`` (pattern looked up along straight lines through
            glass: cheaper, wrong through glass; for sensor studies).
        references: also trace the per-pixel references the failure labels need (the generator
            writes them; they cost a trace and do not change the depth).
        intrinsics: whose colour intrinsics, ``"d435"`` or ``"l515"``; ``None``: the sensor's own
            (``ideal`` stands in for the D435 of the paper's rig).
        reuse_still_m: when set, a capture of the state the previous capture rendered, to within
            this many metres at every object point (same objects, surroundings and camera pose),
            keeps that capture's renders (RGB, ground truth, the sensor's light transport with its
            Monte Carlo sample) and draws only new sensor noise with its own seed: a real camera
            facing a still scene sees the same light, and only its noise changes.
            ``envs.backends.sim.SimBackendConfig`` (the trials, the env, the sweep) sets 1e-4
            (0.1 mm: a failed grasp often touches nothing); ``None`` (the generator's) renders
            every capture.
        rgb_grid: ``None`` (the generator's) path-traces every colour pixel; (width, height)
            path-traces only the pixels a nearest-neighbour resize to that size reads, a completion
            network's working size (``transcg.infer.WORKING_SIZE``), and copies them into the rest
            (``sim.render.Renderer.render_rgb``'s ``grid``): for a camera whose colour image only
            feeds such a network, a third of the RGB's time at 640×360.
    """

    sensor: str = "d435"
    quality: str = "default"
    image_size: tuple[int, int] = (640, 360)
    ir_size: tuple[int, int] = D435_IR_SIZE
    transport: str = "photon"
    references: bool = False
    intrinsics: str | None = None
    reuse_still_m: float | None = None
    rgb_grid: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.reuse_still_m is not None and not (np.isfinite(self.reuse_still_m) and self.reuse_still_m >= 0):
            raise ValueError(f"CaptureConfig.reuse_still_m must be None or a finite distance >= 0 m, got "
                             f"{self.reuse_still_m!r}")
        for name, allowed in (("sensor", SENSORS), ("quality", QUALITIES), ("transport", TRANSPORTS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"CaptureConfig.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.intrinsics not in (None, "d435", "l515"):
            raise ValueError(f"CaptureConfig.intrinsics must be None, 'd435' or 'l515', got {self.intrinsics!r}")
        for name in ("image_size", "ir_size"):
            size = getattr(self, name)
            if len(size) != 2 or any(int(s) != s or s < 16 for s in size):
                raise ValueError(f"CaptureConfig.{name} must be (width, height) integers >= 16, got {size}")
        if self.rgb_grid is not None:
            check_grid(self.size, self.rgb_grid)

    @property
    def size(self) -> tuple[int, int]:
        """``image_size`` as plain ints (width, height)."""
        return int(self.image_size[0]), int(self.image_size[1])

    @property
    def K(self) -> np.ndarray:
        """3×3 float64 colour intrinsics at ``image_size`` of the ``intrinsics`` camera (default: the
        L515's for ``l515``, else the D435's)."""
        name = self.intrinsics or ("l515" if self.sensor == "l515" else "d435")
        return camera_by_name(name).scaled_K(*self.size)


def sensor_config(config: CaptureConfig) -> StereoConfig | ToFConfig | None:
    """The sensor model's own configuration for ``config`` (``None`` for the ideal sensor)."""
    if config.sensor == "d435":
        return StereoConfig(ir_size=tuple(config.ir_size), transport=config.transport, references=config.references)
    if config.sensor == "l515":
        return ToFConfig(references=config.references)
    return None


def make_sensor(config: CaptureConfig):
    """The depth model of ``config``: ``capture(mi_scene, T_world_cam, K, size, seed) -> SensorOutput``,
    or ``None`` for the ideal sensor."""
    model = sensor_config(config)
    if model is None:
        return None
    return ActiveStereoSensor(model) if config.sensor == "d435" else TimeOfFlightSensor(model)


@dataclass(frozen=True)
class CapturedView:
    """One simulated view (H×W at ``CaptureConfig.image_size``, OpenCV camera frame).

    Attributes:
        rgb: H×W×3 uint8 sRGB, or ``None`` when not asked for.
        depth_m: H×W float32 raw depth of the sensor, metres, 0 = missing (the exact depth for
            ``ideal``).
        ground_truth: exact depth, target mask, instances, normals and ``T_cam_obj`` poses, or
            ``None`` when not asked for.
        references: the sensor's per-pixel references (``CaptureConfig.references``), else ``None``.
        K: 3×3 float64 intrinsics; T_world_cam: 4×4 float64 camera pose.
        timings_s: seconds per stage (``rgb``, ``ground_truth``, ``sensor``).
        reused: the state is the one a previous capture rendered (``CaptureConfig.reuse_still_m``):
            its renders were kept (what it had not rendered is rendered now) and the sensor noise is new.
    """

    rgb: np.ndarray | None
    depth_m: np.ndarray
    ground_truth: GroundTruth | None
    references: References | None
    K: np.ndarray
    T_world_cam: np.ndarray
    timings_s: dict = field(default_factory=dict)
    reused: bool = False

    def frame(self, stamp_s: float = 0.0) -> Frame:
        """The view as a device ``Frame``; the ground truth, when rendered, goes to ``extras``
        (``depth_gt``, ``mask``, ``instance``, ``normals_cam``, ``poses_cam``)."""
        gt = self.ground_truth
        extras = {} if gt is None else {"depth_gt": gt.depth_m, "mask": gt.mask, "instance": gt.instance,
                                        "normals_cam": gt.normals_cam, "poses_cam": gt.poses_cam}
        return Frame(self.rgb, self.depth_m, self.K.copy(), self.T_world_cam.copy(), float(stamp_s), extras)


class SceneCapture:
    """Renders views of :class:`sim.scene.Scene` states as one configured camera sees them.

    Args:
        config: the camera (sensor, quality, sizes, transport, references).
        renderer: a ``sim.render.Renderer`` to share (the generator's two cameras share one, so a
            scene is loaded once for both); built from ``config.quality`` when ``None``. Its
            quality must be ``config.quality``.
        objects: where the renderer resolves object ids (see ``sim.render.Renderer``); only
            without ``renderer``.
    """

    def __init__(self, config: CaptureConfig = CaptureConfig(), renderer: Renderer | None = None, objects=None):
        if renderer is not None and objects is not None:
            raise ValueError("give objects to the shared renderer, not to SceneCapture as well")
        if renderer is not None and renderer.config.quality != config.quality:
            raise ValueError(f"the shared renderer renders at quality {renderer.config.quality!r}, "
                             f"but the capture is configured for {config.quality!r}")
        self.config = config
        self.renderer = renderer or Renderer(RenderConfig(quality=config.quality), objects=objects)
        self.sensor = make_sensor(config)
        self.K = config.K
        self._still: _Renders | None = None  # the last capture's renders, with reuse_still_m
        self._radius_m: dict[int, float] = {}

    def capture(self, scene, T_world_cam: np.ndarray, seed: int, rgb: bool = True,
                ground_truth: bool = True) -> CapturedView:
        """Render one view of ``scene`` from ``T_world_cam`` (4×4, OpenCV axes, world z up).

        Args:
            seed: non-negative integer; RGB uses ``seed % 2**31``, the sensor ``seed`` (see the
                module docstring).
            rgb, ground_truth: whether to render them (the ideal sensor renders the ground truth
                for its depth either way).
        Returns:
            :class:`CapturedView`.
        """
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        T = np.asarray(T_world_cam, dtype=np.float64)
        size, timings = self.config.size, {}

        def timed(stage, fn, *args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            timings[stage] = time.perf_counter() - t0
            return out

        still = self._still if self._unmoved(scene, T) else None
        r = still or _Renders(scene, T.copy())
        if rgb and r.rgb is None:
            r.rgb = timed("rgb", self.renderer.render_rgb, scene, T, self.K, size, seed=int(seed) % (1 << 31),
                          grid=self.config.rgb_grid)
        if (ground_truth or self.sensor is None) and r.ground_truth is None:
            r.ground_truth = timed("ground_truth", self.renderer.render_ground_truth, scene, T, self.K, size)
        if self.sensor is None:
            depth, refs = r.ground_truth.depth_m, None
        else:
            if still is not None and r.sensor is not None:
                out = timed("sensor", self.sensor.reread, r.sensor, self.K, size, int(seed))
            else:
                mi_scene = self.renderer.mitsuba_scene(scene, include_lights=False)  # IR: no visible lights
                out = timed("sensor", self.sensor.capture, mi_scene, T, self.K, size, int(seed))
            r.sensor = out
            depth, refs = out.depth_m, out.references
        image, gt = r.rgb, r.ground_truth
        if self.config.reuse_still_m is not None:
            # the kept renders stay the cache's own: a caller editing a frame in place must not edit the next one
            self._still = r
            image, gt, refs, depth = copy.deepcopy((image, gt, refs, depth))
        return CapturedView(image if rgb else None, np.asarray(depth, dtype=np.float32),
                            gt if ground_truth else None, refs, self.K.copy(), T, timings,
                            reused=still is not None)

    def forget(self) -> None:
        """Drop the kept renders (``reuse_still_m``): the next capture renders. A new episode calls
        it, so that its first frame is the same whatever the camera saw before."""
        self._still = None

    def _unmoved(self, scene, T_world_cam: np.ndarray) -> bool:
        """Whether ``scene`` from ``T_world_cam`` is the previous capture's state (``reuse_still_m``)."""
        last, tol = self._still, self.config.reuse_still_m
        if tol is None or last is None or not np.array_equal(T_world_cam, last.T_world_cam):
            return False
        return scene_motion_m(last.scene, scene, self._object_radius_m) <= tol

    def _object_radius_m(self, object_id: int) -> float:
        """The farthest mesh vertex from the object's origin (metres)."""
        if object_id not in self._radius_m:
            vertices = np.asarray(self.renderer.object_spec(object_id).mesh().vertices)
            self._radius_m[object_id] = float(np.linalg.norm(vertices, axis=1).max())
        return self._radius_m[object_id]


@dataclass
class _Renders:
    """What a capture of one state rendered (``None``: not asked for yet)."""

    scene: object
    T_world_cam: np.ndarray
    rgb: np.ndarray | None = None
    ground_truth: GroundTruth | None = None
    sensor: object | None = None  # the sensor's SensorOutput, its signal included (for reread)


def _surroundings(scene) -> tuple:
    return scene.seed, scene.scene_type, scene.split, scene.table, scene.cover, scene.lights, scene.room


def scene_motion_m(before, after, radius_m) -> float:
    """How far any point of any object moved from scene ``before`` to ``after`` (metres, an upper
    bound: |Δt| + 2·sin(θ/2)·r per object, θ its rotation angle, r = ``radius_m(object_id)`` the
    farthest point from its origin); ``inf`` unless both hold the same objects (instance, id, material) in
    the same surroundings."""
    if _surroundings(before) != _surroundings(after):
        return float("inf")
    a, b = ({o.instance: o for o in s.objects} for s in (before, after))
    if a.keys() != b.keys() or any((a[k].object_id, a[k].material) != (b[k].object_id, b[k].material) for k in a):
        return float("inf")
    worst = 0.0
    for k, o in a.items():
        Ta, Tb = np.asarray(o.T_world_obj, dtype=np.float64), np.asarray(b[k].T_world_obj, dtype=np.float64)
        # |ΔR·p| <= 2·sin(θ/2)·|p| = ‖ΔR‖_F/√2·|p| (no arccos: near θ = 0 it turns rounding into 1e-8 rad)
        turn = float(np.linalg.norm(Tb[:3, :3] - Ta[:3, :3])) / np.sqrt(2.0)
        worst = max(worst, float(np.linalg.norm(Tb[:3, 3] - Ta[:3, 3])) + turn * radius_m(o.object_id))
    return worst
