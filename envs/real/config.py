"""Configuration of the real-hardware backend: frozen dataclasses validated on construction.

A config file (JSON, or YAML when PyYAML is installed) mirrors ``RealConfig``::

    {"arm": {"robot_ip": "192.168.1.10", "model": "ur5e", "tcp_offset": [0, 0, 0.174, 0, 0, 0]},
     "gripper": {"port": 63352},
     "camera": {"model": "d435", "serial": "123456789012"},
     "tracker": {"url": "http://localhost:7278/PSTapi"},
     "calibration_path": "calib/hand_eye.json",
     "safety": {"workspace_min_m": [-0.3, -0.7, 0.02], "workspace_max_m": [0.3, -0.2, 0.5]},
     "cell": {"drop_xyz_m": [0.25, -0.3, 0.3], "home_joints_rad": [0, -1.57, 1.57, -1.57, -1.57, 0],
              "T_world_tracker": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.2], [0, 0, 0, 1]]}}

``execute`` is never read from a file: motions are sent only when the caller passes
``execute=True`` (the scripts' ``--execute`` flag); everything else is a dry run.
"""

from __future__ import annotations

import ipaddress
import json
import math
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from urllib.parse import urlparse

import numpy as np

from envs.real.kinematics import check_rigid, vector_to_pose
from grasping.robot_model import (GRIPPER_STROKE_M, MAX_JOINT_ACCEL_RPS2, MAX_JOINT_SPEED_RPS,
                                  MAX_TCP_ACCEL_MPS2, MAX_TCP_SPEED_MPS, R_FLANGE_TCP, UR_DH,
                                  UR_JOINT_MAX_RAD, UR_JOINT_MIN_RAD, forward_kinematics)


def _positive(name: str, value: float, upper: float | None = None) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if upper is not None and value > upper:
        raise ValueError(f"{name} = {value} exceeds the hard ceiling {upper}; lower it")


