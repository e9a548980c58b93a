"""``simulate_episode(config, seed)``: one scripted episode, a pure function of its arguments;
and the per-process pybullet client it runs in."""

from __future__ import annotations

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import MissingDependencyError, ValidationError
from contactflow.data.episode import AGENT_PREFIXES, Episode
from contactflow.sim.cameras import (
    RenderSpec,
    draw_exterior_camera,
    draw_lighting,
    render,
    tiny_renderer_intrinsics,
    wrist_mount,
)
from contactflow.sim.config import SimConfig
from contactflow.sim.ground_truth import ContactRecorder
from contactflow.sim.hand import HandMeshRecorder
from contactflow.sim.recording import FrameRecorder
from contactflow.sim.scene import build_scene
from contactflow.sim.tasks import (
    TaskDraw,
    draw_failure_mode,
    draw_task,
    evaluate_outcome,
    held_frames,
    plan_pick_and_place,
    tcp_target,
)

SETTLE_STEPS = 120
"""Physics steps run before the first recorded frame so that objects come to rest."""

_CLIENT: int | None = None


def client() -> int:
    """This process's pybullet DIRECT client (created on first use; one per process)."""
    global _CLIENT
    try:
        import pybullet as p
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError("pybullet", "sim", "the built-in simulator") from exc
    if _CLIENT is None or not p.isConnected(_CLIENT):
        _CLIENT = p.connect(p.DIRECT)
    return _CLIENT


def episode_seed(base_seed: int, index: int) -> int:
    """Seed of episode ``index`` of a run seeded with ``base_seed`` (independent of worker count)."""
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, np.uint32)[0])


def _settled_scene(config: SimConfig, seed: int):
    """Build the scene of ``seed`` and let it come to rest; returns the client, the scene and the
    random streams the rest of the episode draws from (independent streams, so that e.g. a camera
    change never shifts the scene's draws)."""
    import pybullet as p

    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValidationError("seed", "an integer >= 0", repr(seed))
    cid = client()
    seq_scene, seq_camera, seq_task, seq_samples = np.random.SeedSequence(int(seed)).spawn(4)
    scene_rng, cam_rng, task_rng = (np.random.default_rng(s) for s in (seq_scene, seq_camera, seq_task))
    sample_seed = int(seq_samples.generate_state(1, np.uint32)[0])
    scene = build_scene(cid, config, scene_rng)
    if config.variation.couple_fingers:
        scene.robot.couple_fingers()
    for _ in range(SETTLE_STEPS):
        p.stepSimulation(physicsClientId=cid)
    return cid, scene, cam_rng, task_rng, sample_seed


def _plan(scene, config: SimConfig, task_rng, seed: int):
    failure_mode = draw_failure_mode(config, task_rng)
    draw = TaskDraw()
    if not config.variation.is_default:
        # a stream of its own (the default variation draws nothing: historic episodes are unchanged)
        draw = draw_task(config, np.random.default_rng([int(seed), 0x7A5C]))
        if draw.task != "pick":
            failure_mode = "none"
    return failure_mode, plan_pick_and_place(scene, config, config.episode_phases, failure_mode, task_rng, draw)


def _look_at(scene, cid) -> np.ndarray:
    """Where the exterior cameras look: above the middle of the object and the tray."""
    return (scene.target.pose(cid)[:3, 3] + scene.tray_center) / 2 + [0, 0, 0.05]


def planned_trajectory(config: SimConfig, seed: int) -> dict:
    """The scripted plan of episode ``seed`` *before* it is executed: what a policy hands over.

    Returns ``{"T_world_tcp": (T, 4, 4), "gripper": (T,), "failure_mode": str, "fps": float}``
    sampled at the recording frame times; ``simulate_episode(config, seed)`` executes exactly this
    plan (same scene, same draws), so it is the way the simulator "acts" on a verified plan.
    """
    _, scene, _, task_rng, _ = _settled_scene(config, seed)
    failure_mode, plan = _plan(scene, config, task_rng, seed)
    g = scene.robot.spec.gripper
    poses, grips = [], []
    for k in range(config.frame_count):
        T_target, grip, _, _ = tcp_target(plan, k / config.fps, g.approach_axis, g.closing_axis)
        poses.append(T_target)
        grips.append(grip)
    return {"T_world_tcp": np.stack(poses), "gripper": np.clip(np.array(grips, float), 0.0, 1.0),
            "failure_mode": failure_mode, "fps": float(config.fps)}


