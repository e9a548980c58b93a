# ruff: noqa: E501 (the URDF text)
"""A hand-made robot episode for the extraction tests: a cube on a table, a gantry "robot" made
of a hand box and two finger boxes (a small URDF with prismatic joints), a static camera, all
rendered with the extraction's own z-buffer. Kinematic only (no physics): the cube follows the
hand while the fingers hold it. Ground truth: cube-surface samples within 5 mm of a finger
while it holds the cube."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.flow import ContactFlow
from contactflow.core.transforms import invert, make_pose, transform_points
from contactflow.data.embodiments import EmbodimentSpec, GripperSpec, register_embodiment
from contactflow.data.episode import CameraStream, Episode, ObjectTrack, RobotTrack
from contactflow.geometry.zbuffer import render_depth_ids

CUBE = 0.04
FINGER = (0.02, 0.01, 0.05)  # x, y (thickness), z
HAND = (0.04, 0.12, 0.03)
TCP_BELOW_HAND = 0.03

URDF = f"""<?xml version="1.0"?>
<robot name="gantry_gripper">
  <link name="base"/>
  <link name="x_link"/><link name="y_link"/>
  <link name="hand"><visual><origin xyz="0 0 {HAND[2] / 2}"/><geometry><box size="{HAND[0]} {HAND[1]} {HAND[2]}"/></geometry></visual></link>
  <link name="left_finger"><visual><origin xyz="0 {FINGER[1] / 2} {-FINGER[2] / 2}"/><geometry><box size="{FINGER[0]} {FINGER[1]} {FINGER[2]}"/></geometry></visual></link>
  <link name="right_finger"><visual><origin xyz="0 {-FINGER[1] / 2} {-FINGER[2] / 2}"/><geometry><box size="{FINGER[0]} {FINGER[1]} {FINGER[2]}"/></geometry></visual></link>
  <link name="tcp"/>
  <joint name="jx" type="prismatic"><parent link="base"/><child link="x_link"/><axis xyz="1 0 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="jy" type="prismatic"><parent link="x_link"/><child link="y_link"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="jz" type="prismatic"><parent link="y_link"/><child link="hand"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="jl" type="prismatic"><parent link="hand"/><child link="left_finger"/><axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
  <joint name="jr" type="prismatic"><parent link="hand"/><child link="right_finger"/><axis xyz="0 -1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
  <joint name="jtcp" type="fixed"><parent link="hand"/><child link="tcp"/><origin xyz="0 0 {-TCP_BELOW_HAND}"/></joint>