def _vector(name: str, value, n: int) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class SafetyLimits:
    """Bounds every motion is checked against before it is sent.

    Attributes:
        workspace_min_m, workspace_max_m: corners (x, y, z) of the box, in the arm's base frame
            (metres), that the TCP must stay inside, at the target and along the whole path.
        max_tcp_speed_mps, max_tcp_accel_mps2: caps for linear (moveL) motions.
        max_joint_speed_rps, max_joint_accel_rps2: caps for joint (moveJ) motions.
        joint_min_rad, joint_max_rad: (6,) joint-angle limits for joint targets.
        joint_path_step_rad: the largest joint change between two checked samples of a moveJ path.
    """

    workspace_min_m: tuple[float, float, float]
    workspace_max_m: tuple[float, float, float]
    max_tcp_speed_mps: float = 0.25
    max_tcp_accel_mps2: float = 0.5
    max_joint_speed_rps: float = 0.5
    max_joint_accel_rps2: float = 1.0
    joint_min_rad: tuple[float, ...] = UR_JOINT_MIN_RAD
    joint_max_rad: tuple[float, ...] = UR_JOINT_MAX_RAD
    joint_path_step_rad: float = 0.02

    def __post_init__(self) -> None:
        lo = _vector("safety.workspace_min_m", self.workspace_min_m, 3)
        hi = _vector("safety.workspace_max_m", self.workspace_max_m, 3)
        if not all(a < b for a, b in zip(lo, hi)):
            raise ValueError(f"safety.workspace_min_m {lo} must be below workspace_max_m {hi} on every axis")
        jlo = _vector("safety.joint_min_rad", self.joint_min_rad, 6)
        jhi = _vector("safety.joint_max_rad", self.joint_max_rad, 6)
        if not all(a < b for a, b in zip(jlo, jhi)):
            raise ValueError(f"safety.joint_min_rad {jlo} must be below joint_max_rad {jhi}")
        _positive("safety.max_tcp_speed_mps", self.max_tcp_speed_mps, MAX_TCP_SPEED_MPS)
        _positive("safety.max_tcp_accel_mps2", self.max_tcp_accel_mps2, MAX_TCP_ACCEL_MPS2)
        _positive("safety.max_joint_speed_rps", self.max_joint_speed_rps, MAX_JOINT_SPEED_RPS)
        _positive("safety.max_joint_accel_rps2", self.max_joint_accel_rps2, MAX_JOINT_ACCEL_RPS2)
        _positive("safety.joint_path_step_rad", self.joint_path_step_rad, 0.2)
        for name, value in (("workspace_min_m", lo), ("workspace_max_m", hi),
                            ("joint_min_rad", jlo), ("joint_max_rad", jhi)):
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class ArmConfig:
    """A UR arm reached through ur_rtde.

    Attributes:
        robot_ip: the controller's address (a client connection; nothing is bound locally).
        model: ``"ur5e"``, ``"ur3e"``, ``"ur10e"`` or ``"ur5"`` (for the joint-path checks).
        tcp_offset: the TCP set on the teach pendant, ``[x, y, z, rx, ry, rz]`` from the flange
            (metres, axis-angle radians); checked against the controller at connection.
        R_urtcp_tcp: our TCP axes (x approach, y closing) expressed in the controller's TCP axes.
        kinematics_tolerance_m: allowed gap between our forward kinematics and the controller's pose.
        stop_accel_mps2, stop_joint_accel_rps2: decelerations of stopL / stopJ.
        poll_period_s: how often a running motion is polled (and Ctrl-C can interrupt it).
        motion_timeout_margin_s: added to the expected motion time before the arm is stopped.
        reach_tolerance_m, reach_tolerance_rad: how close the final pose must be to the target.
    """

    robot_ip: str
    model: str = "ur5e"
    tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    R_urtcp_tcp: tuple[tuple[float, ...], ...] = R_FLANGE_TCP
    kinematics_tolerance_m: float = 0.005
    stop_accel_mps2: float = 10.0
    stop_joint_accel_rps2: float = 2.0
    poll_period_s: float = 0.01
    motion_timeout_margin_s: float = 2.0
    reach_tolerance_m: float = 0.002
    reach_tolerance_rad: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.robot_ip, str) or not self.robot_ip:
            raise ValueError(f"arm.robot_ip must be the controller's address, got {self.robot_ip!r}")
        if self.model not in UR_DH:
            raise ValueError(f"arm.model must be one of {sorted(UR_DH)}, got {self.model!r}")
        object.__setattr__(self, "tcp_offset", _vector("arm.tcp_offset", self.tcp_offset, 6))
        R = np.asarray(self.R_urtcp_tcp, dtype=np.float64)
        T = np.eye(4)
        if R.shape != (3, 3):
            raise ValueError(f"arm.R_urtcp_tcp must be 3×3, got shape {R.shape}")
        T[:3, :3] = R
        check_rigid(T, "arm.R_urtcp_tcp")
        object.__setattr__(self, "R_urtcp_tcp", tuple(tuple(float(v) for v in row) for row in R))
        for name in ("kinematics_tolerance_m", "stop_accel_mps2", "stop_joint_accel_rps2", "poll_period_s",
                     "motion_timeout_margin_s", "reach_tolerance_m", "reach_tolerance_rad"):
            _positive(f"arm.{name}", getattr(self, name))


@dataclass(frozen=True)
class GripperConfig:
    """A Robotiq 2F-85 behind the Robotiq URCap's ASCII socket.

    Attributes:
        host: the URCap's address (``None`` = the robot's address).
        port: the URCap's TCP port (63352).
        timeout_s: socket connect/read timeout.
        motion_timeout_s: how long a finger motion may take before it counts as failed.
        stroke_m: opening at position 0 (position 255 is closed, 0 m).
    """

    host: str | None = None
    port: int = 63352
    timeout_s: float = 2.0
    motion_timeout_s: float = 5.0
    stroke_m: float = GRIPPER_STROKE_M

    def __post_init__(self) -> None:
        if not (isinstance(self.port, int) and 0 < self.port < 65536):
            raise ValueError(f"gripper.port must be a TCP port 1..65535, got {self.port!r}")
        for name in ("timeout_s", "motion_timeout_s", "stroke_m"):
            _positive(f"gripper.{name}", getattr(self, name))


