"""Scripted pick-and-place: an open-loop TCP trajectory planned from the settled scene (clean, or
with one controlled failure), and the success label computed from the simulator state."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from contactflow.core.transforms import pose_from_pos_quat, transform_points
from contactflow.sim.config import PhaseDurations, SimConfig
from contactflow.sim.geometry import collision_parts
from contactflow.sim.scene import TABLE_TOP_Z, Scene

UPRIGHT_TOLERANCE_DEG = 30.0
"""An object counts as upright when its initial up axis is within this angle of world up."""
FINGER_HALF_WIDTH = 0.011
"""Half the width of a finger pad across the closing axis (Panda ~2 cm, WSG50 tips ~2.2 cm), m:
a near miss and a push keep this much more clearance."""
WEAK_GRIP_FRACTION = 0.1
"""In the ``dropped`` failure the grip gives way mid-transit: from then on the fingers are driven
open with this fraction of the normal grip force, and the object slides out."""


@dataclass(frozen=True)
class Segment:
    """One phase of the trajectory: TCP position and closing-axis yaw interpolated (smoothstep)
    from start to end; gripper command interpolated linearly."""

    phase: str
    start: float
    duration: float
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    yaw0: float
    yaw1: float
    grip0: float
    grip1: float
    force: float
    tilt0: float = 0.0
    tilt1: float = 0.0


@dataclass
class Plan:
    """The whole scripted episode.

    Attributes:
        segments: phases in time order, covering ``[0, duration]``.
        failure_mode: ``"none"`` or one of ``FAILURE_MODES``.
        details: JSON-serializable parameters (grasp point, offsets, drop time ...).
        weaken_at: time (s) at which the grip relaxes (``dropped`` only), else None.
    """

    segments: list[Segment]
    failure_mode: str
    details: dict = field(default_factory=dict)
    weaken_at: float | None = None

    @property
    def duration(self) -> float:
        last = self.segments[-1]
        return last.start + last.duration

    def segment_at(self, t: float) -> Segment:
        for seg in self.segments:
            if t < seg.start + seg.duration:
                return seg
        return self.segments[-1]

    def command(self, t: float) -> tuple[np.ndarray, float, float, float, str]:
        """TCP position (3,), closing-axis yaw (rad), gripper state, grip force and phase at t
        (the approach tilt: ``tilt_at``)."""
        seg = self.segment_at(t)
        s = float(np.clip((t - seg.start) / seg.duration, 0.0, 1.0)) if seg.duration > 0 else 1.0
        smooth = s * s * (3 - 2 * s)
        pos = np.asarray(seg.p0) + (np.asarray(seg.p1) - np.asarray(seg.p0)) * smooth
        yaw = seg.yaw0 + (seg.yaw1 - seg.yaw0) * smooth
        grip = seg.grip0 + (seg.grip1 - seg.grip0) * s
        force = seg.force
        if self.weaken_at is not None and t >= self.weaken_at:
            grip, force = 0.0, WEAK_GRIP_FRACTION * seg.force
        return pos, float(yaw), float(grip), float(force), seg.phase

    def tilt_at(self, t: float) -> float:
        """Tilt (rad) of the approach axis about the closing axis at t (smoothstep like the yaw)."""
        seg = self.segment_at(t)
        s = float(np.clip((t - seg.start) / seg.duration, 0.0, 1.0)) if seg.duration > 0 else 1.0
        return float(seg.tilt0 + (seg.tilt1 - seg.tilt0) * s * s * (3 - 2 * s))


def tcp_rotation(yaw: float, approach_axis, closing_axis, tilt: float = 0.0) -> np.ndarray:
    """(3, 3) ``R_world_tcp`` with the approach axis pointing down and the closing axis horizontal
    at ``yaw`` (rad, from world x); ``tilt`` (rad) then turns the approach axis about the closing
    axis (a tilted grasp closes on the same faces)."""
    a_t, c_t = np.asarray(approach_axis, float), np.asarray(closing_axis, float)
    a_w, c_w = np.array([0.0, 0.0, -1.0]), np.array([np.cos(yaw), np.sin(yaw), 0.0])
    tool = np.stack([a_t, c_t, np.cross(a_t, c_t)], axis=1)
    world = np.stack([a_w, c_w, np.cross(a_w, c_w)], axis=1)
    R = world @ tool.T
    if tilt:
        k = c_w
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = (np.eye(3) + np.sin(tilt) * K + (1 - np.cos(tilt)) * K @ K) @ R
    return R


def closing_yaw(R_world_tcp: np.ndarray, closing_axis) -> float:
    c = R_world_tcp @ np.asarray(closing_axis, float)
    return float(np.arctan2(c[1], c[0]))


def nearest_equivalent_yaw(yaw: float, reference: float) -> float:
    """``yaw`` or ``yaw + pi`` (a parallel gripper is symmetric), whichever is closer to ``reference``,
    unwrapped next to ``reference``."""
    best = None
    for cand in (yaw, yaw + np.pi):
        d = (cand - reference + np.pi) % (2 * np.pi) - np.pi
        if best is None or abs(d) < abs(best):
            best = d
    return float(reference + best)


@dataclass(frozen=True)
class GraspGeometry:
    """Where and how to grasp the object, from its geometry at the settled pose (world frame).

    Attributes:
        center: (3,) grasp point (TCP position at the grasp), m.
        closing_dir: (3,) horizontal unit vector the fingers close along.
        side_dir: (3,) horizontal unit vector perpendicular to it.
        half_width: half extent of the object along ``closing_dir``, m.
        half_length: half extent along ``side_dir``, m.
        z_bottom: lowest point of the object, m.
        z_top: highest point, m.
    """

    center: np.ndarray
    closing_dir: np.ndarray
    side_dir: np.ndarray
    half_width: float
    half_length: float
    z_bottom: float
    z_top: float


def finger_reach(scene: Scene) -> float:
    """How far the finger geometry reaches beyond the TCP along the approach axis (m), measured
    on the robot's current (home) pose from the fingers' collision hulls."""
    import pybullet as p

    r = scene.robot
    T_tcp = r.tcp_pose()
    a_w = T_tcp[:3, :3] @ np.asarray(r.spec.gripper.approach_axis, float)
    reach = 0.0
    for links in r.finger_links:
        for link in links:
            s = p.getLinkState(r.body, link, computeForwardKinematics=1, physicsClientId=scene.client)
            T_com = pose_from_pos_quat(np.asarray(s[0]), np.asarray(s[1]))
            for part in collision_parts(scene.client, r.body, link):
                if part.triangles is None:
                    continue
                v = transform_points(T_com @ part.T_com_part, part.triangles.reshape(-1, 3))
                reach = max(reach, float(((v - T_tcp[:3, 3]) @ a_w).max()))
    return reach


def grasp_geometry(scene: Scene, tip_reach: float) -> GraspGeometry:
    """Top-down grasp across the object's narrowest horizontal side, at mid height (or 2.5 cm
    below the top for tall objects), keeping the fingertips 4 mm above the table."""
    T = scene.target.pose(scene.client)
    v = transform_points(T, np.asarray(scene.target.mesh.vertices, np.float64))
    angles = np.deg2rad(np.arange(0.0, 180.0, 1.0))
    dirs = np.stack([np.cos(angles), np.sin(angles)], 1)
    proj = v[:, :2] @ dirs.T
    widths = proj.max(0) - proj.min(0)
    k = int(np.argmin(widths))
    c = np.array([dirs[k, 0], dirs[k, 1], 0.0])
    n = np.array([-c[1], c[0], 0.0])
    pc, pn = v[:, :2] @ c[:2], v[:, :2] @ n[:2]
    mid = c * (pc.max() + pc.min()) / 2 + n * (pn.max() + pn.min()) / 2
    z_bottom, z_top = float(v[:, 2].min()), float(v[:, 2].max())
    z = max(0.5 * (z_bottom + z_top), z_top - 0.025, TABLE_TOP_Z + 0.004 + tip_reach)
    return GraspGeometry(np.array([mid[0], mid[1], z]), c, n, float(np.ptp(pc)) / 2, float(np.ptp(pn)) / 2,
                         z_bottom, z_top)


def draw_failure_mode(config: SimConfig, rng: np.random.Generator) -> str:
    """``config.force_failure_mode`` if set, else a failure with probability ``failure_rate``."""
    u = float(rng.uniform())
    pick = int(rng.integers(max(len(config.failure_modes), 1)))
    if config.force_failure_mode is not None:
        return config.force_failure_mode
    if u < config.failure_rate and config.failure_modes:
        return config.failure_modes[pick]
    return "none"


@dataclass(frozen=True)
class TaskDraw:
    """The per-episode draws of ``SimConfig.variation`` (all neutral for the default variation).

    Attributes:
        task: ``"pick"``, ``"push"`` or ``"near_miss"``.
        phase_scale: per-phase duration factors (before rescaling to the episode length).
        tilt: approach tilt about the closing axis, rad.
        release_height: object bottom above the tray floor at the release, m.
        near_miss_gap: object-to-finger-edge gap of a near miss, m.
        push_distance: push travel after first touch, m.
        side_sign: which side a near miss / push comes from (+1 / -1).
        grasp_height: the grasp point's upward offset, m.
    """

    task: str = "pick"
    phase_scale: tuple[float, ...] = ()
    tilt: float = 0.0
    release_height: float = 0.015
    near_miss_gap: float = 0.015
    push_distance: float = 0.07
    side_sign: float = 1.0
    grasp_height: float = 0.0

    def to_dict(self) -> dict:
        return {"task": self.task, "phase_scale": list(self.phase_scale), "tilt_deg": float(np.degrees(self.tilt)),
                "release_height": self.release_height, "near_miss_gap": self.near_miss_gap,
                "push_distance": self.push_distance, "side_sign": self.side_sign, "grasp_height": self.grasp_height}


def draw_task(config: SimConfig, rng: np.random.Generator) -> TaskDraw:
    """The task type and script variations of one episode (``rng``: the variation stream)."""
    v = config.variation
    pick = int(rng.integers(len(v.tasks)))
    u = rng.uniform(size=6)
    n_phases = len(PhaseDurations.__dataclass_fields__)
    scale = rng.uniform(1 - v.phase_jitter, 1 + v.phase_jitter, n_phases)

    def lerp(r, x):
        return float(r[0] + (r[1] - r[0]) * x)

    return TaskDraw(v.force_task or v.tasks[pick], tuple(float(x) for x in scale),
                    float(np.radians(lerp(v.tilt_deg, u[0]))), lerp(v.release_height, u[1]),
                    lerp(v.near_miss_gap, u[2]), lerp(v.push_distance, u[3]), 1.0 if u[4] < 0.5 else -1.0,
                    lerp(v.grasp_height, u[5]))


def jittered_phases(phases: PhaseDurations, draw: TaskDraw) -> PhaseDurations:
    """Phase durations scaled by the draw, rescaled to the same total (the episode length)."""
    if not draw.phase_scale or all(abs(x - 1.0) < 1e-12 for x in draw.phase_scale):
        return phases
    d = phases.__dict__
    new = {k: v * f for (k, v), f in zip(d.items(), draw.phase_scale)}
    total = sum(new.values())
    return PhaseDurations(**{k: v * phases.total / total for k, v in new.items()})


def plan_pick_and_place(scene: Scene, config: SimConfig, phases: PhaseDurations, failure_mode: str,
                        rng: np.random.Generator, draw: TaskDraw | None = None) -> Plan:
    """The open-loop scripted trajectory for one episode (see docs/sim.md for each mode and task)."""
    draw = draw or TaskDraw()
    phases = jittered_phases(phases, draw)
    r = scene.robot
    g = r.spec.gripper
    ws = config.workspace
    T_home = r.tcp_pose()
    home = T_home[:3, 3].copy()
    home_yaw = closing_yaw(T_home[:3, :3], g.closing_axis)
    reach = finger_reach(scene)
    grasp = grasp_geometry(scene, reach)
    yaw = nearest_equivalent_yaw(float(np.arctan2(grasp.closing_dir[1], grasp.closing_dir[0])), home_yaw)
    force = g.grip_force
    carry_z = TABLE_TOP_Z + ws.carry_height
    tray = scene.tray_center
    height_below_tcp = grasp.center[2] - grasp.z_bottom
    px, py = tray[0] + float(config.place_offset[0]), tray[1] + float(config.place_offset[1])
    place = np.array([px, py, TABLE_TOP_Z + 0.012 * ws.tray_scale / 0.5 + height_below_tcp + 0.015])
    above_tray = np.array([px, py, carry_z])
    details = {"grasp_point": grasp.center.tolist(), "grasp_yaw": yaw, "finger_reach": reach,
               "object_half_width": grasp.half_width, "object_half_length": grasp.half_length,
               "task": draw.task, "variation": draw.to_dict()}
    tilt = draw.tilt
    # a tilted finger's side edge dips by about its half width times sin(tilt): keep it off the table
    lift_for_tilt = 0.012 * abs(np.sin(tilt))
    place = place + [0, 0, draw.release_height - 0.015 + lift_for_tilt]

    target = grasp.center.copy() + [0, 0, lift_for_tilt + draw.grasp_height]
    if any(config.grasp_offset):  # a perturbed plan (contactflow.verify proposes these)
        o = config.grasp_offset
        target = target + o[0] * grasp.side_dir + o[1] * grasp.closing_dir + np.array([0.0, 0.0, o[2]])
        details["perturbed_grasp_offset"] = [float(v) for v in o]
    if any(config.place_offset):
        details["perturbed_place_offset"] = [float(v) for v in config.place_offset]
    if draw.task == "near_miss":
        # the fingers' half width across the closing axis: a pad's, or a hand's whole finger row
        half_across = float(r.spec.extra.get("finger_half_width", FINGER_HALF_WIDTH))
        offset = draw.side_sign * (grasp.half_length + half_across + draw.near_miss_gap) * grasp.side_dir
        target = target + offset
        details["grasp_offset"] = offset.tolist()
    elif failure_mode == "missed_grasp":
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        offset = sign * (grasp.half_length + 0.03) * grasp.side_dir
        target = target + offset
        details["grasp_offset"] = offset.tolist()
    pre = target + [0, 0, ws.pregrasp_height]
    lifted = np.array([target[0], target[1], carry_z])

    t = 0.0
    segs: list[Segment] = []

    def add(phase, dur, p0, p1, yaw0, yaw1, grip0, grip1, f=force, tilt0=tilt, tilt1=tilt):
        nonlocal t
        segs.append(Segment(phase, t, float(dur), tuple(map(float, p0)), tuple(map(float, p1)), float(yaw0),
                            float(yaw1), float(grip0), float(grip1), float(f), float(tilt0), float(tilt1)))
        t += float(dur)

    add("settle", phases.settle, home, home, home_yaw, home_yaw, 0, 0, tilt0=0.0, tilt1=0.0)
    weaken_at = None
    if draw.task == "push":
        # non-prehensile: the open hand comes down beside the object and its leading finger
        # slides it along the closing axis, fingertips low on the object (it slides, not tips)
        d = draw.side_sign * grasp.closing_dir
        open_half = 0.5 * r.spec.gripper.open_width
        h = grasp.z_top - grasp.z_bottom
        z_push = max(grasp.z_bottom + config.variation.push_height * h, TABLE_TOP_Z + 0.006) + reach
        center = np.array([grasp.center[0], grasp.center[1], z_push])
        start = center - d * (grasp.half_width + open_half + FINGER_HALF_WIDTH + 0.025)
        end = start + d * (0.025 + draw.push_distance)
        up = end + [0, 0, ws.pregrasp_height]
        details.update(push_start=start.tolist(), push_end=end.tolist())
        add("approach", phases.approach, home, start + [0, 0, ws.pregrasp_height], home_yaw, yaw, 0, 0, tilt0=0.0)
        add("descend", phases.descend, start + [0, 0, ws.pregrasp_height], start, yaw, yaw, 0, 0)
        add("push", phases.close + phases.lift + 0.5 * phases.transit, start, end, yaw, yaw, 0, 0)
        add("lift", 0.5 * phases.transit + phases.lower, end, up, yaw, yaw, 0, 0)
        add("retreat", phases.release + phases.retreat, up, up, yaw, yaw, 0, 0)
        return Plan(segs, "none", details, None)
    if failure_mode == "knocked_over":
        # sweep the closed hand through the object with the fingertips at 75 % of its height,
        # along the closing axis: the push acts above the center of mass and tips it over
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        d = sign * grasp.closing_dir
        h = grasp.z_top - grasp.z_bottom
        z_push = grasp.z_bottom + 0.75 * h + reach
        center = np.array([grasp.center[0], grasp.center[1], z_push])
        start = center - d * (grasp.half_width + 0.06)
        end = center + d * (grasp.half_width + 0.08)
        details.update(push_start=start.tolist(), push_end=end.tolist())
        add("approach", phases.approach, home, start + [0, 0, ws.pregrasp_height], home_yaw, yaw, 0, 1)
        add("descend", phases.descend, start + [0, 0, ws.pregrasp_height], start, yaw, yaw, 1, 1)
        add("push", 0.6 * phases.close, start, end, yaw, yaw, 1, 1)
        up = np.array([end[0], end[1], carry_z])
        add("lift", phases.lift + 0.4 * phases.close, end, up, yaw, yaw, 1, 1)
        add("transit", phases.transit, up, above_tray, yaw, yaw, 1, 1)
        add("lower", phases.lower, above_tray, place, yaw, yaw, 1, 1)
        add("release", phases.release, place, place, yaw, yaw, 1, 0)
    else:
        add("approach", phases.approach, home, pre, home_yaw, yaw, 0, 0, tilt0=0.0)
        add("descend", phases.descend, pre, target, yaw, yaw, 0, 0)
        add("close", phases.close, target, target, yaw, yaw, 0, 1)
        add("lift", phases.lift, target, lifted, yaw, yaw, 1, 1)
        transit_start = t
        add("transit", phases.transit, lifted, above_tray, yaw, yaw, 1, 1)
        if failure_mode == "dropped":
            weaken_at = transit_start + float(rng.uniform(0.15, 0.45)) * phases.transit
            details["grip_relaxes_at_s"] = weaken_at
        add("lower", phases.lower, above_tray, place, yaw, yaw, 1, 1)
        add("release", phases.release, place, place, yaw, yaw, 1, 0)
    add("retreat", phases.retreat, place, above_tray, yaw, yaw, 0, 0)
    return Plan(segs, failure_mode, details, weaken_at)


def tcp_target(plan: Plan, t: float, approach_axis, closing_axis) -> tuple[np.ndarray, float, float, str]:
    """(4, 4) ``T_world_tcp`` target, gripper state, grip force and phase at time t."""
    pos, yaw, grip, force, phase = plan.command(t)
    T = np.eye(4)
    T[:3, :3] = tcp_rotation(yaw, approach_axis, closing_axis, plan.tilt_at(t))
    T[:3, 3] = pos
    return T, grip, force, phase


def rests_upright(tilt_deg: float, symmetric_up: bool = False, face_symmetric: bool = False) -> bool:
    """Whether an object whose start-up axis is ``tilt_deg`` off vertical counts as upright: within
    ``UPRIGHT_TOLERANCE_DEG`` of 0 degrees, or of 0, 90 or 180 for a cube (``face_symmetric``);
    always for a sphere (``symmetric_up``)."""
    off = min(abs(tilt_deg - a) for a in (0.0, 90.0, 180.0)) if face_symmetric else tilt_deg
    return bool(symmetric_up or off <= UPRIGHT_TOLERANCE_DEG)


def evaluate_outcome(scene: Scene, up_axis_link: np.ndarray, held: np.ndarray, phases: list[str],
                     symmetric_up: bool, face_symmetric: bool = False) -> dict:
    """Success label from the final simulator state and the per-frame grasp history.

    Args:
        up_axis_link: (3,) the object's up direction at the start, in its link frame.
        held: (T,) bool, both fingers touched the object at frame t while it was off the table
            (see ``held_frames``).
        phases: (T,) phase name of each frame.
        symmetric_up: skip the upright check (spheres).
        face_symmetric: a cube: upright when resting on any face (tilt within the tolerance of 0,
            90 or 180 degrees).

    Returns:
        ``{"success", "in_region", "upright", "dropped", "lifted", "tilt_deg", "object_xyz"}``.
    """
    T = scene.target.pose(scene.client)
    pos = T[:3, 3]
    rel = pos - scene.tray_center
    in_region = bool(np.all(np.abs(rel[:2]) <= scene.tray_half_inner) and -0.02 < rel[2] < scene.tray_height + 0.05)
    up_now = T[:3, :3] @ up_axis_link
    tilt = float(np.degrees(np.arccos(np.clip(up_now[2], -1.0, 1.0))))
    upright = rests_upright(tilt, symmetric_up, face_symmetric)
    carrying = np.isin(np.asarray(phases), ["lift", "transit", "lower"])
    was_held = bool(np.any(held & carrying))
    # dropped: held while carrying, then lost before the release phase began
    dropped = False
    if was_held:
        first = int(np.argmax(held & carrying))
        dropped = bool(np.any(~held[first:] & carrying[first:]))
    success = in_region and upright and not dropped
    return {"success": bool(success), "in_region": in_region, "upright": upright, "dropped": dropped,
            "lifted": was_held, "tilt_deg": tilt, "object_xyz": pos.tolist()}


LIFT_CLEARANCE = 0.01
"""The object counts as held when both fingers touch it and it is this much above its start height."""


def held_frames(touching: np.ndarray, object_z: np.ndarray, start_z: float) -> np.ndarray:
    """(T,) bool: the grip holds the object and it is lifted off its start height. A two-finger
    gripper holds when both fingers touch; a hand (more than two agents, the first the thumb)
    when the thumb and at least one other finger or the palm touch.

    Args:
        touching: (T, F) per-finger contact.
        object_z: (T,) object height, m.
        start_z: height at the start, m.
    """
    touching = np.asarray(touching, bool)
    grip = touching.all(axis=1) if touching.shape[1] <= 2 else touching[:, 0] & touching[:, 1:].any(axis=1)
    return grip & (np.asarray(object_z) > start_z + LIFT_CLEARANCE)