def planned_agent_masks(config: SimConfig, seed: int) -> np.ndarray:
    """(T, H, W) bool: the robot's pixels in the ``exterior`` camera when the plan of episode
    ``seed`` (:func:`planned_trajectory`) is replayed *kinematically*: at every recording frame the
    arm is set to the IK solution of the planned TCP pose and the fingers to the planned gripper
    command, with no physics (the objects stay where they settled).

    This is the robot silhouette a plan implies before it is executed, the control a
    silhouette-conditioned world model gets at inference. Unlike the silhouette of the executed
    episode it carries nothing of the outcome (the fingers close to the command, not onto the
    object), so verifying with it is fair. Same scene, camera and draws as ``simulate_episode``.
    """
    cid, scene, cam_rng, task_rng, _ = _settled_scene(config, seed)
    spec = draw_exterior_camera(cam_rng, config.camera, config.width, config.height, _look_at(scene, cid))
    lighting = draw_lighting(cam_rng, config.appearance)
    _, plan = _plan(scene, config, task_rng, seed)
    robot = scene.robot
    g = robot.spec.gripper
    agent_ids = [i for i, label in scene.labels.items() if label.startswith(AGENT_PREFIXES)]
    masks = []
    for k in range(config.frame_count):
        T_target, grip, _, _ = tcp_target(plan, k / config.fps, g.approach_axis, g.closing_axis)
        for _ in range(3):  # IK from the current state: a few passes converge from the previous frame
            robot.set_joints(robot.arm, robot.solve_ik(T_target))
        robot.set_joints(robot.opening, g.positions_for_state(grip))
        robot.set_joints([j for j, _ in robot.held], [q for _, q in robot.held])
        _, _, raw = render(cid, spec, lighting, True)
        masks.append(np.isin(scene.map_segmentation(raw), agent_ids))
    return np.stack(masks)


