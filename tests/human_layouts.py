"""Write a synthetic human demonstration in the TACO and OakInk2 on-disk layouts.

NOT files written by the upstream projects: these follow the layouts the readers document
(``contactflow.data.readers.taco`` / ``.oakink2``, taken from the datasets' READMEs and public
loaders; no real file was available). They let the tests run extraction and training on a
demonstration whose contact is known: the tiny MANO-like hand of tests/human/conftest.py grasping
and moving a box, rendered into each camera (hand tan, box blue on grey).
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial.transform import Rotation

from contactflow.core.camera import Camera
from contactflow.extract.human.mano import ManoLayer
from contactflow.extract.human.render import render_mesh

TACO_TRIPLET = "(push, spoon, box)"
TACO_SEQUENCE = "20231105_019"
OAKINK2_SEQ = "scene_01__A001++seq__0000__2023-08-01-10-00-00"
OAKINK2_OBJECT = "O02@0001@00001"


def second_camera(camera: Camera) -> Camera:
    """Another static view of the same scene (from the other side, a little higher)."""
    return Camera.look_at(camera.K, camera.width, camera.height, eye=[0.08, 0.3, 0.25], target=[0.08, 0.0, 0.0])


def render_frames(episode, mano, camera: Camera) -> np.ndarray:
    """(T, H, W, 3) uint8: the hand (tan) in front of the box (blue) in front of grey."""
    hand = episode.hands[next(iter(episode.hands))]
    obj = next(iter(episode.objects.values()))
    layer = ManoLayer(mano, flat_hand_mean=True)
    T = episode.num_frames
    verts = layer.numpy(hand.mano_pose, np.zeros((T, 10)), hand.mano_trans)["vertices"]
    box = trimesh.load(obj.mesh_path, force="mesh")
    frames = np.full((T, camera.height, camera.width, 3), 110, np.uint8)
    for t in range(T):
        bv = (obj.poses[t][:3, :3] @ np.asarray(box.vertices).T).T + obj.poses[t][:3, 3]
        b = render_mesh(bv, np.asarray(box.faces), camera)
        h = render_mesh(verts[t], mano.faces, camera)
        frames[t][np.isfinite(b.depth)] = (40, 70, 200)
        frames[t][np.isfinite(h.depth) & (h.depth <= b.depth)] = (215, 170, 130)
    return frames


def write_video(path: Path, frames: np.ndarray, fps: int = 30) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height, s.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        s.options = {"crf": "10"}
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def write_taco(root: Path, episode, mano, cameras: dict[str, Camera], videos: tuple[str, ...] | None = None) -> Path:
    """The episode as TACO sequence ``TACO_TRIPLET/TACO_SEQUENCE`` (the box is the target, object
    ``135``; the mesh in centimeters); ``cameras``: serial -> camera; ``videos``: the serials that get
    a video (default all)."""
    root = Path(root)
    hand_dir = root / "Hand_Poses" / TACO_TRIPLET / TACO_SEQUENCE
    hand_dir.mkdir(parents=True)
    for side, hand in episode.hands.items():
        frames = {f"{t:05d}": {"hand_pose": torch.tensor(hand.mano_pose[t], requires_grad=True),
                               "hand_trans": torch.tensor(hand.mano_trans[t], requires_grad=True)}
                  for t in range(episode.num_frames)}
        (hand_dir / f"{side}_hand.pkl").write_bytes(pickle.dumps(frames))
        (hand_dir / f"{side}_hand_shape.pkl").write_bytes(pickle.dumps({"hand_shape": torch.zeros(1, 10)}))
    obj = next(iter(episode.objects.values()))
    obj_dir = root / "Object_Poses" / TACO_TRIPLET / TACO_SEQUENCE
    obj_dir.mkdir(parents=True)
    np.save(obj_dir / "target_135.npy", obj.poses)
    mesh = trimesh.load(obj.mesh_path, force="mesh")
    mesh.apply_scale(100.0)  # TACO's meshes are in centimeters
    (root / "Object_Models").mkdir()
    mesh.export(root / "Object_Models" / "135_cm.obj")
    cal_dir = root / "Allocentric_Camera_Parameters" / TACO_TRIPLET / TACO_SEQUENCE
    cal_dir.mkdir(parents=True)
    cal = {s: {"K": c.K.tolist(), "R": c.T_cam_world[:3, :3].tolist(), "T": c.T_cam_world[:3, 3].tolist()}
           for s, c in cameras.items()}
    (cal_dir / "calibration.json").write_text(json.dumps(cal))
    for serial in (videos if videos is not None else tuple(cameras)):
        write_video(root / "Allocentric_RGB_Videos" / TACO_TRIPLET / TACO_SEQUENCE / f"{serial}.mp4",
                    render_frames(episode, mano, cameras[serial]))
    return root


def write_oakink2(root: Path, episode, mano, cameras: dict[str, Camera], frame_ids: list[int] | None = None) -> Path:
    """The episode as OakInk2 sequence ``OAKINK2_SEQ`` (per-joint quaternions w, x, y, z; ``tsl`` the
    wrist position as manotorch's ``center_idx=0`` gives it; images as PNGs per camera)."""
    root = Path(root)
    T = episode.num_frames
    fids = frame_ids or [100 + 4 * t for t in range(T)]
    hand = episode.hands["right"]
    layer = ManoLayer(mano, flat_hand_mean=True)
    wrist0 = layer.numpy(np.zeros(48), np.zeros(10))["joints"][0, 0]
    quat_xyzw = Rotation.from_rotvec(hand.mano_pose.reshape(-1, 3)).as_quat().reshape(T, 16, 4)
    raw_mano = {f: {"rh__pose_coeffs": torch.tensor(quat_xyzw[t][None][..., [3, 0, 1, 2]]),
                    "rh__tsl": torch.tensor((hand.mano_trans[t] + wrist0)[None]),
                    "rh__betas": torch.zeros(1, 10)} for t, f in enumerate(fids)}
    obj = next(iter(episode.objects.values()))
    anno = {"mocap_frame_id_list": fids, "frame_id_list": fids, "obj_list": [OAKINK2_OBJECT],
            "obj_transf": {OAKINK2_OBJECT: {f: obj.poses[t] for t, f in enumerate(fids)}},
            "raw_mano": raw_mano, "cam_selection": list(cameras),
            "cam_intr": {n: {f: c.K for f in fids} for n, c in cameras.items()},
            "cam_extr": {n: {f: c.T_cam_world for f in fids} for n, c in cameras.items()}}
    (root / "anno_preview").mkdir(parents=True)
    (root / "anno_preview" / f"{OAKINK2_SEQ}.pkl").write_bytes(pickle.dumps(anno))
    mesh_dir = root / "object_preview" / "align_ds" / OAKINK2_OBJECT
    mesh_dir.mkdir(parents=True)
    trimesh.load(obj.mesh_path, force="mesh").export(mesh_dir / "model.obj")
    import imageio.v3 as iio

    for name, cam in cameras.items():
        d = root / "data" / OAKINK2_SEQ / name
        d.mkdir(parents=True)
        for f, frame in zip(fids, render_frames(episode, mano, cam)):
            iio.imwrite(d / f"{f:06d}.png", frame)
    return root
