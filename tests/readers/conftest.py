"""Tiny on-disk fixtures in the layouts of raw DROID, the DROID LeRobot port and LIBERO.

Every number the tests check is chosen here so that it can be recomputed by hand.
"""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from contactflow.core.video import write_video

T = 5
W, H = 32, 24
UUID = "TEST+abcd1234+2023-07-18-14h-04m-48s"
SERIALS = {"ext1": "11111111", "ext2": "22222222", "wrist": "33333333"}
# exterior 1: 1 m above (0.5, 0, 0), looking straight down (rotation pi about x: diag(1, -1, -1))
EXT1 = [0.5, 0.0, 1.0, np.pi, 0.0, 0.0]
EXT2 = [0.0, -0.8, 0.5, -2.0, 0.0, 0.3]
# [fx, cx, fy, cy]: four different numbers, so any other ordering gives other pixels
EXT1_INTRINSICS = [100.0, 16.0, 80.0, 12.0]
EXT2_INTRINSICS_AT_64x48 = [200.0, 32.0, 160.0, 24.0]
WRIST_INTRINSICS = [40.0, 15.5, 40.0, 11.5]


def solid_frames(n, h, w, color):
    frames = np.zeros((n, h, w, 3), np.uint8)
    frames[...] = color
    return frames


def write_droid_episode(root: Path, *, drop=None, extra=None, joints_len=T, video_frames=T, stereo=True,
                        with_intrinsics=True, success_dir=True):
    """A raw DROID episode folder; returns (folder, config kwargs)."""
    folder = root / "lab" / ("success" if success_dir else "failure") / "2023-07-18" / "Tue_Jul_18_14:04:48_2023"
    (folder / "recordings" / "MP4").mkdir(parents=True)
    meta = {"uuid": UUID, "current_task": "put the marker in the cup", "success": success_dir,
            "wrist_cam_serial": SERIALS["wrist"], "ext1_cam_serial": SERIALS["ext1"],
            "ext2_cam_serial": SERIALS["ext2"], "trajectory_length": T}
    (folder / f"metadata_{UUID}.json").write_text(json.dumps(meta))
    t = np.arange(T, dtype=np.float64)
    cartesian = np.stack([0.4 + 0.01 * t, 0.02 * t, 0.3 - 0.01 * t, np.full(T, np.pi), 0 * t, 0 * t], axis=1)
    wrist = np.stack([0.4 + 0.01 * t, 0.02 * t, 0.35 - 0.01 * t, np.full(T, np.pi), 0 * t, 0.1 * t], axis=1)
    fields = {
        "observation/robot_state/joint_positions": np.tile(np.linspace(-0.5, 0.5, 7), (joints_len, 1)),
        "observation/robot_state/gripper_position": np.array([0.0, 0.25, 0.5, 1.0, 1.004]),
        "observation/robot_state/cartesian_position": cartesian,
        f"observation/camera_extrinsics/{SERIALS['ext1']}_left": np.tile(EXT1, (T, 1)),
        f"observation/camera_extrinsics/{SERIALS['ext2']}_left": np.tile(EXT2, (T, 1)),
        f"observation/camera_extrinsics/{SERIALS['wrist']}_left": wrist,
        **(extra or {}),
    }
    with h5py.File(folder / "trajectory.h5", "w") as f:
        for key, value in fields.items():
            if key != drop:
                f.create_dataset(key, data=value)
    mp4 = folder / "recordings" / "MP4"
    write_video(mp4 / f"{SERIALS['ext1']}.mp4", solid_frames(video_frames, H, W, (200, 60, 40)), 15)
    write_video(mp4 / f"{SERIALS['wrist']}.mp4", solid_frames(video_frames, H, W, (40, 200, 60)), 15)
    if stereo:  # left half red, right half blue: the reader must keep the left
        sbs = solid_frames(video_frames, H, 2 * W, (220, 20, 20))
        sbs[:, :, W:] = (20, 20, 220)
        write_video(mp4 / f"{SERIALS['ext2']}-stereo.mp4", sbs, 15)
    else:
        write_video(mp4 / f"{SERIALS['ext2']}.mp4", solid_frames(video_frames, H, W, (220, 20, 20)), 15)
    intrinsics = root / "intrinsics.json"
    entries = {SERIALS["ext1"]: {"cameraMatrix": EXT1_INTRINSICS, "width": W, "height": H},
               SERIALS["ext2"]: {"cameraMatrix": EXT2_INTRINSICS_AT_64x48},
               SERIALS["wrist"]: WRIST_INTRINSICS}
    if not with_intrinsics:
        entries.pop(SERIALS["ext1"])
    intrinsics.write_text(json.dumps({UUID: entries}))
    return folder, {"intrinsics_path": intrinsics, "intrinsics_size": (64, 48)}