def simulate_episode(config: SimConfig, seed: int, episode_id: str | None = None) -> Episode:
    """Simulate one scripted pick-and-place episode.

    Args:
        config: the recipe.
        seed: all randomness (scene, cameras, lighting, failure mode, surface samples) derives from it.
        episode_id: id of the episode (default ``"sim_<seed>"``).

    Returns:
        An Episode with static camera ``"exterior"`` (plus ``"exterior_2"``..., ``"wrist"``,
        ``"exterior_right"``... (RGB only, ``metadata["stereo"]``) when configured), the robot
        and object tracks, ``ground_truth["contact_patch"]`` and ``["contact_points"]`` (world
        frame, finger agents), ``success`` and ``metadata``
        (``failure_mode``, ``outcome``, ``phase`` per frame, ``seed``, ``config`` ...).
    """
    import pybullet as p

    cid, scene, cam_rng, task_rng, sample_seed = _settled_scene(config, seed)

    look_at = _look_at(scene, cid)
    specs = [draw_exterior_camera(cam_rng, config.camera, config.width, config.height, look_at)
             for _ in range(config.num_exterior_cameras)]
    names = ["exterior"] + [f"exterior_{i + 2}" for i in range(config.num_exterior_cameras - 1)]
    lighting = draw_lighting(cam_rng, config.appearance)
    stereo = {}
    if config.stereo_baseline_m > 0:  # a rectified right view of every exterior camera (x right, OpenCV axes)
        shift = np.eye(4)
        shift[0, 3] = config.stereo_baseline_m
        for name, spec in list(zip(names, specs)):
            specs.append(spec.with_pose(spec.camera.T_world_cam @ shift))
            names.append(f"{name}_right")
            stereo[name] = {"right_camera": f"{name}_right", "baseline_m": float(config.stereo_baseline_m)}
    g = scene.robot.spec.gripper
    mounts = {}
    if config.wrist_camera:
        K = tiny_renderer_intrinsics(config.width, config.height, config.wrist_fov_deg)
        wrist = RenderSpec(Camera(K, config.width, config.height), config.wrist_fov_deg, 0.02, config.camera.far)
        specs.append(wrist)
        names.append("wrist")
        mounts["wrist"] = wrist_mount(g.approach_axis, g.closing_axis)

    failure_mode, plan = _plan(scene, config, task_rng, seed)
    recorder = FrameRecorder(scene, specs, names, lighting, config.record_depth, config.record_segmentation, mounts,
                             rgb_only={p["right_camera"] for p in stereo.values()})
    contacts = ContactRecorder(scene, config.contact_patch_distance, config.surface_density_per_cm2,
                               config.max_surface_points, sample_seed)
    hand_mesh = HandMeshRecorder(scene.robot) if scene.robot.spec.extra.get("records_hand_mesh") else None
    T0 = scene.target.pose(cid)
    up_axis_link = T0[:3, :3].T @ np.array([0.0, 0.0, 1.0])

    n_frames = config.frame_count
    hz = config.physics_hz
    record_steps = {int(round(k * hz / config.fps)): k for k in range(n_frames)}
    last_step = max(record_steps)
    robot = scene.robot
    control_every = max(1, int(round(hz / config.control_hz)))
    for step in range(last_step + 1):
        control = step % control_every == 0
        if control or step in record_steps:
            T_target, grip, force, phase = tcp_target(plan, step / hz, g.approach_axis, g.closing_axis)
        if step in record_steps:
            recorder.record(grip, phase)
            contacts.observe()
            if hand_mesh is not None:
                hand_mesh.record()
        if step == last_step:
            break
        if control:
            robot.command_joints(robot.solve_ik(T_target))
            robot.command_gripper(grip, force)
        p.stepSimulation(physicsClientId=cid)

    touching = contacts.touching()
    object_z = np.array([fr.T_world_object[2, 3] for fr in contacts.frames])
    held = held_frames(touching, object_z, float(T0[2, 3]))
    outcome = evaluate_outcome(scene, up_axis_link, held, recorder.phase, scene.target.spec.symmetric_up,
                               scene.target.spec.face_symmetric)
    fps = float(config.fps)
    cameras = recorder.camera_streams()
    exterior = cameras["exterior"].camera
    agents = tuple(g.finger_labels)
    ground_truth = {"contact_patch": contacts.contact_patch(fps, exterior, agents),
                    "contact_points": contacts.contact_points(fps, exterior, agents)}
    noun = scene.target.spec.noun
    metadata = {
        "source": "contactflow.sim",
        "seed": int(seed),
        "embodiment": config.embodiment,
        "object": scene.target.spec.name,
        "object_scale": scene.target.scale,
        "distractors": [d.spec.name for d in scene.distractors],
        "failure_mode": failure_mode,
        "task": plan.details.get("task", "pick"),
        "outcome": outcome,
        "phase": list(recorder.phase),
        "gripper_command": recorder.gripper_command,
        "plan": plan.details,
        "tray_center": scene.tray_center.tolist(),
        "tray_half_inner": scene.tray_half_inner,
        "lighting": {"direction": list(lighting.direction), "ambient": lighting.ambient,
                     "diffuse": lighting.diffuse, "specular": lighting.specular},
        "finger_links": [list(g.links_of_finger(i)) for i in range(len(g.finger_links))],
        "object_frame": "the frame of each object's mesh_path file (URDF: its link frame; bare mesh: the file's "
                        "coordinates times mesh_scale); poses are T_world_object",
        "config": config.to_dict(),
    }
    if stereo:
        metadata["stereo"] = stereo
    return Episode(
        episode_id=episode_id or f"sim_{int(seed)}",
        fps=fps,
        language=f"put the {noun} in the tray",
        cameras=cameras,
        robot=recorder.robot_track(),
        objects=recorder.object_tracks(),
        hands={} if hand_mesh is None else {"right": hand_mesh.hand_track()},
        ground_truth=ground_truth,
        success=outcome["success"],
        metadata=metadata,
    )
