"""The hand's kinematics-only baseline (the analogue of the grippers' ``kinematics_only``): no
object perception at all. A finger is *flexed* at frame t when the mean over its joints of
``(q - q_open) / (q_closed - q_open)`` is at least ``flex_threshold``; the palmar pad vertices of
its middle and distal phalanges (``HandTrack.mesh_pads``) are then the contact, with the hand's
own motion to the next frame as displacement; otherwise nothing. This is what the hand's pose
alone (joint angles and posed mesh, as a hand-pose estimator gives) says about contact."""

from __future__ import annotations

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.data.embodiments import get_embodiment
from contactflow.data.episode import Episode
from contactflow.extract.human.mano import FINGERS

NAME = "kinematics_only"


def finger_flexion(episode: Episode) -> np.ndarray:
    """(T, 5) flexion fraction per finger (thumb .. pinky; 0 open .. 1 closed) from the robot track
    of a hand embodiment whose opening joints are its fingers' joints, three per finger."""
    if episode.robot is None:
        raise ValidationError("robot", "the hand's joint track (a sim_hand episode)", "None",
                              f"episode {episode.episode_id}")
    g = get_embodiment(episode.robot.embodiment).gripper
    n = len(g.opening_joints)
    if n % 3 or n // 3 != 5:
        raise ValidationError(f"embodiment {episode.robot.embodiment}: opening joints",
                              "15 finger joints (three per finger, thumb first)", f"{n}")
    cols = [episode.robot.joint_names.index(j) for j in g.opening_joints]
    q = np.asarray(episode.robot.joint_positions, float)[:, cols]
    o, c = np.asarray(g.open_positions, float), np.asarray(g.closed_positions, float)
    return ((q - o) / (c - o)).reshape(len(q), 5, 3).mean(axis=2)


def hand_kinematics_only_flow(episode: Episode, side: str = "right", flex_threshold: float = 0.1) -> ContactFlow:
    """The baseline's contact flow (world frame, agents ``hand/<side>/<finger>``) of a hand episode
    with a posed mesh (``HandTrack.mesh_vertices`` and ``mesh_pads``)."""
    hand = episode.hands.get(side)
    if hand is None or not hand.has_mesh or hand.mesh_pads is None:
        raise ValidationError(f"hands[{side}]", "a posed hand mesh with its pad vertices (a sim_hand episode)",
                              "none", f"episode {episode.episode_id}")
    flexed = finger_flexion(episode) >= flex_threshold
    verts = np.asarray(hand.mesh_vertices, float)
    parts, pads = np.asarray(hand.mesh_parts, np.int64), np.asarray(hand.mesh_pads, bool)
    pad_of = [np.flatnonzero(pads & (parts == f)) for f in range(5)]
    T = episode.num_frames
    frames, ids, agents = [], [], []
    for t in range(T):
        idx = np.concatenate([pad_of[f] for f in range(5) if flexed[t, f]] + [np.zeros(0, np.int64)])
        nxt = t + 1 if t + 1 < T else t
        p = verts[t, idx]
        d = verts[nxt, idx] - p
        frames.append(np.concatenate([p, d, np.ones((len(p), 1))], 1).astype(np.float32))
        ids.append(idx.astype(np.int64))
        agents.append(parts[idx].astype(np.int16))
    cam = episode.camera_stream(None).camera
    return ContactFlow.from_frames(frames, episode.fps, cam, ids, agents,
                                   agents=tuple(f"hand/{side}/{f}" for f in FINGERS), coordinate_frame="world",
                                   metadata={"source_episode": episode.episode_id, "extractor": NAME})
