"""LeRobot v3 dataset I/O: reading one episode out of a shared mp4, and writing whole datasets.

Baselines measured in the same run:

- reading: decoding the shared file from its start up to the episode (what a reader without
  seeking does) versus ``VideoFrames`` seeking to the keyframe before the episode;
- writing: encoding the same RGB frames with ``contactflow.core.video.write_video`` alone (one
  file per episode, no parquet, no sidecars): the floor that video encoding sets.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from benchmarks import best_time, result
from contactflow.core.camera import Camera
from contactflow.core.video import VideoAppender
from contactflow.data.episode import CameraStream, Episode, RobotTrack
from contactflow.data.frames import VideoFrames
from contactflow.data.lerobot import write_dataset


def _frames(T: int, h: int, w: int, seed: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([np.stack([(xx + 3 * t + seed) % 256, (yy + 2 * t) % 256, np.full_like(xx, 40 * seed % 256)], -1)
                     for t in range(T)]).astype(np.uint8)


def _episode(i: int, T: int, h: int, w: int) -> Episode:
    rng = np.random.default_rng(i)
    yy, xx = np.mgrid[0:h, 0:w]
    depth = 1.0 + 0.002 * yy[None] + 0.001 * xx[None] + rng.normal(0, 0.002, (T, h, w))  # table plane + noise
    seg = np.zeros((T, h, w), np.int32)
    seg[:, h // 3: h // 2, w // 3: w // 2] = 1
    seg[:, : h // 4] = 2
    cam = CameraStream("exterior", Camera.from_fov(w, h, 60.0), _frames(T, h, w, i),
                       depth=depth.astype(np.float32), segmentation=seg,
                       segmentation_labels={1: "object/cube", 2: "robot/panda_leftfinger"})
    robot = RobotTrack("panda", "franka_panda/panda.urdf", tuple(f"j{k}" for k in range(7)), rng.normal(size=(T, 7)),
                       np.linspace(0, 1, T))
    return Episode(f"bench_{i:03d}", 10.0, "lift the cube", {"exterior": cam}, robot)


def _naive_read(path: Path, start: int, length: int) -> np.ndarray:
    import av

    out = []
    with av.open(str(path)) as container:
        for i, frame in enumerate(container.decode(container.streams.video[0])):
            if i >= start + length:
                break
            if i >= start:
                out.append(frame.to_ndarray(format="rgb24"))
    return np.stack(out)


def run(quick: bool) -> list[dict]:
    episodes, T, h, w = (6, 17, 120, 160) if quick else (20, 49, 240, 320)
    work = Path(tempfile.mkdtemp(prefix="bench_lerobot_"))
    try:
        shared = work / "shared.mp4"
        video = VideoAppender(shared, 10, w, h)
        for i in range(episodes):
            for f in _frames(T, h, w, i):
                video.append(f)
        video.close()
        start = (episodes - 1) * T
        seek = best_time(lambda: VideoFrames(shared, start, T).read_all(), repeats=3)
        naive = best_time(lambda: _naive_read(shared, start, T), repeats=2)
        np.testing.assert_array_equal(VideoFrames(shared, start, T).read_all(), _naive_read(shared, start, T))

        eps = [_episode(i, T, h, w) for i in range(3 if quick else 5)]
        from contactflow.core.video import write_video

        def write_all():
            write_dataset(work / "ds", eps, fps=10, overwrite=True)

        def encode_only():
            for k, ep in enumerate(eps):
                write_video(work / f"ep{k}.mp4", ep.cameras["exterior"].rgb.read_all(), 10)

        t_write = best_time(write_all, repeats=2)
        t_encode = best_time(encode_only, repeats=2)
        frames = len(eps) * T
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return [
        result("lerobot_read_last_episode_of_shared_mp4", seek, "s", "decode from file start", naive,
               f"{episodes} episodes x {T} frames at {w}x{h} in one h264 file (gop 2)"),
        result("lerobot_write_dataset", t_write, "s", "h264 encoding only (core.video.write_video)", t_encode,
               f"{len(eps)} episodes x {T} frames {w}x{h}, 1 camera + depth + segmentation sidecars, "
               f"{frames / t_write:.0f} frames/s"),
    ]
