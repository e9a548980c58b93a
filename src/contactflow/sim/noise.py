"""Sensor noise models applied to a recorded Episode (simulator or dataset), ground truth unchanged.

``apply_sensor_noise(episode, SensorNoise(...), seed)`` returns a copy whose static cameras see:

- **stereo depth noise**: depth from disparity ``d = f b / z`` with Gaussian disparity noise
  (``disparity_sigma_px``), so the depth error grows as ``z^2 sigma / (f b)``;
- **mask noise** on the segmentation: per frame, the object and the robot regions are each eroded
  or dilated by a random 0..``mask_dilate_px`` pixels, and boundary pixels flip with probability
  ``mask_boundary_flip``; the object's mask is missing in a frame with probability
  ``missing_mask_rate``;
- **extrinsic calibration error**: the stored ``T_world_cam`` is off by ``extrinsic_mm`` (a random
  direction) and ``extrinsic_deg`` (a random axis); the images are unchanged;
- **time offset**: the robot's signals are shifted against the images by a random integer in
  ``[-time_offset_frames, time_offset_frames]`` (edge frames repeated).

A posed hand mesh (``HandTrack.mesh_vertices``, the simulated hand) stands in for a hand-mesh
estimate from the images, which lives in the camera frame: under an extrinsic error it moves with
the stored ``T_world_cam`` of the first static camera (``T_noisy @ T_true^-1``), exactly as the
object's depth points do; and it is not time-shifted (it comes from the same images), nor is the
hand's joint track.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation, binary_erosion

from contactflow.core.camera import Camera
from contactflow.core.transforms import invert, transform_points
from contactflow.data.episode import AGENT_PREFIXES, Episode


@dataclass(frozen=True)
class SensorNoise:
    """Noise levels (0 = off). See the module docstring for each model."""

    disparity_sigma_px: float = 0.0
    stereo_baseline_m: float = 0.095
    mask_dilate_px: int = 0
    mask_boundary_flip: float = 0.0
    missing_mask_rate: float = 0.0
    extrinsic_mm: float = 0.0
    extrinsic_deg: float = 0.0
    time_offset_frames: int = 0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


DEFAULT_NOISE = SensorNoise(disparity_sigma_px=0.1, mask_dilate_px=2, mask_boundary_flip=0.1, missing_mask_rate=0.05,
                            extrinsic_mm=5.0, extrinsic_deg=0.5, time_offset_frames=1)
"""The benchmark's default: a 9.5 cm-baseline stereo camera with 0.1 px disparity noise (about
2.6 mm at 0.8 m and 320x240), 0..2 px mask erosion/dilation with 10% boundary flips, 5% missing
object masks, 5 mm / 0.5 degree extrinsic error, +-1 frame time offset."""


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def noisy_depth(depth: np.ndarray, camera: Camera, sigma_px: float, baseline: float,
                rng: np.random.Generator) -> np.ndarray:
    """Depth through a stereo disparity with Gaussian noise (NaN/<=0 stay unknown)."""
    if sigma_px <= 0:
        return depth
    fb = float(camera.fx) * baseline
    z = np.asarray(depth, np.float64)
    ok = np.isfinite(z) & (z > 0)
    disp = np.where(ok, fb / np.where(ok, z, 1.0), np.nan) + rng.normal(0.0, sigma_px, z.shape)
    out = np.where(ok & (disp > 1e-6), fb / np.where(disp > 1e-6, disp, 1.0), np.nan)
    return out.astype(np.float32)


def _perturb_region(seg: np.ndarray, region: np.ndarray, fill_in: int, fill_out: int, dilate_px: int,
                    flip: float, rng: np.random.Generator, protect: np.ndarray) -> None:
    """Erode or dilate ``region`` (in place in ``seg``) by a random amount, flip boundary pixels."""
    if not region.any():
        return
    k = int(rng.integers(-dilate_px, dilate_px + 1)) if dilate_px > 0 else 0
    new = region
    if k > 0:
        new = binary_dilation(region, iterations=k) & ~protect
    elif k < 0:
        new = binary_erosion(region, iterations=-k)
    if flip > 0:
        edge = binary_dilation(new) & ~binary_erosion(new)
        flips = edge & (rng.uniform(size=new.shape) < flip)
        new = new ^ (flips & ~protect)
    seg[new & ~region] = fill_in
    seg[region & ~new] = fill_out


def noisy_segmentation(seg: np.ndarray, labels: dict[int, str], noise: SensorNoise,
                       rng: np.random.Generator) -> np.ndarray:
    """(T, H, W) segmentation with mask noise on the ``object/`` and ``robot/`` regions."""
    seg = np.array(seg, copy=True)
    obj_ids = [i for i, lab in labels.items() if lab.startswith("object/")]
    robot_ids = [i for i, lab in labels.items() if lab.startswith(AGENT_PREFIXES)]
    robot_fill = min(robot_ids) if robot_ids else 0
    for t in range(len(seg)):
        s = seg[t]
        robot = np.isin(s, robot_ids)
        for oid in obj_ids:
            obj = s == oid
            if noise.missing_mask_rate > 0 and rng.uniform() < noise.missing_mask_rate:
                s[obj] = 0
                continue
            _perturb_region(s, obj, oid, 0, noise.mask_dilate_px, noise.mask_boundary_flip, rng, robot)
        robot = np.isin(s, robot_ids)
        _perturb_region(s, robot, robot_fill, 0, noise.mask_dilate_px, noise.mask_boundary_flip, rng,
                        np.zeros_like(robot))
    return seg


def _shift(a: np.ndarray | None, k: int) -> np.ndarray | None:
    if a is None or k == 0:
        return a
    idx = np.clip(np.arange(len(a)) - k, 0, len(a) - 1)
    return np.asarray(a)[idx]


def apply_sensor_noise(episode: Episode, noise: SensorNoise, seed: int = 0) -> Episode:
    """A copy of ``episode`` with ``noise`` applied to its static cameras and robot timing."""
    rng = np.random.default_rng([int(seed), 0x5E45])
    cameras = {}
    for name, st in episode.cameras.items():
        if not st.is_static:
            cameras[name] = st
            continue
        depth, seg, cam = st.depth, st.segmentation, st.camera
        if depth is not None and noise.disparity_sigma_px > 0:
            depth = noisy_depth(np.asarray(depth.read_all() if hasattr(depth, "read_all") else depth), cam,
                                noise.disparity_sigma_px, noise.stereo_baseline_m, rng)
        if seg is not None and (noise.mask_dilate_px or noise.mask_boundary_flip or noise.missing_mask_rate):
            seg = noisy_segmentation(np.asarray(seg.read_all() if hasattr(seg, "read_all") else seg),
                                     st.segmentation_labels, noise, rng)
        if noise.extrinsic_mm > 0 or noise.extrinsic_deg > 0:
            d = rng.normal(size=3)
            axis = rng.normal(size=3)
            T = np.array(cam.T_world_cam, float)
            T[:3, :3] = _rotation(axis, np.radians(noise.extrinsic_deg)) @ T[:3, :3]
            T[:3, 3] = T[:3, 3] + d / np.linalg.norm(d) * noise.extrinsic_mm / 1000
            cam = dataclasses.replace(cam, T_world_cam=T)
        cameras[name] = dataclasses.replace(st, camera=cam, depth=depth, segmentation=seg)
    hands = dict(episode.hands)
    with_mesh = [s for s, h in hands.items() if h.has_mesh]
    static = [n for n, st in episode.cameras.items() if st.is_static]
    if with_mesh and static:
        true_pose, noisy_pose = episode.cameras[static[0]].camera.T_world_cam, cameras[static[0]].camera.T_world_cam
        if not np.array_equal(true_pose, noisy_pose):
            move = np.asarray(noisy_pose, float) @ invert(np.asarray(true_pose, float))
            for side in with_mesh:
                hands[side] = dataclasses.replace(hands[side], mesh_vertices=transform_points(
                    move, hands[side].mesh_vertices))
    robot = episode.robot
    if robot is not None and noise.time_offset_frames and not with_mesh:
        k = int(rng.integers(-noise.time_offset_frames, noise.time_offset_frames + 1))
        robot = dataclasses.replace(robot, joint_positions=_shift(robot.joint_positions, k),
                                    gripper_state=_shift(robot.gripper_state, k),
                                    gripper_width=_shift(robot.gripper_width, k), ee_pose=_shift(robot.ee_pose, k))
    meta = dict(episode.metadata)
    meta["sensor_noise"] = noise.to_dict()
    return dataclasses.replace(episode, cameras=cameras, robot=robot, hands=hands, metadata=meta)
