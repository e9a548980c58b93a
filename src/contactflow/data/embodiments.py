"""Embodiments described by data: robot description file, finger links, opening joint, TCP.

Extraction (URDF rendering, front/back finger contact) and the simulator read these; a new
gripper is a new entry here, not a new code path. Every number below was measured in pybullet
3.2.7 on the ``pybullet_data`` models (see ``docs/sim.md``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.data import robot_descriptions, sim_hand

DRIVEN_BY = ("joints", "ee_pose")
"""How an embodiment's description is posed per frame (``EmbodimentSpec.driven_by``)."""


@dataclass(frozen=True)
class GripperSpec:
    """A parallel (or multi-finger) gripper.

    Attributes:
        finger_links: link names of the fingers (the pad link of each), in agent-label order.
        finger_labels: agent labels of the fingers, e.g. ``("gripper/left_finger", ...)``.
        opening_joints: joints that open/close the gripper (driven).
        open_width: gap between the finger pads in meters when fully open.
        closing_threshold: gripper_state above which the gripper counts as closed (0 open .. 1).
        tcp_link: link whose frame carries the tool center point.
        tcp_offset: (3,) TCP position in ``tcp_link``'s frame, meters (zero: the link origin).
        open_positions: position of each opening joint when open (rad or m).
        closed_positions: position of each opening joint when fully closed (nothing grasped).
        held_joints: ``(joint, position)`` pairs of further gripper joints held at a fixed position
            (e.g. the WSG50 finger tips).
        finger_contact_links: per finger, every link that belongs to that finger (contacts on any
            of them count as that finger's); empty = just ``finger_links[i]``.
        grip_force: force (N) or torque (N m) per opening joint when closing normally.
        closing_axis: (3,) unit axis in the TCP frame along which the fingers close.
        approach_axis: (3,) unit axis in the TCP frame that points from the hand toward the object.
        state_curve: ``(state, position)`` pairs (state increasing) for a gripper whose single
            opening joint is not linear in ``gripper_state`` (a linkage such as the Robotiq 2F-85);
            empty: linear between ``open_positions`` and ``closed_positions``.
    """

    finger_links: tuple[str, ...]
    finger_labels: tuple[str, ...]
    opening_joints: tuple[str, ...]
    open_width: float
    closing_threshold: float
    tcp_link: str
    tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    open_positions: tuple[float, ...] = ()
    closed_positions: tuple[float, ...] = ()
    held_joints: tuple[tuple[str, float], ...] = ()
    finger_contact_links: tuple[tuple[str, ...], ...] = ()
    grip_force: float = 40.0
    closing_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    approach_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    state_curve: tuple[tuple[float, float], ...] = ()

    def links_of_finger(self, i: int) -> tuple[str, ...]:
        """All link names that belong to finger ``i``."""
        if self.finger_contact_links:
            return tuple(self.finger_contact_links[i])
        return (self.finger_links[i],)

    def state_from_positions(self, positions) -> float:
        """Normalized gripper state (0 open .. 1 closed) from the opening joints' positions."""
        if not self.open_positions or not self.closed_positions:
            return 0.0
        fractions = [(q - o) / (c - o) for q, o, c in zip(positions, self.open_positions, self.closed_positions)
                     if c != o]
        value = sum(fractions) / max(len(fractions), 1)
        return float(min(max(value, 0.0), 1.0))

    def positions_for_state(self, state: float) -> tuple[float, ...]:
        """Opening-joint targets for a commanded state (0 open .. 1 closed)."""
        s = float(min(max(state, 0.0), 1.0))
        if self.state_curve:
            return (float(self.positions_for_states(np.array([s]))[0, 0]),)
        return tuple(o + s * (c - o) for o, c in zip(self.open_positions, self.closed_positions))

    def positions_for_states(self, states) -> np.ndarray:
        """(T, J) opening-joint positions for (T,) recorded states (0 open .. 1 closed)."""
        s = np.clip(np.asarray(states, np.float64).reshape(-1), 0.0, 1.0)
        if self.state_curve:
            curve = np.asarray(self.state_curve, np.float64)
            return np.interp(s, curve[:, 0], curve[:, 1])[:, None]
        o, c = np.asarray(self.open_positions, np.float64), np.asarray(self.closed_positions, np.float64)
        return o[None] + s[:, None] * (c - o)[None]


