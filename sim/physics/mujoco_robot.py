"""MuJoCo world: UR5e + Robotiq 2F-85 (airo-models URDFs), table and objects.

The URDFs are read from the installed ``airo-models`` package (nothing vendored) with a
``<mujoco><compiler .../></mujoco>`` block injected so ``tool0`` and the pads survive as bodies.
The 2F-85 linkage keeps its driver joint (``finger_joint``) and its five follower joints; the
URDF's ``<mimic>`` tags become joint equality constraints (stiffened ``solref``). Arm and gripper
bodies are gravity-compensated and driven by position servos. Robot geoms do not collide with
each other (contype 2, conaffinity 1); they collide with the table and objects (contype 1,
conaffinity 3).
"""

from __future__ import annotations

import copy
import os

import numpy as np

from sim.physics.mujoco_objects import add_object, add_table, apply_contact_settings, body_pose, pose_to_pos_quat
from sim.physics.robot_config import (FINGER_CLOSED_RAD, GRIPPER_MOUNT_YAW_RAD,
                                      RobotWorldConfig, T_tool0_tcp)

ARM_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint")
GRIPPER_PREFIX = "g_"
LEFT_FINGER = ("left_inner_finger", "left_inner_finger_pad")
RIGHT_FINGER = ("right_inner_finger", "right_inner_finger_pad")
PAD_THICKNESS_M = 0.00635
# MuJoCo uses the larger friction of a contact's two geoms and Bullet their product; a low robot
# friction here (and 1.0 in pybullet) makes pad-object friction the object's own in both engines.
ROBOT_FRICTION = 0.1


def load_airo_urdf(name: str):
    """``mujoco.MjSpec`` of an airo-models URDF with visuals discarded and static bodies kept."""
    import airo_models
    import mujoco

    path = airo_models.get_urdf_path(name)
    with open(path, encoding="utf-8") as f:
        text = f.read()
    block = (f'<mujoco><compiler meshdir="{os.path.dirname(path)}" discardvisual="true" '
             'fusestatic="false" strippath="false"/></mujoco>')
    cut = text.index(">", text.index("<robot")) + 1
    return mujoco.MjSpec.from_string(text[:cut] + block + text[cut:])


def friction_of(obj) -> float:
    """Sliding friction of an object spec (``ObjectSpec.material.friction`` or ``.friction``)."""
    material = getattr(obj, "material", None)
    if material is not None and hasattr(material, "friction"):
        return float(material.friction)
    return float(obj.friction)