# ---------------------------------------------------------------------- LeRobot DROID port
PORT_CAMERAS = ("exterior_1_left", "exterior_2_left", "wrist_left")


def write_droid_port(root: Path, *, zero_fill_ext2=True, successful=True):
    """A one-episode LeRobot v3.0 dataset with DROID's own column names, written by hand."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for sub in ("meta/episodes/chunk-000", "data/chunk-000"):
        (root / sub).mkdir(parents=True)
    vec = lambda n: {"dtype": "float32", "shape": [n], "names": None}  # noqa: E731
    features = {k: {"dtype": "int64", "shape": [1], "names": None}
                for k in ("frame_index", "episode_index", "index", "task_index")}
    features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    features.update({"observation.state.gripper_position": vec(1), "observation.state.cartesian_position": vec(6),
                     "observation.state.joint_position": vec(7), "observation.state": vec(8),
                     "is_episode_successful": {"dtype": "bool", "shape": [1], "names": None},
                     "language_instruction": {"dtype": "string", "shape": [1], "names": None}})
    for cam in PORT_CAMERAS:
        features[f"camera_extrinsics.{cam}"] = vec(6)
        features[f"observation.images.{cam}"] = {"dtype": "video", "shape": [H, W, 3],
                                                 "names": ["height", "width", "channels"],
                                                 "info": {"video.height": H, "video.width": W}}
    info = {"codebase_version": "v3.0", "robot_type": "Franka", "fps": 15, "total_episodes": 1, "total_frames": T,
            "total_tasks": 1, "chunks_size": 1000,
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", "features": features}
    (root / "meta" / "info.json").write_text(json.dumps(info))
    pq.write_table(pa.table({"task_index": [0], "task": ["put the marker in the cup"]}), root / "meta/tasks.parquet")
    episode = {"episode_index": [0], "length": [T], "tasks": [["put the marker in the cup"]],
               "data/chunk_index": [0], "data/file_index": [0], "dataset_from_index": [0], "dataset_to_index": [T]}
    for cam in PORT_CAMERAS:
        key = f"observation.images.{cam}"
        episode.update({f"videos/{key}/chunk_index": [0], f"videos/{key}/file_index": [0],
                        f"videos/{key}/from_timestamp": [0.0], f"videos/{key}/to_timestamp": [T / 15]})
        (root / "videos" / key / "chunk-000").mkdir(parents=True)
        write_video(root / "videos" / key / "chunk-000" / "file-000.mp4", solid_frames(T, H, W, (90, 90, 90)), 15)
    pq.write_table(pa.table(episode), root / "meta/episodes/chunk-000/file-000.parquet")
    t = np.arange(T, dtype=np.float32)
    cartesian = np.stack([0.4 + 0.01 * t, 0.02 * t, 0.3 - 0.01 * t, np.full(T, np.pi), 0 * t, 0 * t], 1)
    fixed = lambda v: pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(v, np.float32).reshape(-1)),  # noqa: E731
                                                         np.asarray(v).shape[1])
    ext2 = np.zeros((T, 6)) if zero_fill_ext2 else np.tile(EXT2, (T, 1))
    data = {"timestamp": pa.array(t / 15), "frame_index": pa.array(np.arange(T)), "episode_index": pa.array([0] * T),
            "index": pa.array(np.arange(T)), "task_index": pa.array([0] * T),
            "observation.state.gripper_position": fixed(np.linspace(0, 1, T)[:, None]),
            "observation.state.cartesian_position": fixed(cartesian),
            "observation.state.joint_position": fixed(np.tile(np.linspace(-0.5, 0.5, 7), (T, 1))),
            "observation.state": fixed(np.zeros((T, 8))),
            "is_episode_successful": pa.array([successful] * T),
            "language_instruction": pa.array(["put the marker in the cup"] * T),
            "camera_extrinsics.exterior_1_left": fixed(np.tile(EXT1, (T, 1))),
            "camera_extrinsics.exterior_2_left": fixed(ext2),
            "camera_extrinsics.wrist_left": fixed(np.tile([0.4, 0.0, 0.35, np.pi, 0, 0], (T, 1)))}
    pq.write_table(pa.table(data), root / "data/chunk-000/file-000.parquet")
    intrinsics = root.parent / "port_intrinsics.json"
    intrinsics.write_text(json.dumps({"*": {cam: {"cameraMatrix": EXT1_INTRINSICS, "width": W, "height": H}
                                            for cam in PORT_CAMERAS}}))
    return root, intrinsics


# ---------------------------------------------------------------------- LIBERO
LIBERO_HW = 16
LIBERO_T = 4


def libero_image(t: int, seed: int) -> np.ndarray:
    """(16, 16, 3) uint8 where every row has its own value: a flip is unmistakable."""
    img = np.zeros((LIBERO_HW, LIBERO_HW, 3), np.uint8)
    img[..., 0] = np.arange(LIBERO_HW, dtype=np.uint8)[:, None] * 10 + t
    img[..., 1] = seed
    return img


MODEL_XML = """<mujoco model="base"><worldbody>
  <body name="robot0_base" pos="-0.66 0 0.912" quat="0.7071068 0 0 0.7071068"><body name="robot0_link0"/></body>