@dataclass(frozen=True)
class EmbodimentSpec:
    """A robot arm with its gripper, or a gripper alone posed by the recorded end pose (``driven_by``).

    Attributes:
        name: registry key (``"panda"``, ``"kuka_wsg50"``).
        description_file: URDF/SDF path, relative to ``pybullet_data`` when ``in_pybullet_data``.
        in_pybullet_data: whether ``description_file`` is relative to ``pybullet_data.getDataPath()``.
        arm_joints: the arm's joint names in order (the ones inverse kinematics drives).
        gripper: the gripper description.
        extra: free-form, JSON-serializable settings: ``home`` (joint name -> position),
            ``base_position`` (xyz of the base in the world), ``arm_force`` (N m per joint),
            ``position_gain`` (joint position-control gain), ``workspace_x_shift`` (m the
            simulator's placement ranges move forward, for arms that cannot reach close to the base),
            ``flange_tcp_offset`` (xyz of the TCP in the arm's flange frame, for datasets that record
            the flange, e.g. DROID's ``panda_link8``); for the simulated hand also
            ``self_collision`` (False: fingers pass each other), ``couple_fingers`` (False: the
            varied recipe's gear coupling is skipped), ``finger_half_width`` (m across the closing
            axis a near miss keeps clear), ``agent_label_prefix`` (segmentation labels of its
            links, ``hand/right/``) and ``records_hand_mesh`` (store the posed mesh per frame).
        build: for a description generated here (not a file that ships): a function returning its
            path (``data.robot_descriptions``); ``description_file`` then only names it.
        driven_by: what places the description in the world per frame: ``"joints"`` (the whole
            arm, forward kinematics of ``RobotTrack.joint_positions`` from ``T_world_base``) or
            ``"ee_pose"`` (a gripper-only description whose root follows the recorded
            ``RobotTrack.ee_pose`` times ``ee_mount``, its opening joints set from
            ``gripper_state`` by ``GripperSpec.positions_for_states``; the arm is not described,
            so rendered agent masks cover the gripper only).
        ee_mount: (4, 4) as nested tuples, the description's root in the frame of
            ``RobotTrack.ee_pose`` (the TCP); used when ``driven_by == "ee_pose"``.
    """

    name: str
    description_file: str
    in_pybullet_data: bool
    arm_joints: tuple[str, ...]
    gripper: GripperSpec
    extra: dict = field(default_factory=dict)
    build: Callable[[], str] | None = field(default=None, compare=False)
    driven_by: str = "joints"
    ee_mount: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self):
        if self.driven_by not in DRIVEN_BY:
            raise ValidationError(f"EmbodimentSpec({self.name}).driven_by", f"one of {DRIVEN_BY}",
                                  repr(self.driven_by))
        if self.driven_by == "ee_pose":
            m = np.asarray(self.ee_mount, np.float64)
            if m.shape != (4, 4) or not np.isfinite(m).all() or not np.allclose(m[3], (0, 0, 0, 1)) \
                    or not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6):
                raise ValidationError(f"EmbodimentSpec({self.name}).ee_mount", "a rigid 4x4 transform "
                                      "(nested tuples) for an ee_pose-driven embodiment", repr(self.ee_mount))

    @property
    def mount_matrix(self) -> np.ndarray:
        """(4, 4) ``T_ee_root`` of an ee_pose-driven embodiment (identity otherwise)."""
        return np.asarray(self.ee_mount, np.float64) if self.ee_mount else np.eye(4)

    @property
    def gripper_only(self) -> bool:
        """The description is the gripper alone (its masks do not cover the arm)."""
        return self.driven_by == "ee_pose"

    def resolve_path(self) -> str:
        """Absolute path of the description file."""
        if self.build is not None:
            return self.build()
        if not self.in_pybullet_data:
            return self.description_file

        import pybullet_data

        return os.path.join(pybullet_data.getDataPath(), self.description_file)

    @property
    def is_sdf(self) -> bool:
        return self.description_file.lower().endswith(".sdf")


EMBODIMENTS: dict[str, EmbodimentSpec] = {}
"""Registry of known embodiments; filled below and by ``register_embodiment``."""


def register_embodiment(spec: EmbodimentSpec) -> EmbodimentSpec:
    """Add (or replace) an embodiment in the registry and return it."""
    EMBODIMENTS[spec.name] = spec
    return spec


def get_embodiment(name: str) -> EmbodimentSpec:
    """The registered embodiment called ``name`` (ValidationError listing the known ones)."""
    if name not in EMBODIMENTS:
        raise ValidationError("embodiment", f"one of {sorted(EMBODIMENTS)}", repr(name))
    return EMBODIMENTS[name]


