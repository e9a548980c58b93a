"""Robot contact-flow extraction throughput with the built-in backends, per stage.

Cases (320x240, Panda and Kuka-WSG50; oracle_masks, oracle_pose and geometric backends), run in
this process, single-threaded (BLAS / OpenMP at one thread):

- ``clean``: the scripted pick of 41 frames, no sensor noise (the historic case);
- ``pick+noise`` / ``push+noise``: a varied pick / push (``contactflow simulate --varied``) with
  the default sensor noise (``sim.noise.DEFAULT_NOISE``), where self-calibration re-times and
  turns the camera and mask cleaning smooths noisy depth.

``frames/s/core`` is the episode's frame count over the CPU time of this process
(``time.process_time``, best of the repeats) spent in ``extract_robot_episode`` (every stage,
excluding the one-time description loading the per-process cache amortizes over a run): on a
shared machine CPU time, unlike wall time, does not count the time other jobs hold the core. The
wall-clock rate is in the note. The per-stage rows give frames/s of each stage alone (stage wall
time). Baselines measured in the same run: for the clean case, the robot render done by trimesh
ray casting (embree when installed; CPU time of all its threads) on the same meshes and frames
instead of the numpy z-buffer; for the noisy cases, the same backend set on the clean case. The
``slowest case`` rows are the goal's test (issue 15 item 8: >= 100 frames/s/core).
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks import result

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _episodes(quick: bool):
    """(case name, episode) pairs."""
    import dataclasses

    from contactflow.sim import SimConfig, simulate_episode
    from contactflow.sim.config import VARIED_TASKS
    from contactflow.sim.noise import DEFAULT_NOISE, apply_sensor_noise

    embs = ("panda",) if quick else ("panda", "kuka_wsg50")
    frames = 17 if quick else 41
    # seeds whose 41-frame episode every backend set extracts to the end (Kuka seed 3's grasp comes too
    # late for oracle_masks: no_contact, which would time a skipped run)
    seeds = {"panda": 3, "kuka_wsg50": 4}
    out = []
    for e in embs:
        out.append(("clean", simulate_episode(SimConfig(embodiment=e, num_frames=frames, failure_rate=0.0,
                                                        distractors=(0, 0)), seed=seeds[e])))
        for task in () if quick else ("pick", "push"):
            cfg = SimConfig(embodiment=e, num_frames=frames, failure_rate=0.0, distractors=(0, 0),
                            variation=dataclasses.replace(VARIED_TASKS, force_task=task))
            out.append((f"{task}+noise", apply_sensor_noise(simulate_episode(cfg, seed=2), DEFAULT_NOISE, seed=2)))
    return out


def _raycast_render_seconds(ep, frames) -> float:
    import trimesh

    from contactflow.core.transforms import transform_points
    from contactflow.extract.robot.kinematics import episode_kinematics
    from contactflow.extract.robot.render import RobotMeshes

    kin = episode_kinematics(ep.robot, "visual", 0.02)
    meshes = RobotMeshes.of(kin)
    cam = ep.camera_stream().camera
    ii, jj = np.mgrid[0:cam.height, 0:cam.width]
    dirs = np.stack([(jj - cam.cx) / cam.fx, (ii - cam.cy) / cam.fy, np.ones(ii.shape)], -1).reshape(-1, 3)
    t0 = time.process_time()  # CPU time of all this process's threads (embree may use several)
    for t in frames:
        T = np.stack([cam.T_cam_world @ kin.link_poses[lk][t] for lk in meshes.links])
        v = np.einsum("vij,vj->vi", T[meshes.vertex_link, :3, :3], meshes.vertices) + T[meshes.vertex_link, :3, 3]
        mesh = trimesh.Trimesh(v, meshes.faces, process=False)
        tri = mesh.ray.intersects_first(np.zeros_like(dirs), dirs)
        _ = meshes.face_link[np.maximum(tri, 0)]
    del transform_points
    return time.process_time() - t0


def _cpu_timed(fn, *args):
    """(CPU seconds of this process, wall seconds, result) of one call."""
    c0, t0 = time.process_time(), time.perf_counter()
    res = fn(*args)
    return time.process_time() - c0, time.perf_counter() - t0, res


def run(quick: bool = False) -> list[dict]:
    import dataclasses

    from contactflow.extract.robot import RobotBackends, RobotExtractionConfig, extract_robot_episode
    from contactflow.extract.robot.baseline import kinematics_only_flow
    from contactflow.extract.robot.kinematics import episode_kinematics

    out = []
    cfg = RobotExtractionConfig()
    worst: dict = {}
    clean: dict = {}
    for case, ep in _episodes(quick):
        T = ep.num_frames
        cam = ep.camera_stream().camera
        episode_kinematics(ep.robot, cfg.mesh_source, cfg.decimate_cell)  # load + cache the description
        ray = None
        if case == "clean":
            sample = list(range(0, T, max(1, T // 8)))
            ray = _raycast_render_seconds(ep, sample) / len(sample)
        for preset in ("oracle_masks",) if quick else ("oracle_masks", "oracle_pose", "geometric"):
            extract_robot_episode(ep, cfg, RobotBackends.preset(preset, ep))  # warm-up
            runs = [_cpu_timed(extract_robot_episode, ep, cfg, RobotBackends.preset(preset, ep))
                    for _ in range(1 if quick else 3)]
            cpu, wall, res = min(runs, key=lambda r: r[0])
            timings = res.timings
            name = f"extract[{ep.robot.embodiment},{preset},{case},{cam.width}x{cam.height}]"
            key = (ep.robot.embodiment, preset)
            worst[key] = min(worst.get(key, (np.inf, "")), (T / cpu, case))
            if ray is not None:
                clean[key] = T / cpu
                out.append(result(f"{name} frames/s/core", T / cpu, "frames/s",
                                  "robot render by trimesh ray casting alone", 1.0 / ray,
                                  f"{T} frames, CPU time; wall {T / wall:.1f} frames/s; whole pipeline vs the "
                                  "ray-cast render of one frame"))
                ours_render = timings.get("5_render_robot", np.nan) / T
                out.append(result(f"{name} render stage", 1.0 / ours_render, "frames/s",
                                  "trimesh ray casting (embree) render", 1.0 / ray,
                                  "numpy z-buffer (coverage only), same meshes; stage wall time vs CPU time"))
            else:
                out.append(result(f"{name} frames/s/core", T / cpu, "frames/s", "the same backend set, clean case",
                                  clean.get(key, np.nan), f"{T} frames, CPU time; wall {T / wall:.1f} frames/s"))
            if preset == "oracle_masks":
                dk, _, _ = _cpu_timed(kinematics_only_flow, ep)
                out.append(result(f"extract[{ep.robot.embodiment},kinematics_only,{case}] frames/s/core", T / dk,
                                  "frames/s", "pipeline (oracle_masks)", T / cpu, "the no-perception baseline"))
            if preset != "oracle_pose":  # the mask cleaning's cost: the same episode without it, same run
                off = dataclasses.replace(cfg, mask_cleaning=None, refit_object_box=False)
                d_off = min(_cpu_timed(extract_robot_episode, ep, off, RobotBackends.preset(preset, ep))[0]
                            for _ in range(1 if quick else 2))
                out.append(result(f"{name} frames/s/core with mask cleaning", T / cpu, "frames/s",
                                  "the same pipeline without mask cleaning", T / d_off,
                                  "extract.robot.depth_filter: support / depth-edge rejection, smoothing, box refit"))
            total = sum(timings.values())
            for stage, sec in sorted(timings.items()):
                if stage in ("5_render_robot",) or sec <= 0:
                    continue
                out.append(result(f"{name} stage {stage}", T / sec, "frames/s", "whole pipeline (wall)", T / wall,
                                  f"{sec / total:.0%} of the episode's stage time"))
    for (emb, preset), (fps, case) in sorted(worst.items()):
        out.append(result(f"extract[{emb},{preset}] slowest case frames/s/core", fps, "frames/s",
                          "goal (issue 15 item 8)", 100.0, f"the slowest of the cases is {case}"))
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=1))