class MujocoRobotWorld:
    """A MuJoCo cell with the robot, the table and rigid objects.

    Args:
        config: the cell description (``config.engine`` is ignored here).
        objects: sequence of ``(object_id, spec, T_world_obj)``; ``spec`` offers
            ``collision_parts()``, ``mass_kg``, ``inertia``, ``center_of_mass`` and a friction.
    """

    def __init__(self, config: RobotWorldConfig, objects=()):
        import mujoco

        self.config = config
        self.model = _compiled_model(config, objects, self._build_spec)
        if config.sleep_at_rest:  # the robot's tree is never allowed to sleep (its sleep policy)
            self.model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
        self.data = mujoco.MjData(self.model)
        self._index_bodies(objects)
        self.object_ids = tuple(int(o[0]) for o in objects)
        self.T_world_base = config.T_world_base
        self.T_flange_tcp = T_tool0_tcp()
        mujoco.mj_forward(self.model, self.data)

    # ----------------------------------------------------------------------------- building
    def _build_spec(self, config, objects):
        spec = load_airo_urdf("ur5e")
        gripper = load_airo_urdf("robotiq_2f_85")
        for eq in gripper.equalities:
            eq.solref = [2 * config.contact.timestep_s, 1.0]
        frame = spec.body("tool0").add_frame(
            quat=[np.cos(GRIPPER_MOUNT_YAW_RAD / 2), 0.0, 0.0, np.sin(GRIPPER_MOUNT_YAW_RAD / 2)])
        spec.attach(gripper, prefix=GRIPPER_PREFIX, frame=frame)
        apply_contact_settings(spec, config.contact)
        T_world_base_link = config.T_world_base @ _rot_z4(np.pi)
        root = spec.body("base_link")
        root.pos = T_world_base_link[:3, 3]
        root.quat = [np.cos(_yaw(T_world_base_link) / 2), 0, 0, np.sin(_yaw(T_world_base_link) / 2)]
        self._configure_robot(spec, config)
        add_table(spec, config.table_size_xy, 0.0, center_xy=config.table_center_xy,
                  settings=config.contact)
        spec.add_exclude(bodyname1="base_link_inertia", bodyname2="table")
        spec.add_exclude(bodyname1="shoulder_link", bodyname2="table")
        for object_id, obj, T in objects:
            add_object(spec, f"obj{int(object_id)}", obj.collision_parts(), obj.mass_kg, obj.inertia,
                       obj.center_of_mass, T, friction_of(obj), settings=config.contact)
        for geom in spec.geoms:
            if geom.name.startswith("obj") or geom.name == "table":
                geom.contype, geom.conaffinity = 1, 3
        return spec

    def _configure_robot(self, spec, config):
        import mujoco

        robot_bodies = {b.name for b in spec.bodies} - {"world"}
        for body in spec.bodies:
            if body.name in robot_bodies:
                body.gravcomp = 1.0
        for geom in spec.geoms:
            geom.contype, geom.conaffinity = 2, 1
            geom.condim = config.contact.condim
            geom.friction = config.contact.friction(ROBOT_FRICTION)
            if geom.parent.name.endswith("inner_finger_pad"):
                geom.solref = list(config.contact.pad_solref)
                geom.solmix = config.contact.pad_solmix
        for name, kp, kd in zip(ARM_JOINTS, config.arm_kp, config.arm_kd):
            spec.joint(name).armature = 0.1
            act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_position(kp=kp, kv=kd)
        finger = GRIPPER_PREFIX + "finger_joint"
        spec.joint(finger).damping = [0.05, 0.0, 0.0]
        act = spec.add_actuator(name="gripper", target=finger, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=20.0, kv=0.5)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-1.0, 1.0]

    def _index_bodies(self, objects):
        import mujoco

        m = self.model
        name = lambda i: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i)  # noqa: E731
        self._body_name = [name(i) for i in range(m.nbody)]
        self._obj_of_body = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obj{int(o[0])}"):
                             int(o[0]) for o in objects}
        self._table_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "table")
        env = set(self._obj_of_body) | {self._table_body, 0}
        self._robot_body = np.array([i not in env for i in range(m.nbody)])
        bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, GRIPPER_PREFIX + n)  # noqa
        self._left = {bid(n) for n in LEFT_FINGER}
        self._right = {bid(n) for n in RIGHT_FINGER}
        self._pads = (bid("left_inner_finger_pad"), bid("right_inner_finger_pad"))
        self._grip_base = bid("base_link")
        jid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)  # noqa: E731
        self._arm_qadr = np.array([m.jnt_qposadr[jid(n)] for n in ARM_JOINTS])
        self._arm_vadr = np.array([m.jnt_dofadr[jid(n)] for n in ARM_JOINTS])
        self._finger_qadr = m.jnt_qposadr[jid(GRIPPER_PREFIX + "finger_joint")]
        self._mimic = [(m.jnt_qposadr[jid(GRIPPER_PREFIX + n)], k) for n, k in (
            ("left_inner_knuckle_joint", 1), ("left_inner_finger_joint", -1),
            ("right_outer_knuckle_joint", 1), ("right_inner_knuckle_joint", 1),
            ("right_inner_finger_joint", -1))]
        self._grip_act = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper")

    # ----------------------------------------------------------------------------- state
    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def arm_q(self) -> np.ndarray:
        """Arm joint angles (6,), radians."""
        return self.data.qpos[self._arm_qadr].copy()

    def arm_qd(self) -> np.ndarray:
        """Arm joint velocities (6,), rad/s."""
        return self.data.qvel[self._arm_vadr].copy()

    def reset_arm(self, q: np.ndarray, finger_rad: float = 0.0) -> None:
        """Teleport the arm to ``q`` (6,) at rest with the gripper at ``finger_rad``."""
        import mujoco

        self.data.qpos[self._arm_qadr] = q
        self.data.qpos[self._finger_qadr] = finger_rad
        for adr, k in self._mimic:
            self.data.qpos[adr] = k * finger_rad
        self.data.qvel[:] = 0.0
        self.data.ctrl[:6] = q
        self.data.ctrl[self._grip_act] = finger_rad
        mujoco.mj_forward(self.model, self.data)

    def set_arm_target(self, q: np.ndarray) -> None:
        self.data.ctrl[:6] = q

    def set_gripper_target(self, finger_rad: float, torque_nm: float) -> None:
        """Servo the driver joint towards ``finger_rad`` (0 open .. 0.8 closed) with a torque cap.

        A fully-closed target is commanded ``torque_nm / kp`` beyond the joint limit: the
        proportional servo then pushes with its full torque cap at any finger angle, as the
        2F-85 holds its set force once stalled on an object (a thin glass wall stalls it within
        0.01 rad of closed, where a servo aimed at the limit would squeeze with only ~4 N)."""
        self.model.actuator_forcerange[self._grip_act] = [-torque_nm, torque_nm]
        target = float(np.clip(finger_rad, 0.0, FINGER_CLOSED_RAD))
        if target >= FINGER_CLOSED_RAD:
            target += torque_nm / float(self.model.actuator_gainprm[self._grip_act][0])
        self.data.ctrl[self._grip_act] = target

    def finger_rad(self) -> float:
        return float(self.data.qpos[self._finger_qadr])

    def step(self, n: int = 1) -> None:
        import mujoco

        mujoco.mj_step(self.model, self.data, nstep=n)

    def simulator_warnings(self) -> dict[str, int]:
        """MuJoCo's warning counters that fired (e.g. bad accelerations, contact overflow)."""
        import mujoco

        return {mujoco.mjtWarning(i).name: int(w.number)
                for i, w in enumerate(self.data.warning) if w.number}

    def pad_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions (3,) of the left and right pad centres."""
        return tuple(self.data.xpos[b].copy() for b in self._pads)

    def pad_gap_m(self) -> float:
        """Distance between the inner faces of the two finger pads, metres."""
        left, right = self.pad_positions()
        closing = self.data.xmat[self._grip_base].reshape(3, 3)[:, 0]
        return float(abs(np.dot(left - right, closing)) - PAD_THICKNESS_M)

    def T_world_tcp(self) -> np.ndarray:
        return body_pose(self.model, self.data, "tool0") @ self.T_flange_tcp

    def object_pose(self, object_id: int) -> np.ndarray:
        """4x4 world pose of object ``object_id``."""
        if int(object_id) not in self.object_ids:
            raise KeyError(f"object {object_id} is not in the world (ids {self.object_ids})")
        return body_pose(self.model, self.data, f"obj{int(object_id)}")

    def remove_object(self, object_id: int) -> None:
        """Take an object out of the cell (e.g. after a successful grasp in a trial).

        MuJoCo models are compiled, so the body is parked far away with its collisions off and
        gravity compensated; it no longer appears in ``object_ids``.
        """
        import mujoco

        oid = int(object_id)
        if oid not in self.object_ids:
            raise KeyError(f"object {object_id} is not in the world (ids {self.object_ids})")
        m, d = self.model, self.data
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obj{oid}")
        m.geom_contype[m.geom_bodyid == body] = 0
        m.geom_conaffinity[m.geom_bodyid == body] = 0
        m.body_gravcomp[body] = 1.0
        jnt = m.body_jntadr[body]
        if jnt >= 0:
            adr, vadr = m.jnt_qposadr[jnt], m.jnt_dofadr[jnt]
            d.qpos[adr:adr + 7] = [10.0 + oid, 10.0, 1.0, 1.0, 0.0, 0.0, 0.0]
            d.qvel[vadr:vadr + 6] = 0.0
        self.object_ids = tuple(i for i in self.object_ids if i != oid)
        del self._obj_of_body[body]
        mujoco.mj_forward(m, d)

    # ----------------------------------------------------------------------------- contacts
    def _contact_pairs(self):
        if self.data.ncon == 0:
            return
        con, bodies = self.data.contact, self.model.geom_bodyid
        geoms, dist = con.geom, con.dist
        for (g1, g2), d in zip(geoms, dist):
            yield int(bodies[g1]), int(bodies[g2]), float(d)

    def robot_contact_forces(self) -> list[tuple[str, str, float]]:
        """(robot link, other body, normal force N) for every robot contact with the table or
        an object; ``mj_contactForce``'s first component is the normal force in the contact frame."""
        import mujoco

        out, f6 = [], np.zeros(6)
        if self.data.ncon == 0:
            return out
        geoms = self.data.contact.geom  # (ncon, 2), read at once: no per-contact struct wrappers
        b1s, b2s = self.model.geom_bodyid[geoms[:, 0]], self.model.geom_bodyid[geoms[:, 1]]
        r1 = self._robot_body[b1s]
        for i in np.flatnonzero(r1 != self._robot_body[b2s]):  # robot <-> table or object, in contact order
            b1, b2 = int(b1s[i]), int(b2s[i])
            mujoco.mj_contactForce(self.model, self.data, int(i), f6)
            robot, other = (b1, b2) if r1[i] else (b2, b1)
            out.append((self._body_name[robot], self._body_name[other], abs(float(f6[0]))))
        return out

    def finger_contacts(self) -> tuple[set[int], set[int]]:
        """Object ids touching the left and the right finger (inner finger or pad)."""
        left, right = set(), set()
        for b1, b2, _ in self._contact_pairs():
            for finger, other in ((b1, b2), (b2, b1)):
                if other in self._obj_of_body:
                    if finger in self._left:
                        left.add(self._obj_of_body[other])
                    elif finger in self._right:
                        right.add(self._obj_of_body[other])
        return left, right

    def objects_on_table(self) -> set[int]:
        """Ids of objects in contact with the table."""
        out = set()
        for b1, b2, _ in self._contact_pairs():
            for a, b in ((b1, b2), (b2, b1)):
                if a == self._table_body and b in self._obj_of_body:
                    out.add(self._obj_of_body[b])
        return out

    def is_gripper_body(self, link_name: str) -> bool:
        """Whether a robot link belongs to the gripper (a ``g_``-prefixed link)."""
        return link_name.startswith(GRIPPER_PREFIX)