# Franka Emika Panda with its parallel hand. Joints 0-6 arm, 9/10 prismatic fingers
# (0 .. 0.04 m each, so the pad gap is their sum), link 11 ``panda_grasptarget`` between the pads.
PANDA = register_embodiment(EmbodimentSpec(
    name="panda",
    description_file="franka_panda/panda.urdf",
    in_pybullet_data=True,
    arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
    gripper=GripperSpec(
        finger_links=("panda_leftfinger", "panda_rightfinger"),
        finger_labels=("gripper/left_finger", "gripper/right_finger"),
        opening_joints=("panda_finger_joint1", "panda_finger_joint2"),
        open_width=0.08,
        closing_threshold=0.1,
        tcp_link="panda_grasptarget",
        open_positions=(0.04, 0.04),
        closed_positions=(0.0, 0.0),
        grip_force=40.0,
        closing_axis=(0.0, 1.0, 0.0),
        approach_axis=(0.0, 0.0, 1.0),
    ),
    extra={
        "home": {"panda_joint1": 0.0, "panda_joint2": -0.5, "panda_joint3": 0.0, "panda_joint4": -2.2,
                 "panda_joint5": 0.0, "panda_joint6": 1.7, "panda_joint7": 0.785},
        "base_position": [0.0, 0.0, 0.0],
        "arm_force": 240.0,
        "position_gain": 0.3,
        "flange_tcp_offset": [0.0, 0.0, 0.105],  # panda_link8 -> panda_grasptarget in panda.urdf
    },
))

# DROID's robot: the Franka Panda arm with a Robotiq 2F-85 on the panda_link8 flange. The
# description is generated (pybullet_data's arm + a 2F-85 from published dimensions:
# data/robot_descriptions.py says which, and what is assumed). finger_joint drives the four-bar
# linkage (0 open .. 0.804 rad pads touching); DROID's gripper_position = 1 - gap / 85 mm maps to it
# through the linkage's geometry (state_curve), not linearly.
DROID_PANDA_ROBOTIQ = register_embodiment(EmbodimentSpec(
    name="droid_panda_robotiq",
    description_file="droid_panda_robotiq.urdf (generated: data.robot_descriptions)",
    in_pybullet_data=False,
    arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
    gripper=GripperSpec(
        finger_links=("left_inner_finger_pad", "right_inner_finger_pad"),
        finger_labels=("gripper/left_finger", "gripper/right_finger"),
        opening_joints=("finger_joint",),
        open_width=robot_descriptions.ROBOTIQ_2F85_STROKE,
        closing_threshold=0.1,
        tcp_link="panda_link8",
        tcp_offset=(0.0, 0.0, robot_descriptions.FLANGE_TCP),
        open_positions=(0.0,),
        closed_positions=(robot_descriptions.closed_angle(),),
        finger_contact_links=(("left_inner_finger_pad", "left_inner_finger", "left_inner_knuckle"),
                              ("right_inner_finger_pad", "right_inner_finger", "right_inner_knuckle")),
        closing_axis=(float(np.cos(robot_descriptions.MOUNT_YAW + np.pi / 2)),
                      float(np.sin(robot_descriptions.MOUNT_YAW + np.pi / 2)), 0.0),
        approach_axis=(0.0, 0.0, 1.0),
        state_curve=robot_descriptions.state_curve(),
    ),
    extra={"flange_tcp_offset": [0.0, 0.0, robot_descriptions.FLANGE_TCP],
           "source": "generated: pybullet_data franka_panda arm + Robotiq 2F-85 from published dimensions"},
    build=robot_descriptions.droid_panda_robotiq_description,
))

# KUKA LBR iiwa 7 with a Schunk WSG50 (pybullet's kuka_with_gripper2.sdf). The fingers are
# revolute (base_left/right_finger_joint, open at -/+0.3 rad: pad gap 0.107 m; 0 rad: 0.007 m);
# the finger tips are revolute too and held at 0. The gripper's base_link z axis points from the
# flange toward the fingers; the TCP (midpoint between the pads) sits 0.21 m along it.
KUKA_WSG50 = register_embodiment(EmbodimentSpec(
    name="kuka_wsg50",
    description_file="kuka_iiwa/kuka_with_gripper2.sdf",
    in_pybullet_data=True,
    arm_joints=tuple(f"J{i}" for i in range(7)) + ("gripper_to_arm",),
    gripper=GripperSpec(
        finger_links=("left_finger_tip", "right_finger_tip"),
        finger_labels=("gripper/left_finger", "gripper/right_finger"),
        opening_joints=("base_left_finger_joint", "base_right_finger_joint"),
        open_width=0.107,
        closing_threshold=0.1,
        tcp_link="base_link",
        tcp_offset=(0.0, 0.0216, 0.21),
        open_positions=(-0.3, 0.3),
        closed_positions=(0.0, 0.0),
        held_joints=(("left_base_tip_joint", 0.0), ("right_base_tip_joint", 0.0)),
        finger_contact_links=(("left_finger", "left_finger_base", "left_finger_tip"),
                              ("right_finger", "right_finger_base", "right_finger_tip")),
        grip_force=12.0,
        closing_axis=(1.0, 0.0, 0.0),
        approach_axis=(0.0, 0.0, 1.0),
    ),
    extra={
        "home": {"J0": 0.0, "J1": 0.41, "J2": 0.0, "J3": -1.59, "J4": 0.0, "J5": 1.14, "J6": 0.0,
                 "gripper_to_arm": 0.0},
        "base_position": [-0.1, 0.0, 0.0],
        "arm_force": 300.0,
        "position_gain": 0.3,
        "workspace_x_shift": 0.1,
    },
))


