"""pybullet world: the same UR5e + 2F-85, table and objects as ``mujoco_robot``, same interface.

The two airo-models URDFs are merged into one URDF written to a cache folder (gripper links and
joints prefixed ``g_``, mesh paths made absolute, drake-only tags dropped, tiny inertials on
massless links so pybullet does not give them 1 kg each, the pads given their real few grams).
``<mimic>`` is ignored by pybullet, so each follower joint's motor is switched off and a
``JOINT_GEAR`` constraint couples it to the driver ``g_finger_joint``. Objects are multibodies
whose convex parts are written as OBJ files; ``createCollisionShapeArray`` keeps only 16 shapes,
so parts beyond 16 go to extra links welded to the base (each carrying 1 % of the mass).
Friction anchors are on for pads and objects (removes slow creep). Bullet multiplies the two
friction coefficients of a contact (MuJoCo takes the larger).
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import xml.etree.ElementTree as ET

import numpy as np

from transcg.io import atomic_write_text
from sim.physics.mujoco_robot import (ARM_JOINTS, GRIPPER_PREFIX, LEFT_FINGER, PAD_THICKNESS_M,
                                      RIGHT_FINGER, friction_of)
from sim.physics.robot_config import (FINGER_CLOSED_RAD, GRIPPER_MOUNT_YAW_RAD, RobotWorldConfig,
                                      T_tool0_tcp)

MIMIC = (("left_inner_knuckle_joint", 1.0), ("left_inner_finger_joint", -1.0),
         ("right_outer_knuckle_joint", 1.0), ("right_inner_knuckle_joint", 1.0),
         ("right_inner_finger_joint", -1.0))
PAD_FRICTION = 1.0
OBJECT_MARGIN_M = 1e-4  # Bullet's default ~1 mm hull margin would inflate objects
_TINY = '<inertial><mass value="1e-4"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>'
_PAD = '<inertial><mass value="0.005"/><inertia ixx="6e-7" ixy="0" ixz="0" iyy="8e-7" iyz="0" izz="2e-7"/></inertial>'


def cache_dir() -> str:
    """Folder for generated URDF/OBJ files (``$TRANSCG_SIM_CACHE`` or the temp dir)."""
    root = os.environ.get("TRANSCG_SIM_CACHE", os.path.join(tempfile.gettempdir(), "transcg_sim"))
    path = os.path.join(root, "pybullet")
    os.makedirs(path, exist_ok=True)
    return path


def _atomic_write(path: str, text: str) -> None:
    """Write a cached file once (the cache key is in its name, so an existing file is current)."""
    if not os.path.exists(path):
        atomic_write_text(path, text)


def _clean_urdf(path: str) -> ET.Element:
    with open(path, encoding="utf-8") as f:
        text = f.read()
    text = re.sub(r'\sdrake:[a-z_]+="[^"]*"', "", text)
    text = re.sub(r"<drake:collision_filter_group.*?</drake:collision_filter_group>", "", text,
                  flags=re.S)
    root = ET.fromstring(text)
    folder = os.path.dirname(path)
    for mesh in root.iter("mesh"):
        mesh.set("filename", os.path.normpath(os.path.join(folder, mesh.get("filename"))))
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
        if link.find("inertial") is None:
            link.append(ET.fromstring(_PAD if link.get("name").endswith("pad") else _TINY))
    return root


def combined_urdf_path() -> str:
    """Write (once) and return the merged UR5e + 2F-85 URDF for pybullet."""
    import airo_models

    arm = _clean_urdf(airo_models.get_urdf_path("ur5e"))
    grip = _clean_urdf(airo_models.get_urdf_path("robotiq_2f_85"))
    for el in grip:
        if el.tag in ("link", "joint", "transmission"):
            el.set("name", GRIPPER_PREFIX + el.get("name"))
        if el.tag == "joint":
            for tag in ("parent", "child"):
                el.find(tag).set("link", GRIPPER_PREFIX + el.find(tag).get("link"))
            for mimic in el.findall("mimic"):
                el.remove(mimic)
        if el.tag in ("link", "joint"):
            arm.append(el)
    arm.append(ET.fromstring(
        f'<joint name="tool0-{GRIPPER_PREFIX}base" type="fixed"><parent link="tool0"/>'
        f'<child link="{GRIPPER_PREFIX}base_link"/><origin xyz="0 0 0" '
        f'rpy="0 0 {float(GRIPPER_MOUNT_YAW_RAD):.12f}"/></joint>'))
    text = ET.tostring(arm, encoding="unicode")
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = os.path.join(cache_dir(), f"ur5e_2f85_{digest}.urdf")
    _atomic_write(path, text)
    return path


def _part_obj_path(part) -> str:
    v = np.asarray(part.vertices, dtype=np.float64)
    f = np.asarray(part.faces, dtype=np.int64)
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    text = "\n".join(lines) + "\n"
    path = os.path.join(cache_dir(), f"part_{hashlib.sha1(text.encode()).hexdigest()[:16]}.obj")
    _atomic_write(path, text)
    return path


class PybulletRobotWorld:
    """A pybullet cell with the robot, the table and rigid objects (own DIRECT client).

    Args:
        config: the cell description.
        objects: sequence of ``(object_id, spec, T_world_obj)`` as for ``MujocoRobotWorld``.
    """

    def __init__(self, config: RobotWorldConfig, objects=()):
        import pybullet as p

        self.config = config
        self._p = p
        self.cid = p.connect(p.DIRECT)
        p.setPhysicsEngineParameter(fixedTimeStep=config.pybullet_timestep_s, numSolverIterations=100,
                                    physicsClientId=self.cid)
        p.setGravity(0, 0, -9.81, physicsClientId=self.cid)
        self.T_world_base = config.T_world_base
        self.T_flange_tcp = T_tool0_tcp()
        self._time = 0.0
        self._load_robot()
        self._table = self._add_table()
        self._obj = {}  # body id -> (object id, T_com_obj)
        for object_id, obj, T in objects:
            self._add_object(int(object_id), obj, np.asarray(T, dtype=np.float64))
        self.object_ids = tuple(int(o[0]) for o in objects)
        self._body_of = {oid: b for b, (oid, _) in self._obj.items()}

    def __del__(self):
        try:
            self._p.disconnect(physicsClientId=self.cid)
        except Exception:  # noqa: BLE001 - interpreter shutdown or already closed
            pass

    # ----------------------------------------------------------------------------- building
    def _load_robot(self):
        p, cid = self._p, self.cid
        from scipy.spatial.transform import Rotation

        T = self.T_world_base @ np.diag([-1.0, -1.0, 1.0, 1.0])  # base_link = base rotated pi
        quat = Rotation.from_matrix(T[:3, :3]).as_quat()
        self.robot = p.loadURDF(combined_urdf_path(), T[:3, 3].tolist(), quat.tolist(),
                                useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                                physicsClientId=cid)
        n = p.getNumJoints(self.robot, physicsClientId=cid)
        info = [p.getJointInfo(self.robot, j, physicsClientId=cid) for j in range(n)]
        self._joint = {i[1].decode(): i[0] for i in info}
        self._link = {i[12].decode(): i[0] for i in info}
        self._link_name = {i[0]: i[12].decode() for i in info}
        self._link_name[-1] = "base_link"
        self._arm = [self._joint[j] for j in ARM_JOINTS]
        self._finger = self._joint[GRIPPER_PREFIX + "finger_joint"]
        for j in range(n):
            p.setJointMotorControl2(self.robot, j, p.VELOCITY_CONTROL, force=0, physicsClientId=cid)
        for name, mult in MIMIC:
            child = self._joint[GRIPPER_PREFIX + name]
            c = p.createConstraint(self.robot, self._finger, self.robot, child, p.JOINT_GEAR,
                                   [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=cid)
            p.changeConstraint(c, gearRatio=-mult, maxForce=1000, erp=0.8, physicsClientId=cid)
        self._pads = (self._link[GRIPPER_PREFIX + "left_inner_finger_pad"],
                      self._link[GRIPPER_PREFIX + "right_inner_finger_pad"])
        self._left = {self._link[GRIPPER_PREFIX + n] for n in LEFT_FINGER}
        self._right = {self._link[GRIPPER_PREFIX + n] for n in RIGHT_FINGER}
        for link in self._pads + tuple(self._left | self._right):
            p.changeDynamics(self.robot, link, lateralFriction=PAD_FRICTION, frictionAnchor=1,
                             physicsClientId=cid)
        self._grip_target, self._grip_torque = 0.0, 1.0
        self._arm_target = np.zeros(6)

    def _add_table(self):
        p, cid = self._p, self.cid
        sx, sy = self.config.table_size_xy
        th = 0.05
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[sx / 2, sy / 2, th / 2],
                                       physicsClientId=cid)
        cx, cy = self.config.table_center_xy
        body = p.createMultiBody(0, shape, -1, [cx, cy, -th / 2], physicsClientId=cid)
        p.changeDynamics(body, -1, lateralFriction=self.config.contact.table_friction,
                         physicsClientId=cid)
        for link in (-1, self._link.get("base_link_inertia"), self._link.get("shoulder_link")):
            p.setCollisionFilterPair(self.robot, body, link, -1, 0, physicsClientId=cid)
        return body

    def _add_object(self, object_id: int, obj, T_world_obj: np.ndarray):
        p, cid = self._p, self.cid
        from scipy.spatial.transform import Rotation

        files = [_part_obj_path(part) for part in obj.collision_parts()]
        chunks = [files[i:i + 16] for i in range(0, len(files), 16)]
        shapes = [p.createCollisionShapeArray([p.GEOM_MESH] * len(c), fileNames=c,
                                              meshScales=[[1, 1, 1]] * len(c), physicsClientId=cid)
                  for c in chunks]
        evals, evecs = np.linalg.eigh(np.asarray(obj.inertia, dtype=np.float64))
        if np.linalg.det(evecs) < 0:
            evecs[:, 0] *= -1
        T_obj_com = np.eye(4)
        T_obj_com[:3, :3], T_obj_com[:3, 3] = evecs, np.asarray(obj.center_of_mass)
        mass, extra = float(obj.mass_kg), len(shapes) - 1
        link_mass = 0.01 * mass
        # Base frame = object frame; inertial frame = principal axes at the COM.
        q_com = Rotation.from_matrix(evecs).as_quat().tolist()
        body = p.createMultiBody(
            mass - extra * link_mass, shapes[0], -1, T_world_obj[:3, 3].tolist(),
            Rotation.from_matrix(T_world_obj[:3, :3]).as_quat().tolist(),
            baseInertialFramePosition=T_obj_com[:3, 3].tolist(), baseInertialFrameOrientation=q_com,
            linkMasses=[link_mass] * extra, linkCollisionShapeIndices=shapes[1:],
            linkVisualShapeIndices=[-1] * extra, linkPositions=[[0, 0, 0]] * extra,
            linkOrientations=[[0, 0, 0, 1]] * extra, linkInertialFramePositions=[[0, 0, 0]] * extra,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * extra, linkParentIndices=[0] * extra,
            linkJointTypes=[p.JOINT_FIXED] * extra, linkJointAxis=[[0, 0, 1]] * extra,
            physicsClientId=cid)
        scale = (mass - extra * link_mass) / mass
        for link in range(-1, extra):
            p.changeDynamics(body, link, lateralFriction=friction_of(obj), frictionAnchor=1,
                             collisionMargin=OBJECT_MARGIN_M,
                             spinningFriction=self.config.contact.torsional_friction,
                             rollingFriction=self.config.contact.rolling_friction,
                             physicsClientId=cid)
        p.changeDynamics(body, -1, localInertiaDiagonal=(evals * scale).tolist(), physicsClientId=cid)
        self._obj[body] = (object_id, T_obj_com)

    # ----------------------------------------------------------------------------- state
    @property
    def dt(self) -> float:
        return float(self.config.pybullet_timestep_s)

    @property
    def time_s(self) -> float:
        return self._time

    def arm_q(self) -> np.ndarray:
        states = self._p.getJointStates(self.robot, self._arm, physicsClientId=self.cid)
        return np.array([s[0] for s in states])

    def arm_qd(self) -> np.ndarray:
        states = self._p.getJointStates(self.robot, self._arm, physicsClientId=self.cid)
        return np.array([s[1] for s in states])

    def reset_arm(self, q: np.ndarray, finger_rad: float = 0.0) -> None:
        p, cid = self._p, self.cid
        for j, v in zip(self._arm, q):
            p.resetJointState(self.robot, j, float(v), 0.0, physicsClientId=cid)
        p.resetJointState(self.robot, self._finger, finger_rad, 0.0, physicsClientId=cid)
        for name, mult in MIMIC:
            p.resetJointState(self.robot, self._joint[GRIPPER_PREFIX + name], mult * finger_rad, 0.0,
                              physicsClientId=cid)
        self._arm_target = np.asarray(q, dtype=np.float64).copy()
        self._grip_target = finger_rad
        self._apply_controls()

    def set_arm_target(self, q: np.ndarray) -> None:
        self._arm_target = np.asarray(q, dtype=np.float64).copy()

    def set_gripper_target(self, finger_rad: float, torque_nm: float) -> None:
        self._grip_target = float(np.clip(finger_rad, 0.0, FINGER_CLOSED_RAD))
        self._grip_torque = float(torque_nm)

    def finger_rad(self) -> float:
        return float(self._p.getJointState(self.robot, self._finger, physicsClientId=self.cid)[0])

    def _apply_controls(self) -> None:
        p, cid = self._p, self.cid
        p.setJointMotorControlArray(self.robot, self._arm, p.POSITION_CONTROL,
                                    targetPositions=self._arm_target.tolist(),
                                    forces=[150.0, 150.0, 150.0, 28.0, 28.0, 28.0],
                                    positionGains=[0.3] * 6, physicsClientId=cid)
        p.setJointMotorControl2(self.robot, self._finger, p.POSITION_CONTROL,
                                targetPosition=self._grip_target, force=self._grip_torque,
                                positionGain=0.05, maxVelocity=2.0, physicsClientId=cid)

    def step(self, n: int = 1) -> None:
        self._apply_controls()
        for _ in range(n):
            self._p.stepSimulation(physicsClientId=self.cid)
        self._time += n * self.dt

    def simulator_warnings(self) -> dict[str, int]:
        """pybullet exposes no warning counters; always empty."""
        return {}

    def _link_pose(self, link: int) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        s = self._p.getLinkState(self.robot, link, computeForwardKinematics=True,
                                 physicsClientId=self.cid)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(s[5]).as_matrix()
        T[:3, 3] = s[4]
        return T

    def pad_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions (3,) of the left and right pad centres."""
        return tuple(self._link_pose(b)[:3, 3] for b in self._pads)

    def pad_gap_m(self) -> float:
        left, right = self.pad_positions()
        closing = self._link_pose(self._link[GRIPPER_PREFIX + "base_link"])[:3, 0]
        return float(abs(np.dot(left - right, closing)) - PAD_THICKNESS_M)

    def T_world_tcp(self) -> np.ndarray:
        return self._link_pose(self._link["tool0"]) @ self.T_flange_tcp

    def object_pose(self, object_id: int) -> np.ndarray:
        """4x4 world pose of the object frame (pybullet reports the COM frame)."""
        from scipy.spatial.transform import Rotation

        if int(object_id) not in self._body_of:
            raise KeyError(f"object {object_id} is not in the world (ids {self.object_ids})")
        body = self._body_of[int(object_id)]
        pos, quat = self._p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(quat).as_matrix()
        T[:3, 3] = pos
        return T @ np.linalg.inv(self._obj[body][1])

    def remove_object(self, object_id: int) -> None:
        """Take an object out of the cell; it no longer appears in ``object_ids``."""
        oid = int(object_id)
        if oid not in self._body_of:
            raise KeyError(f"object {object_id} is not in the world (ids {self.object_ids})")
        body = self._body_of.pop(oid)
        self._p.removeBody(body, physicsClientId=self.cid)
        del self._obj[body]
        self.object_ids = tuple(i for i in self.object_ids if i != oid)

    # ----------------------------------------------------------------------------- contacts
    def robot_contact_forces(self) -> list[tuple[str, str, float]]:
        """(robot link, other body, normal force N) for every robot contact point with the table
        or an object (``getContactPoints`` field 9 is the normal force of the last step)."""
        out = []
        for c in self._p.getContactPoints(bodyA=self.robot, physicsClientId=self.cid):
            if c[2] == self.robot:
                continue
            other = "table" if c[2] == self._table else f"obj{self._obj[c[2]][0]}"
            out.append((self._link_name[c[3]], other, float(c[9])))
        return out

    def finger_contacts(self) -> tuple[set[int], set[int]]:
        left, right = set(), set()
        for c in self._p.getContactPoints(bodyA=self.robot, physicsClientId=self.cid):
            if c[2] in self._obj:
                if c[3] in self._left:
                    left.add(self._obj[c[2]][0])
                elif c[3] in self._right:
                    right.add(self._obj[c[2]][0])
        return left, right

    def objects_on_table(self) -> set[int]:
        return {self._obj[c[2]][0] for c in self._p.getContactPoints(bodyA=self._table,
                                                                     physicsClientId=self.cid)
                if c[2] in self._obj}

    def is_gripper_body(self, link_name: str) -> bool:
        """Whether a robot link belongs to the gripper (a ``g_``-prefixed link)."""
        return link_name.startswith(GRIPPER_PREFIX)
