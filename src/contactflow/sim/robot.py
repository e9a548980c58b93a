"""A registered embodiment loaded into pybullet: joint lookup by name, IK to a TCP pose,
gripper commands, and the per-frame robot state the recorder stores."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.core.transforms import compose, make_pose, pos_quat_from_pose, pose_from_pos_quat
from contactflow.data.embodiments import EmbodimentSpec
from contactflow.sim.objects import base_com_from_link


@dataclass
class RobotState:
    """One frame of robot state.

    Attributes:
        joint_positions: (J,) positions of every movable joint, in ``SimRobot.joint_names`` order.
        gripper_state: 0 open .. 1 closed, from the opening joints.
        gripper_width: pad gap, meters (closest distance between the two fingers' geometry).
        ee_pose: (4, 4) ``T_world_tcp``.
    """

    joint_positions: np.ndarray
    gripper_state: float
    gripper_width: float
    ee_pose: np.ndarray


class SimRobot:
    """An embodiment in a pybullet client.

    Args:
        client: pybullet client id.
        spec: the embodiment description.
    """

    def __init__(self, client: int, spec: EmbodimentSpec):
        import pybullet as p

        self.client = client
        self.spec = spec
        path = spec.resolve_path()
        base = spec.extra.get("base_position", [0.0, 0.0, 0.0])
        if spec.is_sdf:
            self.body = p.loadSDF(path, physicsClientId=client)[0]
            # pybullet places bodies by their base's inertial frame; put the link frame at ``base``
            inertial = np.asarray(p.getDynamicsInfo(self.body, -1, physicsClientId=client)[3], float)
            p.resetBasePositionAndOrientation(self.body, (np.asarray(base, float) + inertial).tolist(), [0, 0, 0, 1],
                                              physicsClientId=client)
        else:
            # a hand's fingers pass each other when closing on nothing (``self_collision: False``)
            flags = p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT if spec.extra.get("self_collision", True) else 0
            self.body = p.loadURDF(path, base, [0, 0, 0, 1], useFixedBase=True, flags=flags, physicsClientId=client)
        self.link_index: dict[str, int] = {p.getBodyInfo(self.body, physicsClientId=client)[0].decode(): -1}
        self.joint_index: dict[str, int] = {}
        movable = []
        self.lower, self.upper = [], []
        for j in range(p.getNumJoints(self.body, physicsClientId=client)):
            info = p.getJointInfo(self.body, j, physicsClientId=client)
            self.joint_index[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
            if info[2] != p.JOINT_FIXED:
                movable.append(j)
                lo, hi = float(info[8]), float(info[9])
                if lo > hi:  # unlimited joint
                    lo, hi = -2 * np.pi, 2 * np.pi
                self.lower.append(lo)
                self.upper.append(hi)
        self.movable = movable
        self.joint_names = tuple(p.getJointInfo(self.body, j, physicsClientId=client)[1].decode() for j in movable)
        g = spec.gripper
        self.arm = [self._joint(n) for n in spec.arm_joints]
        self.opening = [self._joint(n) for n in g.opening_joints]
        self.held = [(self._joint(n), q) for n, q in g.held_joints]
        self.tcp_link = self._link(g.tcp_link)
        self.tcp_offset = np.asarray(g.tcp_offset, float)
        self.finger_links = [tuple(self._link(n) for n in g.links_of_finger(i)) for i in range(len(g.finger_links))]
        self.pad_links = [self._link(n) for n in g.finger_links]
        self.link_names = {i: n for n, i in self.link_index.items()}
        self.arm_force = float(spec.extra.get("arm_force", 200.0))
        self.position_gain = float(spec.extra.get("position_gain", 0.1))
        self.home = np.array([spec.extra.get("home", {}).get(self.joint_names[k], 0.0) for k in range(len(movable))])
        for joint, q_open in zip(self.opening, g.open_positions):
            self.home[self.movable.index(joint)] = q_open
        self.reset_home()

    def _joint(self, name: str) -> int:
        if name not in self.joint_index:
            raise ValidationError(f"embodiment {self.spec.name}: joint", f"one of {sorted(self.joint_index)}",
                                  repr(name), self.spec.description_file)
        return self.joint_index[name]

    def _link(self, name: str) -> int:
        if name not in self.link_index:
            raise ValidationError(f"embodiment {self.spec.name}: link", f"one of {sorted(self.link_index)}",
                                  repr(name), self.spec.description_file)
        return self.link_index[name]

    # ------------------------------------------------------------------ commands
    def reset_home(self):
        """Teleport every movable joint to the home pose (no dynamics) and hold it there."""
        import pybullet as p

        for k, j in enumerate(self.movable):
            p.resetJointState(self.body, j, float(self.home[k]), physicsClientId=self.client)
        self.command_joints(self.home[[self.movable.index(j) for j in self.arm]])
        self.command_gripper(0.0, self.spec.gripper.grip_force)

    def couple_fingers(self, max_force: float = 100.0):
        """Couple the opening joints pairwise with a gear constraint so the fingers move
        symmetrically (as the real Franka hand's do), whatever the contact forces."""
        import pybullet as p

        g = self.spec.gripper
        if not self.spec.extra.get("couple_fingers", True):  # a hand's fingers move independently
            return
        for k in range(1, len(self.opening)):
            a, b = self.opening[0], self.opening[k]
            # same-sign open positions (Panda prismatic fingers) move together with ratio -1
            ratio = -1.0 if g.open_positions[0] * g.open_positions[k] > 0 else 1.0
            c = p.createConstraint(self.body, a, self.body, b, p.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0],
                                   physicsClientId=self.client)
            p.changeConstraint(c, gearRatio=ratio, erp=0.2, maxForce=float(max_force), physicsClientId=self.client)

    def set_finger_friction(self, friction: float):
        import pybullet as p

        for links in self.finger_links:
            for link in links:
                p.changeDynamics(self.body, link, lateralFriction=float(friction), physicsClientId=self.client)

    def solve_ik(self, T_world_tcp: np.ndarray) -> np.ndarray:
        """Arm joint positions (in ``spec.arm_joints`` order) that put the TCP at ``T_world_tcp``."""
        import pybullet as p

        pos, quat = pos_quat_from_pose(compose(T_world_tcp, make_pose(translation=-self.tcp_offset)))
        # Plain damped least squares: pybullet's null-space variant (limits + rest poses) leaves
        # centimeter errors on the Panda; plain IK from the current state converges to < 1 mm.
        sol = p.calculateInverseKinematics(self.body, self.tcp_link, pos.tolist(), quat.tolist(),
                                           maxNumIterations=100, residualThreshold=1e-6,
                                           physicsClientId=self.client)
        sol = np.asarray(sol, float)
        sol = np.clip(sol, self.lower, self.upper)
        return sol[[self.movable.index(j) for j in self.arm]]

    def set_joints(self, joints: list[int], positions) -> None:
        """Teleport ``joints`` to ``positions`` (no dynamics; kinematic replay)."""
        import pybullet as p

        for j, q in zip(joints, positions):
            p.resetJointState(self.body, j, float(q), physicsClientId=self.client)

    def command_joints(self, arm_positions: np.ndarray):
        import pybullet as p

        n = len(self.arm)
        p.setJointMotorControlArray(self.body, self.arm, p.POSITION_CONTROL,
                                    targetPositions=[float(q) for q in arm_positions], forces=[self.arm_force] * n,
                                    positionGains=[self.position_gain] * n, physicsClientId=self.client)

    def command_gripper(self, state: float, force: float):
        """Drive the opening joints toward ``state`` (0 open .. 1 closed) with ``force`` per joint."""
        import pybullet as p

        targets = self.spec.gripper.positions_for_state(state)
        p.setJointMotorControlArray(self.body, self.opening, p.POSITION_CONTROL, targetPositions=list(targets),
                                    forces=[float(force)] * len(self.opening), physicsClientId=self.client)
        if self.held:
            p.setJointMotorControlArray(self.body, [j for j, _ in self.held], p.POSITION_CONTROL,
                                        targetPositions=[q for _, q in self.held],
                                        forces=[float(force)] * len(self.held), physicsClientId=self.client)

    # ------------------------------------------------------------------ state
    def link_pose(self, link: int) -> np.ndarray:
        """(4, 4) world pose of a link's URDF frame (the base: its link frame, not its inertial frame)."""
        import pybullet as p

        if link == -1:
            pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
            return compose(pose_from_pos_quat(np.asarray(pos), np.asarray(quat)),
                           base_com_from_link(self.client, self.body))
        s = p.getLinkState(self.body, link, computeForwardKinematics=1, physicsClientId=self.client)
        return pose_from_pos_quat(np.asarray(s[4]), np.asarray(s[5]))

    def tcp_pose(self) -> np.ndarray:
        return compose(self.link_pose(self.tcp_link), make_pose(translation=self.tcp_offset))

    def base_pose(self) -> np.ndarray:
        return self.link_pose(-1)

    def base_link_pose(self) -> np.ndarray:
        """(4, 4) world pose of the base link's URDF frame (forward kinematics of the description
        starts there); the same as ``base_pose``: ``link_pose(-1)`` already undoes pybullet's
        inertial-frame convention for the base."""
        return self.link_pose(-1)

    def gripper_width(self) -> float:
        """Closest distance between the two pad links' collision geometry (the pad gap), meters."""
        import pybullet as p

        best = np.inf
        a, b = self.pad_links[0], self.pad_links[1]
        for c in p.getClosestPoints(self.body, self.body, 0.5, a, b, physicsClientId=self.client):
            best = min(best, c[8])
        return float(max(best, 0.0)) if np.isfinite(best) else float("nan")

    def state(self) -> RobotState:
        import pybullet as p

        q = np.array([s[0] for s in p.getJointStates(self.body, self.movable, physicsClientId=self.client)])
        opening = [q[self.movable.index(j)] for j in self.opening]
        return RobotState(q, self.spec.gripper.state_from_positions(opening), self.gripper_width(), self.tcp_pose())
