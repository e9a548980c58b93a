"""Simulated frames per second at 320x240 (Panda, default phases, 8 fps recording).

Baselines measured in the same run:

- for one worker: the renderer floor, ``getCameraImage`` (ER_TINY_RENDERER, RGB + depth +
  segmentation) of the same scene at the same resolution, alone: the part of the work no
  simulator change can remove (physics, IK and ground truth come on top);
- for two workers: the one-worker rate (the ratio is the multiprocessing speedup; ~2 on two
  idle cores, less on a shared machine; it includes the workers' start-up).

On a shared machine the wall-clock ratio says little, so the CPU time is accounted too
(``resource.getrusage`` of this process and of its finished children): CPU seconds per episode
with one worker (this process, warm), the extra CPU of the two-worker run (all its CPU, this
process's and the spawned workers', beyond the episodes' own: spawned interpreters, imports,
pybullet clients, first episodes' one-time loads, sending the episodes back), and from these
the speedup two workers would give on two idle cores: ``n e1 / max((n e1 + X) / 2, ceil(n / 2)
e1)`` (e1: CPU per episode with one worker; X: the extra CPU; the work spread evenly over the
two cores, one process doing at least half the episodes). That last row is a projection from
measured CPU times, not a measurement.
"""

from __future__ import annotations

import time

from benchmarks import result


def _config():
    from contactflow.sim import SimConfig

    return SimConfig(embodiment="panda", objects=("cube_small", "lego", "duck"), width=320, height=240, fps=8.0)


def _render_floor(frames: int) -> float:
    """Frames per second of rendering alone, on a freshly built scene."""
    import numpy as np

    from contactflow.sim.cameras import draw_exterior_camera, draw_lighting, render
    from contactflow.sim.runner import client
    from contactflow.sim.scene import build_scene

    cfg = _config()
    cid = client()
    rng = np.random.default_rng(0)
    scene = build_scene(cid, cfg, rng)
    spec = draw_exterior_camera(rng, cfg.camera, cfg.width, cfg.height, scene.tray_center)
    light = draw_lighting(rng, cfg.appearance)
    render(cid, spec, light)
    t0 = time.perf_counter()
    for _ in range(frames):
        render(cid, spec, light)
    return frames / (time.perf_counter() - t0)


def _cpu(who) -> float:
    import resource

    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def _episodes_run(episodes: int, workers: int) -> dict:
    """Frames per wall second, and CPU seconds of this process and of its (joined) children."""
    import resource

    from contactflow.sim.batch import simulate_many

    p0, c0, t0 = _cpu(resource.RUSAGE_SELF), _cpu(resource.RUSAGE_CHILDREN), time.perf_counter()
    frames = sum(ep.num_frames for ep in simulate_many(_config(), episodes, seed=0, workers=workers))
    wall = time.perf_counter() - t0
    return {"fps": frames / wall, "parent_cpu": _cpu(resource.RUSAGE_SELF) - p0,
            "children_cpu": _cpu(resource.RUSAGE_CHILDREN) - c0}


def run(quick: bool = False) -> list[dict]:
    import math

    episodes = 2 if quick else 6
    floor = _render_floor(10 if quick else 40)
    one = _episodes_run(episodes, 1)
    two = _episodes_run(episodes, 2)
    note = f"{episodes} episodes of {_config().frame_count} frames, 320x240, physics 240 Hz, IK 60 Hz"
    e1 = one["parent_cpu"] / episodes
    total2 = two["children_cpu"] + two["parent_cpu"]
    extra = max(0.0, total2 - episodes * e1)
    projected = episodes * e1 / max((episodes * e1 + extra) / 2, math.ceil(episodes / 2) * e1)
    return [
        result("sim_frames_per_s_1_worker", one["fps"], "frames/s", "render-only floor (getCameraImage 320x240)",
               floor, note + "; wall clock"),
        result("sim_frames_per_s_2_workers", two["fps"], "frames/s", "1 worker", one["fps"],
               note + "; includes starting the workers; wall clock (meaningless on a loaded machine)"),
        result("sim_cpu_s_per_episode_2_workers", total2 / episodes, "s", "1 worker (in this process)", e1,
               "all CPU of the two-worker run (this process + spawned workers) per episode"),
        result("sim_extra_cpu_s_2_workers", extra, "s", "1 episode (1 worker)", e1,
               "the two-worker run's CPU beyond its episodes': worker start-up (interpreter, imports, pybullet "
               "client, first episode's one-time loads) and sending the episodes back"),
        result("sim_2_workers_projected_idle_speedup", projected, "x", "goal (issue 15 item 8)", 1.6,
               "projection from the CPU times above for two idle cores, not a measured ratio"),
    ]