</worldbody></mujoco>"""


def write_libero(path: Path, *, drop=None, gripper_len=LIBERO_T, convention="opengl"):
    """A LIBERO-layout HDF5 with 2 demos of 4 frames of 16x16 images."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["problem_info"] = json.dumps({"problem_name": "libero_tabletop_manipulation",
                                                 "language_instruction": "put the bowl on the plate"})
        data.attrs["env_args"] = json.dumps({"env_name": "Libero_Tabletop", "env_kwargs": {"control_freq": 20}})
        data.attrs["macros_image_convention"] = convention
        for d in range(2):
            g = data.create_group(f"demo_{d}")
            obs = g.create_group("obs")
            t = np.arange(LIBERO_T, dtype=np.float64)
            fields = {
                "obs/agentview_rgb": np.stack([libero_image(i, 1 + d) for i in range(LIBERO_T)]),
                "obs/eye_in_hand_rgb": np.stack([libero_image(i, 100 + d) for i in range(LIBERO_T)]),
                "obs/joint_states": np.tile(np.linspace(0, 0.6, 7), (LIBERO_T, 1)),
                # open (0.04, -0.04), half (0.02, -0.02), closed on a 1 cm object, fully closed
                "obs/gripper_states": np.array([[0.04, -0.04], [0.02, -0.02], [0.005, -0.005], [0.0, 0.0]])[
                    :gripper_len],
                "obs/ee_states": np.stack([0.1 * t, 0 * t, 1.0 + 0 * t, np.full(LIBERO_T, np.pi), 0 * t, 0 * t], 1),
                "actions": np.zeros((LIBERO_T, 7)),
                "rewards": np.array([0, 0, 0, 1], np.uint8),
                "dones": np.array([0, 0, 0, 1], np.uint8),
            }
            for key, value in fields.items():
                if key != drop:
                    g.create_dataset(key, data=value)
            g.attrs["model_file"] = MODEL_XML
            del obs
    return path


@pytest.fixture(scope="session")
def fx():
    """This module's builders and constants (test modules cannot import a conftest by name)."""
    import sys
    import types

    module = sys.modules[__name__]
    return types.SimpleNamespace(**{k: getattr(module, k) for k in dir(module) if not k.startswith("_")})