#: The last compiled cell, ``[(key, model, specs)]``: the trials rebuild the world after every
#: attempt, and after most (the failed ones) its bodies are the same, only posed elsewhere.
_LAST_COMPILED: list = []


def _cell_key(config: RobotWorldConfig, objects) -> tuple:
    """What a compiled cell depends on besides the objects' poses. The specs themselves are
    kept alive with the cached model (see :func:`_compiled_model`), so their ``id`` stays theirs."""
    return (config, tuple((int(i), id(spec), float(spec.mass_kg), friction_of(spec)) for i, spec, _ in objects))


def _compiled_model(config: RobotWorldConfig, objects, build_spec):
    """The compiled ``MjModel`` of the cell with ``objects`` at their poses: a copy of the last one
    compiled when only the poses differ (0.01 s against 0.13-0.25 s to build and compile).

    Why it is the same model: a free body's pose enters a compiled model only as its ``body_pos``,
    ``body_quat``, ``qpos0`` and ``qpos_spring``, and through the constants ``mj_setConst``
    derives at ``qpos0`` (``body_invweight0`` and the like, the compiler's last step); every array
    equals a fresh compile's bit for bit (tests/test_robot.py). Only ``stat.meansize``, a drawing
    scale, may differ in the last bit. The cached model is never handed out, so what a world
    changes at run time (the gripper's force range, a removed object's contacts) stays in its copy.
    """
    import mujoco

    objects = list(objects)
    key = _cell_key(config, objects)
    if _LAST_COMPILED and _LAST_COMPILED[0][0] == key:
        model = copy.copy(_LAST_COMPILED[0][1])
        _pose_free_bodies(model, objects)
        mujoco.mj_setConst(model, mujoco.MjData(model))
        return model
    model = build_spec(config, objects).compile()
    _LAST_COMPILED[:] = [(key, copy.copy(model), [spec for _, spec, _ in objects])]
    return model


def _pose_free_bodies(model, objects) -> None:
    """Write each object's world pose where the compiler puts a free body's initial pose."""
    import mujoco

    for object_id, _, T in objects:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"obj{int(object_id)}")
        pos, quat = pose_to_pos_quat(T)
        model.body_pos[body], model.body_quat[body] = pos, quat
        if model.body_jntadr[body] < 0:  # welded: no joint carries its pose
            continue
        adr = model.jnt_qposadr[model.body_jntadr[body]]
        for qpos in (model.qpos0, model.qpos_spring):
            qpos[adr:adr + 3], qpos[adr + 3:adr + 7] = pos, quat


def _rot_z4(a: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


def _yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


__all__ = ["MujocoRobotWorld", "load_airo_urdf", "friction_of"]