# AgiBot World's G1 (A2D): a gripper-only description driven by the recorded end pose. No G1/A2D
# arm description is public; AgiBot World records each arm's end flange (state/end/*) and
# gripper (state/effector/position 0 .. 120), so the gripper alone is placed at the flange every
# frame (``driven_by="ee_pose"``; the AgiBot reader's ``arm=`` picks which arm fills the track).
# The parallel two-finger gripper is generated from assumed dimensions (data/robot_descriptions.py,
# docs/readers.md): 120 mm stroke, fingers closing along the flange y axis, TCP 0.095 m along
# the flange z axis. ``RobotTrack.ee_pose`` is the TCP; the gripper base sits 0.095 m back from it.
AGIBOT_G1 = register_embodiment(EmbodimentSpec(
    name="agibot_g1",
    description_file="agibot_g1_gripper.urdf (generated: data.robot_descriptions)",
    in_pybullet_data=False,
    arm_joints=(),
    gripper=GripperSpec(
        finger_links=("left_finger", "right_finger"),
        finger_labels=("gripper/left_finger", "gripper/right_finger"),
        opening_joints=("left_finger_joint", "right_finger_joint"),
        open_width=robot_descriptions.AGIBOT_G1_STROKE,
        closing_threshold=0.1,
        tcp_link="g1_gripper_base",
        tcp_offset=(0.0, 0.0, robot_descriptions.AGIBOT_G1_FLANGE_TCP),
        open_positions=(robot_descriptions.AGIBOT_G1_STROKE / 2,) * 2,
        closed_positions=(0.0, 0.0),
        closing_axis=(0.0, 1.0, 0.0),
        approach_axis=(0.0, 0.0, 1.0),
    ),
    extra={"flange_tcp_offset": [0.0, 0.0, robot_descriptions.AGIBOT_G1_FLANGE_TCP],
           "source": "generated: a parallel gripper of assumed dimensions (no public G1/A2D description)"},
    build=robot_descriptions.agibot_g1_gripper_description,
    driven_by="ee_pose",
    ee_mount=((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, -robot_descriptions.AGIBOT_G1_FLANGE_TCP),
              (0.0, 0.0, 0.0, 1.0)),
))


# The simulated articulated hand (data/sim_hand.py): a right hand generated here (palm box, five
# three-phalanx capsule fingers, the thumb opposed), whose floating base is six position-driven
# virtual joints (the "arm" the simulator's IK drives). Its "gripper" is every finger joint at once
# (open .. closed flexion, linear in gripper_state), closing along the palm's x axis (thumb toward
# the fingers); the TCP sits between the thumb and finger pads of the open hand, 7.2 cm out of
# the palmar side. Agents: the five fingers and the palm (hand/right/<part>), as the human
# pipeline labels its MANO hands. The recorder stores its posed mesh (``records_hand_mesh``).
SIM_HAND = register_embodiment(EmbodimentSpec(
    name="sim_hand",
    description_file="sim_hand.urdf (generated: data.sim_hand)",
    in_pybullet_data=False,
    arm_joints=sim_hand.VIRTUAL_JOINTS,
    gripper=GripperSpec(
        finger_links=tuple(links[0] for links in sim_hand.finger_links()),
        finger_labels=sim_hand.agent_labels(),
        opening_joints=sim_hand.opening_joints(),
        open_width=0.094,  # measured: thumb pad to index pad of the open hand
        closing_threshold=0.1,
        tcp_link=sim_hand.PALM_LINK,
        tcp_offset=(0.011, 0.012, 0.072),
        open_positions=sim_hand.open_positions(),
        closed_positions=sim_hand.closed_positions(),
        finger_contact_links=sim_hand.finger_links(),
        grip_force=1.5,
        closing_axis=(1.0, 0.0, 0.0),
        approach_axis=(0.0, 0.0, 1.0),
    ),
    extra={
        "home": {"hand_x": 0.35, "hand_y": 0.0, "hand_z": 0.30},
        "base_position": [0.0, 0.0, 0.0],
        "arm_force": 200.0,
        "position_gain": 0.3,
        "self_collision": False,
        "couple_fingers": False,
        # across the closing axis the finger row reaches 4.7 cm from the TCP on the pinky side (2.4
        # on the index side): a near miss keeps this clearance (a gripper pad's is 1.1 cm)
        "finger_half_width": 0.048,
        "agent_label_prefix": f"hand/{sim_hand.SIDE}/",
        "records_hand_mesh": True,
        "source": "generated: data.sim_hand (a project-built articulated hand, no downloaded description)",
    },
    build=sim_hand.sim_hand_description,
))
