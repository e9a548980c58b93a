"""Robot contact-flow extraction throughput with the built-in backends, per stage.

Cases: simulator episodes (320x240, Panda and Kuka-WSG50; oracle_masks, oracle_pose and geometric backends), run
in this process (one core, BLAS at one thread). ``frames/s/core`` is the episode's frame count
over the pipeline's wall time (every stage, excluding the one-time description loading that
the per-process cache amortizes over a run); the per-stage rows give frames/s of each stage
alone. Baseline measured in the same run: the robot render done by trimesh ray casting
(embree when installed) on the same meshes and frames instead of the numpy z-buffer.
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks import result

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _episodes(quick: bool):
    from contactflow.sim import SimConfig, simulate_episode

    embs = ("panda",) if quick else ("panda", "kuka_wsg50")
    frames = 17 if quick else 41
    # seeds whose 41-frame episode every backend set extracts to the end (Kuka seed 3's grasp comes too
    # late for oracle_masks: no_contact, which would time a skipped run)
    seeds = {"panda": 3, "kuka_wsg50": 4}
    return [simulate_episode(SimConfig(embodiment=e, num_frames=frames, failure_rate=0.0, distractors=(0, 0)),
                             seed=seeds[e]) for e in embs]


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
    t0 = time.perf_counter()
    for t in frames:
        T = np.stack([cam.T_cam_world @ kin.link_poses[lk][t] for lk in meshes.links])
        v = np.einsum("vij,vj->vi", T[meshes.vertex_link, :3, :3], meshes.vertices) + T[meshes.vertex_link, :3, 3]
        mesh = trimesh.Trimesh(v, meshes.faces, process=False)
        tri = mesh.ray.intersects_first(np.zeros_like(dirs), dirs)
        _ = meshes.face_link[np.maximum(tri, 0)]
    del transform_points
    return time.perf_counter() - t0


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def run(quick: bool = False) -> list[dict]:
    from contactflow.extract.robot import RobotBackends, RobotExtractionConfig, extract_robot_episode
    from contactflow.extract.robot.kinematics import episode_kinematics

    out = []
    cfg = RobotExtractionConfig()
    for ep in _episodes(quick):
        T = ep.num_frames
        episode_kinematics(ep.robot, cfg.mesh_source, cfg.decimate_cell)  # load + cache the description
        for preset in ("oracle_masks",) if quick else ("oracle_masks", "oracle_pose", "geometric"):
            best = None
            for _ in range(1 if quick else 2):
                t0 = time.perf_counter()
                res = extract_robot_episode(ep, cfg, RobotBackends.preset(preset, ep))
                dt = time.perf_counter() - t0
                if best is None or dt < best[0]:
                    best = (dt, res.timings)
            dt, timings = best
            sample = list(range(0, T, max(1, T // 8)))
            ray = _raycast_render_seconds(ep, sample) / len(sample)
            ours_render = timings.get("5_render_robot", np.nan) / T
            name = f"extract[{ep.robot.embodiment},{preset},{ep.camera_stream().camera.width}x" \
                   f"{ep.camera_stream().camera.height}]"
            out.append(result(f"{name} frames/s/core", T / dt, "frames/s", "robot render by trimesh ray casting alone",
                              1.0 / ray, f"{T} frames; whole pipeline vs the ray-cast render of one frame"))
            out.append(result(f"{name} render stage", 1.0 / ours_render, "frames/s",
                              "trimesh ray casting (embree) render", 1.0 / ray, "numpy z-buffer, same meshes"))
            if preset == "oracle_masks":
                from contactflow.extract.robot.baseline import kinematics_only_flow

                t0 = time.perf_counter()
                kinematics_only_flow(ep)
                dk = time.perf_counter() - t0
                out.append(result(f"extract[{ep.robot.embodiment},kinematics_only] frames/s/core", T / dk, "frames/s",
                                  "pipeline (oracle_masks)", T / dt, "the no-perception baseline"))
            if preset != "oracle_pose":  # the mask cleaning's cost: the same episode without it, same run
                import dataclasses

                off = dataclasses.replace(cfg, mask_cleaning=None, refit_object_box=False)
                d_off = min(_timed(extract_robot_episode, ep, off, RobotBackends.preset(preset, ep))
                            for _ in range(1 if quick else 2))
                out.append(result(f"{name} frames/s/core with mask cleaning", T / dt, "frames/s",
                                  "the same pipeline without mask cleaning", T / d_off,
                                  "extract.robot.depth_filter: support / depth-edge rejection, smoothing, box refit"))
            for stage, sec in sorted(timings.items()):
                if stage in ("5_render_robot",) or sec <= 0:
                    continue
                out.append(result(f"{name} stage {stage}", T / sec, "frames/s", "whole pipeline", T / dt,
                                  f"{sec / dt:.0%} of the episode's time"))
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=1))