</robot>
"""

JOINTS = ("jx", "jy", "jz", "jl", "jr")


def write_robot(folder: Path, name: str = "gantry") -> EmbodimentSpec:
    path = Path(folder) / f"{name}.urdf"
    path.write_text(URDF)
    return register_embodiment(EmbodimentSpec(
        name=name, description_file=str(path), in_pybullet_data=False, arm_joints=("jx", "jy", "jz"),
        gripper=GripperSpec(finger_links=("left_finger", "right_finger"),
                            finger_labels=("gripper/left_finger", "gripper/right_finger"),
                            opening_joints=("jl", "jr"), open_width=0.08, closing_threshold=0.1, tcp_link="tcp",
                            open_positions=(0.04, 0.04), closed_positions=(0.0, 0.0))))


def _box(size, T):
    import trimesh

    m = trimesh.creation.box(extents=size)
    return transform_points(T, np.asarray(m.vertices)), np.asarray(m.faces)


def _box_distance(points, T_world_box, size):
    local = transform_points(invert(T_world_box), points)
    return np.linalg.norm(np.maximum(np.abs(local) - np.asarray(size) / 2, 0), axis=1)


def trajectory(start=(0.5, 0.0), goal=(0.5, 0.12)):
    """(T, 3) hand positions, (T,) finger half-gaps, (T,) holding flags."""
    z_grasp = CUBE / 2 + TCP_BELOW_HAND
    keys = [  # (frames, hand xyz at the end, half gap at the end)
        (3, (*start, 0.22), 0.04), (6, (*start, z_grasp), 0.04), (5, (*start, z_grasp), CUBE / 2),
        (7, (*goal, z_grasp + 0.1), CUBE / 2), (4, (*goal, z_grasp), CUBE / 2), (4, (*goal, z_grasp), 0.04),
        (5, (*goal, 0.22), 0.04)]
    pos, gap = [np.array([*start, 0.22])], [0.04]
    for n, p, q in keys:
        p0, q0 = pos[-1], gap[-1]
        for k in range(1, n + 1):
            a = k / n
            pos.append(p0 + a * (np.array(p) - p0))
            gap.append(q0 + a * (q - q0))
    pos, gap = np.array(pos), np.array(gap)
    return pos, gap


def make_episode(folder: Path, name: str = "gantry", azimuth_deg: float = 35.0, width: int = 160, height: int = 120,
                 start=(0.5, 0.0), goal=(0.5, 0.12), language: str = "pick up the red cube and move it",
                 episode_id: str = "handmade-0") -> Episode:
    spec = write_robot(folder, name)
    from contactflow.geometry.description import load_robot_model

    model = load_robot_model(spec.description_file, "visual", 0.0)
    hand_pos, gap = trajectory(start, goal)
    T = len(hand_pos)
    q = np.stack([hand_pos[:, 0], hand_pos[:, 1], hand_pos[:, 2], gap, gap], 1)
    fk = model.forward_kinematics({n: q[:, i] for i, n in enumerate(JOINTS)})
    holding = gap <= CUBE / 2 + 1e-9
    # cube pose: resting until held, then rigid with the hand, then resting where released
    T_obj = np.zeros((T, 4, 4))
    current = make_pose(translation=(start[0], start[1], CUBE / 2))
    for t in range(T):
        if holding[t] and t > 0 and holding[t - 1]:
            current = fk["hand"][t] @ invert(fk["hand"][t - 1]) @ current
        T_obj[t] = current
    az = np.deg2rad(azimuth_deg)
    target = np.array([0.5, 0.06, 0.05])
    eye = target + 0.75 * np.array([np.cos(az) * np.cos(0.6), np.sin(az) * np.cos(0.6), np.sin(0.6)])
    cam = Camera.look_at(Camera.from_fov(width, height, 50).K, width, height, eye, target)
    table = _box((1.2, 1.2, 0.02), make_pose(translation=(0.5, 0.0, -0.01)))
    link_names = ["hand", "left_finger", "right_finger"]
    ids_labels = {1: "table", 2: "object/cube"} | {10 + i: f"robot/{n}" for i, n in enumerate(link_names)}
    colors = {1: (120, 120, 120), 2: (200, 30, 30), 10: (40, 40, 200), 11: (40, 200, 40), 12: (200, 200, 40)}
    rgb = np.zeros((T, height, width, 3), np.uint8)
    depth = np.zeros((T, height, width), np.float32)
    seg = np.zeros((T, height, width), np.int32)
    for t in range(T):
        parts = [(table, 1), (_box((CUBE,) * 3, T_obj[t]), 2)]
        for i, n in enumerate(link_names):
            m = model.meshes[n]
            parts.append(((transform_points(fk[n][t], m.vertices), m.faces), 10 + i))
        vs, fs, fid, nv = [], [], [], 0
        for (v, f), k in parts:
            vs.append(cam.world_to_cam(v))
            fs.append(f + nv)
            fid.append(np.full(len(f), k))
            nv += len(v)
        r = render_depth_ids(np.concatenate(vs), np.concatenate(fs), np.concatenate(fid), cam)
        seg[t] = np.maximum(r.ids, 0)
        depth[t] = np.where(np.isfinite(r.depth), r.depth, 0.0)
        for k, c in colors.items():
            rgb[t][seg[t] == k] = c
    # ground truth: cube surface samples within 5 mm of a finger while holding
    from contactflow.geometry.surface import sample_surface

    cube_v, cube_f = _box((CUBE,) * 3, np.eye(4))
    samples = sample_surface(cube_v, cube_f, 6000, seed=1)
    positions = np.stack([transform_points(T_obj[t], samples) for t in range(T)])
    visible = np.zeros((T, len(samples)), bool)
    agent = np.zeros(len(samples), np.int16)
    for t in range(T):
        if not holding[t]:
            continue
        d = np.stack([_box_distance(positions[t], fk[n][t] @ make_pose(translation=(0, s * FINGER[1] / 2, -FINGER[2] / 2)),
                                    FINGER) for n, s in (("left_finger", 1), ("right_finger", -1))])
        visible[t] = d.min(0) <= 0.005
        agent = np.where(visible[t], d.argmin(0), agent).astype(np.int16)
    gt = ContactFlow.from_tracks(positions, visible, 10.0, cam, track_agents=agent,
                                 agents=("gripper/left_finger", "gripper/right_finger"), coordinate_frame="world")
    state = (0.04 - gap) / 0.04
    stream = CameraStream("exterior", cam, rgb, depth, seg, ids_labels)
    robot = RobotTrack(name, spec.description_file, JOINTS, q, state, np.eye(4), 2 * gap,
                       fk["tcp"])
    obj = ObjectTrack("cube", T_obj, None, 1.0, 2, np.array([CUBE] * 3))
    return Episode(episode_id, 10.0, language, {"exterior": stream}, robot, {"cube": obj},
                   ground_truth={"contact_patch": gt})


# ---------------------------------------------------------------------------- runner test helpers
def ensure_registered(urdf_path: str, name: str = "gantry") -> None:
    """Register the gantry embodiment in this process (Ray workers start without it)."""
    from contactflow.data.embodiments import EMBODIMENTS

    if name not in EMBODIMENTS:
        write_robot(Path(urdf_path).parent, name)


def gantry_backends(episode):
    """Oracle backends, registering the gantry first (a picklable factory for Ray tasks)."""
    from contactflow.extract.robot import RobotBackends

    ensure_registered(episode.robot.urdf_path, episode.robot.embodiment)
    return RobotBackends.preset("oracle_masks", episode)


def raising_backends(episode):
    """Oracle backends, except that episode ``hm-1`` raises (an unexpected error mid-run)."""
    if episode.episode_id == "hm-1":
        raise RuntimeError("backend exploded on hm-1")
    return gantry_backends(episode)


def dying_backends(episode):
    """Oracle backends, except that the worker process dies on episode ``hm-1``."""
    import os

    if episode.episode_id == "hm-1":
        os._exit(3)
    return gantry_backends(episode)