@dataclass(frozen=True)
class CameraConfig:
    """A RealSense D435 or L515; depth is aligned to colour.

    Attributes:
        model: ``"d435"`` or ``"l515"`` (checked against the device's name).
        serial: the device's serial number (``None`` = the only one connected).
        color_size, depth_size: (width, height) of the streams (``None`` = the model's default).
        fps: frame rate of both streams.
        timeout_s: how long ``capture`` waits for a frame set.
    """

    model: str = "d435"
    serial: str | None = None
    color_size: tuple[int, int] | None = None
    depth_size: tuple[int, int] | None = None
    fps: int = 30
    timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if self.model not in ("d435", "l515"):
            raise ValueError(f"camera.model must be 'd435' or 'l515', got {self.model!r}")
        default_depth = (1280, 720) if self.model == "d435" else (1024, 768)
        for name, default in (("color_size", (1280, 720)), ("depth_size", default_depth)):
            size = getattr(self, name) or default
            if len(size) != 2 or not all(isinstance(v, int) and v > 0 for v in size):
                raise ValueError(f"camera.{name} must be (width, height) positive ints, got {size!r}")
            object.__setattr__(self, name, tuple(size))
        _positive("camera.fps", self.fps)
        _positive("camera.timeout_s", self.timeout_s)


def _is_loopback(host: str | None) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host or "").is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class TrackerConfig:
    """A PST-style optical tracker REST server on this computer.

    Attributes:
        url: the server's API root, on localhost (e.g. ``http://localhost:7278/PSTapi``).
        timeout_s: HTTP timeout.
        max_error_m: targets whose matching error is above this are treated as not seen.
    """

    url: str = "http://localhost:7278/PSTapi"
    timeout_s: float = 1.0
    max_error_m: float | None = None

    def __post_init__(self) -> None:
        parsed = urlparse(self.url)
        if parsed.scheme not in ("http", "https") or not _is_loopback(parsed.hostname):
            raise ValueError(f"tracker.url must be an http(s) URL on localhost/127.0.0.1, got {self.url!r}")
        _positive("tracker.timeout_s", self.timeout_s)
        if self.max_error_m is not None:
            _positive("tracker.max_error_m", self.max_error_m)


@dataclass(frozen=True)
class CellPoses:
    """Where the grasping trials put things in the real cell.

    Attributes:
        drop_xyz_m: world position (metres, z up, table top z = 0) where a grasped object is
            carried and released, outside the objects' area (``None``: released at the lift).
        home_joints_rad: (6,) home joint angles (``None``: the angles when the rig connected).
        T_world_tracker: 4×4 pose of the optical tracker in the world (``None``: objects are
            counted, not tracked).
    """

    drop_xyz_m: tuple[float, float, float] | None = None
    home_joints_rad: tuple[float, ...] | None = None
    T_world_tracker: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if self.drop_xyz_m is not None:
            object.__setattr__(self, "drop_xyz_m", _vector("cell.drop_xyz_m", self.drop_xyz_m, 3))
        if self.home_joints_rad is not None:
            object.__setattr__(self, "home_joints_rad", _vector("cell.home_joints_rad", self.home_joints_rad, 6))
        if self.T_world_tracker is not None:
            T = check_rigid(np.asarray(self.T_world_tracker, dtype=np.float64), "cell.T_world_tracker")
            object.__setattr__(self, "T_world_tracker", tuple(tuple(r) for r in T.tolist()))


def check_cell_in_workspace(cell: CellPoses, arm: ArmConfig, safety: SafetyLimits, T_world_base) -> None:
    """Refuse a drop point or home posture whose TCP lies outside the safety workspace box (base
    frame) or home joints outside the joint limits; the error names the field and the box."""
    lo, hi = np.asarray(safety.workspace_min_m), np.asarray(safety.workspace_max_m)
    box = f"{list(safety.workspace_min_m)}..{list(safety.workspace_max_m)} m (arm base frame)"
    if cell.drop_xyz_m is not None:
        p = (np.linalg.inv(np.asarray(T_world_base)) @ np.append(cell.drop_xyz_m, 1.0))[:3]
        if np.any(p < lo) or np.any(p > hi):
            raise ValueError(f"cell.drop_xyz_m {list(cell.drop_xyz_m)} (world) is at {np.round(p, 4).tolist()} "
                             f"in the base frame, outside the workspace box {box}")
    if cell.home_joints_rad is not None:
        q = np.asarray(cell.home_joints_rad)
        if np.any(q < np.asarray(safety.joint_min_rad)) or np.any(q > np.asarray(safety.joint_max_rad)):
            raise ValueError(f"cell.home_joints_rad {list(q)} is outside the joint limits")
        p = (forward_kinematics(q, arm.model) @ vector_to_pose(arm.tcp_offset))[:3, 3]
        if np.any(p < lo) or np.any(p > hi):
            raise ValueError(f"cell.home_joints_rad put the TCP at {np.round(p, 4).tolist()}, outside the "
                             f"workspace box {box}")


