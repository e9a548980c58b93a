"""Camera calibration supplied by the user for datasets that store none (LIBERO, LeRobot).

One JSON format for every reader that takes ``--calibration`` (DROID keeps its own
``intrinsics.json``, the file DROID's improved calibration ships)::

    {"format": "contactflow.calibration", "version": 1,
     "cameras": {"agentview": {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "width": 128, "height": 128,
                               "T_world_cam": 4x4, "pixel_origin": "corner"},
                 "eye_in_hand": {"K": ..., "width": 128, "height": 128, "T_ee_cam": 4x4}}}

``"contactflow.libero_calibration"`` (the name it had when only LIBERO read it) is the same format.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.validate import check_array
from contactflow.data.episode import Episode
from contactflow.data.sidecar import read_json

CALIBRATION_FORMAT = "contactflow.calibration"
CALIBRATION_FORMATS = (CALIBRATION_FORMAT, "contactflow.libero_calibration")
"""Accepted values of ``format`` (the second is the earlier name of the same format)."""
CALIBRATION_VERSION = 1


@dataclass(frozen=True)
class CameraCalibration:
    """One camera's calibration (for LIBERO: of the upright images, i.e. after the flip).

    Attributes:
        K: (3, 3) intrinsics in the pixel-center convention.
        width: image width K refers to (rescaled when the frames differ).
        height: image height K refers to.
        T_world_cam: (4, 4) camera -> world, OpenCV axes, for a static camera; or None.
        T_ee_cam: (4, 4) camera pose in the end-effector (``grip_site``) frame for a camera on the
            hand (per-frame poses = ``ee_pose @ T_ee_cam``); or None.
        depth_near: near plane of robosuite's depth buffer, m (``model.vis.map.znear *
            model.stat.extent``); with ``depth_far`` it turns ``<camera>_depth`` into meters.
        depth_far: far plane, m (``model.vis.map.zfar * model.stat.extent``).
    """

    K: np.ndarray
    width: int
    height: int
    T_world_cam: np.ndarray | None = None
    T_ee_cam: np.ndarray | None = None
    depth_near: float | None = None
    depth_far: float | None = None


def read_calibration(source: str | Path | dict) -> dict[str, CameraCalibration]:
    """Parse a calibration JSON (file or dict) into camera name -> CameraCalibration.

    Format::

        {"format": "contactflow.calibration", "version": 1,
         "cameras": {"agentview": {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "width": 128,
                                   "height": 128, "T_world_cam": 4x4, "pixel_origin": "corner"},
                     "eye_in_hand": {"K": ..., "width": 128, "height": 128, "T_ee_cam": 4x4}}}

    ``pixel_origin`` "corner" (robosuite's ``get_camera_intrinsic_matrix``: principal point at
    ``W / 2``) shifts cx, cy by -0.5 into our pixel-center convention; "center" (default) keeps K.
    Camera names may carry the ``_rgb`` suffix of the HDF5 keys.
    """
    path = None
    if not isinstance(source, dict):
        path = Path(source)
        source = read_json(path)
    where = path or "calibration"
    if source.get("format") not in CALIBRATION_FORMATS:
        raise FileFormatError(where, f"not a camera calibration (format {source.get('format')!r}, "
                                     f"expected {CALIBRATION_FORMAT!r}; docs/readers.md)")
    if source.get("version") != CALIBRATION_VERSION:
        raise FileFormatError(where, f"unsupported calibration version {source.get('version')!r}")
    cams = source.get("cameras")
    if not isinstance(cams, dict) or not cams:
        raise FileFormatError(where, "missing entry 'cameras' (camera name -> calibration)")
    out = {}
    for name, entry in cams.items():
        f = f"cameras.{name}"
        if not isinstance(entry, dict):
            raise ValidationError(f, "an object", type(entry).__name__, where)
        for key in ("K", "width", "height"):
            if key not in entry:
                raise ValidationError(f"{f}.{key}", "present", "missing", where)
        K = check_array(f"{f}.K", entry["K"], (3, 3), dtype=np.float64, source=where).copy()
        origin = entry.get("pixel_origin", "center")
        if origin not in ("center", "corner"):
            raise ValidationError(f"{f}.pixel_origin", "'center' or 'corner'", repr(origin), where)
        if origin == "corner":
            K[0, 2] -= 0.5
            K[1, 2] -= 0.5
        static = entry.get("T_world_cam")
        mounted = entry.get("T_ee_cam")
        if (static is None) == (mounted is None):
            raise ValidationError(f"{f}", "exactly one of T_world_cam (static) or T_ee_cam (on the hand)",
                                  f"keys {sorted(entry)}", where)
        key = "T_world_cam" if static is not None else "T_ee_cam"
        pose = check_array(f"{f}.{key}", static if static is not None else mounted, (4, 4), dtype=np.float64,
                           source=where)
        near, far = entry.get("depth_near"), entry.get("depth_far")
        if (near is None) != (far is None) or (near is not None and not 0 < float(near) < float(far)):
            raise ValidationError(f"{f}.depth_near/depth_far", "both or neither, 0 < near < far (meters)",
                                  f"{near!r} / {far!r}", where)
        cal = CameraCalibration(K, int(entry["width"]), int(entry["height"]),
                                pose if static is not None else None, pose if mounted is not None else None,
                                None if near is None else float(near), None if far is None else float(far))
        try:  # K and the pose must make a valid camera (positive focal lengths, rigid pose)
            Camera(cal.K, cal.width, cal.height, pose)
        except ValidationError as exc:
            raise ValidationError(f"{f}.{exc.field.split('.')[-1]}", exc.expected, exc.found, where) from exc
        out[name[:-4] if name.endswith("_rgb") else name] = cal
    return out


def calibrate_episode(episode: Episode, calibration: dict[str, CameraCalibration], source=None) -> Episode:
    """Give an episode's cameras the user's calibration (a reader's own cameras are nominal).

    Cameras named in ``calibration`` get its K (rescaled to the frames) and pose: ``T_world_cam``
    as is, ``T_ee_cam`` composed per frame with ``episode.robot.ee_pose`` (an error when the
    episode records none). Cameras not named stay as they were; a name the episode lacks is an
    error (a typo would otherwise leave the camera uncalibrated). Depth planes are LIBERO's
    (robosuite depth buffers) and are rejected here. ``metadata["calibrated"]`` and
    ``metadata["uncalibrated_cameras"]`` are updated.
    """
    import dataclasses

    where = source or "calibration"
    unknown = sorted(set(calibration) - set(episode.cameras))
    if unknown:
        raise ValidationError(f"cameras.{unknown[0]}", f"one of the episode's cameras {sorted(episode.cameras)}",
                              repr(unknown[0]), where)
    for name, cal in calibration.items():
        if cal.depth_near is not None:
            raise ValidationError(f"cameras.{name}.depth_near/depth_far", "none (they convert LIBERO's robosuite "
                                  "depth buffers; this dataset has none)", f"{cal.depth_near} / {cal.depth_far}",
                                  where)
        stream = episode.cameras[name]
        h, w = stream.rgb.frame_shape[:2]
        poses = None
        if cal.T_ee_cam is not None:
            ee = None if episode.robot is None else episode.robot.ee_pose
            if ee is None:
                raise ValidationError(f"cameras.{name}.T_ee_cam", "a static camera (T_world_cam): this episode "
                                      "records no end-effector pose to carry a hand camera", "T_ee_cam", where)
            poses = np.asarray(ee, np.float64) @ cal.T_ee_cam
        camera = Camera(cal.K, cal.width, cal.height, cal.T_world_cam if poses is None else poses[0])
        if (cal.width, cal.height) != (w, h):
            camera = camera.resized(w, h)
        episode.cameras[name] = dataclasses.replace(stream, camera=camera, poses=poses, calibrated=True)
    uncalibrated = [n for n, s in episode.cameras.items() if not s.calibrated]
    episode.metadata["uncalibrated_cameras"] = uncalibrated
    episode.metadata["calibrated"] = not uncalibrated
    episode.metadata["calibration"] = str(where)
    return episode
