"""Fixtures shared by the model and demo tests: a tiny LeRobot dataset of synthetic episodes built in code.

Each episode: a static 48x40 camera looking down at a table (z = 1 m away), a red square
(the object) pushed along a straight line by a gray "robot" block; the ground-truth contact
patch is the square's face touching the block, in the world frame.
"""

import numpy as np
import pytest

from contactflow.core.camera import Camera
from contactflow.core.flow import ContactFlow
from contactflow.data.episode import CameraStream, Episode

W, H, T = 64, 48, 13


def synthetic_episode(seed: int, num_frames: int = T) -> Episode:
    rng = np.random.default_rng(seed)
    cam = Camera.from_fov(W, H, 60.0)  # identity pose: world = camera frame, table at z = 1 m
    rgb = np.full((num_frames, H, W, 3), 200, np.uint8)
    seg = np.zeros((num_frames, H, W), np.int32)
    x0, y0 = rng.integers(10, 20), rng.integers(10, 20)
    vx = rng.choice([1, 2])
    frames = []
    for t in range(num_frames):
        x = x0 + vx * t
        rgb[t, y0:y0 + 6, x:x + 6] = (220, 30, 30)
        seg[t, y0:y0 + 6, x:x + 6] = 1
        rgb[t, y0:y0 + 6, max(0, x - 5):x] = (90, 90, 90)
        seg[t, y0:y0 + 6, max(0, x - 5):x] = 2
        rows = np.arange(y0, y0 + 6, dtype=np.float64)
        uv = np.stack([np.full_like(rows, x), rows], 1)
        pts = cam.unproject(uv, np.full(len(rows), 1.0))
        disp = np.tile([vx / cam.fx, 0.0, 0.0], (len(rows), 1)) if t < num_frames - 1 else np.zeros((len(rows), 3))
        frames.append(np.concatenate([pts, disp, np.full((len(rows), 1), 0.9)], 1).astype(np.float32))
    flow = ContactFlow.from_frames(frames, fps=10.0, camera=cam, agents=("gripper/left_finger",),
                                   coordinate_frame="camera").to_world()
    stream = CameraStream("exterior", cam, rgb, segmentation=seg, segmentation_labels={1: "object/cube",
                                                                                        2: "robot/panda_hand"})
    return Episode(f"syn_{seed}", 10.0, language="push the cube", cameras={"exterior": stream},
                   ground_truth={"contact_patch": flow})


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory):
    from contactflow.data.lerobot import write_dataset

    root = tmp_path_factory.mktemp("model_data") / "syn"
    write_dataset(root, [synthetic_episode(s) for s in range(2)], fps=10.0)
    return root