@dataclass(frozen=True)
class RealConfig:
    """Everything the real backend needs.

    Attributes:
        arm, gripper, camera: device configs.
        safety: the workspace box and speed/acceleration caps.
        calibration_path: the hand-eye calibration file (see ``envs.real.calibration``).
        tracker: the optical tracker, or ``None`` for none.
        T_world_base: 4×4 pose of the arm's base frame in the world frame (z up, table top z = 0).
        cell: the trials' drop point, home joints and tracker pose (checked against the workspace).
        execute: send motions to the hardware; ``False`` (default) is a dry run that checks, logs
            and records every command and sends none.
    """

    arm: ArmConfig
    safety: SafetyLimits
    calibration_path: Path
    gripper: GripperConfig = field(default_factory=GripperConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    tracker: TrackerConfig | None = None
    T_world_base: tuple[tuple[float, ...], ...] = tuple(tuple(r) for r in np.eye(4).tolist())
    cell: CellPoses = field(default_factory=CellPoses)
    execute: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.execute, bool):
            raise ValueError(f"execute must be True or False, got {self.execute!r}")
        object.__setattr__(self, "calibration_path", Path(self.calibration_path))
        T = check_rigid(np.asarray(self.T_world_base, dtype=np.float64), "T_world_base")
        object.__setattr__(self, "T_world_base", tuple(tuple(r) for r in T.tolist()))
        check_cell_in_workspace(self.cell, self.arm, self.safety, T)

    @property
    def gripper_host(self) -> str:
        """The gripper URCap's address (the robot's unless set)."""
        return self.gripper.host or self.arm.robot_ip

    @staticmethod
    def from_dict(data: dict, execute: bool = False, base_dir: Path | None = None) -> "RealConfig":
        """Build a config from a plain dict (a parsed file); ``execute`` comes only from the caller.

        Raises:
            ValueError: on unknown keys, missing required ones, or an ``execute`` key in ``data``.
        """
        if "execute" in data:
            raise ValueError("'execute' may not be set in a config file; pass --execute / execute=True")
        _check_keys(data, RealConfig, "config")
        parts = {"arm": ArmConfig, "safety": SafetyLimits, "gripper": GripperConfig,
                 "camera": CameraConfig, "tracker": TrackerConfig, "cell": CellPoses}
        kwargs = dict(data)
        for key in ("arm", "safety", "calibration_path"):
            if kwargs.get(key) is None:
                raise ValueError(f"config is missing the required key {key!r}")
        for key, cls in parts.items():
            if kwargs.get(key) is not None:
                kwargs[key] = _section(kwargs[key], cls, key)
        calib = Path(kwargs["calibration_path"])
        if base_dir is not None and not calib.is_absolute():
            calib = base_dir / calib
        kwargs["calibration_path"] = calib
        return RealConfig(**kwargs, execute=execute)

    @staticmethod
    def from_file(path: str | Path, execute: bool = False) -> "RealConfig":
        """Read a JSON (``.json``) or YAML (``.yaml``/``.yml``) config; relative paths are from its folder."""
        path = Path(path)
        text = path.read_text()
        if path.suffix in (".yaml", ".yml"):
            from envs.real.calibration import yaml_module

            yaml = yaml_module()
            try:
                data = yaml.safe_load(text)
            except yaml.YAMLError as err:
                raise ValueError(f"{path} is not valid YAML: {' '.join(str(err).split())}") from None
        else:
            try:
                data = json.loads(text)
            except json.JSONDecodeError as err:
                raise ValueError(f"{path} is not valid JSON: {err}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a config file must hold a mapping, got {type(data).__name__}")
        return RealConfig.from_dict(data, execute=execute, base_dir=path.parent)


def _section(data: dict, cls, where: str):
    """``cls(**data)`` for the config section ``where``; a missing required field is a ValueError
    naming it (the dataclass's own TypeError names neither the section nor the file's key)."""
    _check_keys(data, cls, where)
    required = [f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING]
    missing = [name for name in required if name not in data]
    if missing:
        raise ValueError(f"{where}: missing the required keys {missing}")
    return cls(**data)


def _check_keys(data: dict, cls, where: str) -> None:
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a mapping, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; expected some of {sorted(known)}")
