"""Reading LeRobot datasets (v3.0, and v2.0 / v2.1) back as Episodes, with our sidecars when
present (``contactflow.data.lerobot`` has the layout)."""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.episode import CameraStream, Episode, RobotTrack
from contactflow.data.frames import VideoFrames
from contactflow.data.lerobot.layout import (
    DATA_PATH,
    EE_POSE_KEY,
    EPISODES_DIR,
    GRIPPER_KEY,
    GRIPPER_WIDTH_KEY,
    IMAGES_PREFIX,
    INFO_PATH,
    LEGACY_EPISODES_PATH,
    LEGACY_TASKS_PATH,
    NOMINAL_FOV_Y_DEG,
    READABLE_VERSIONS,
    SIDECAR_INDEX,
    SIDECAR_INDEX_FORMAT,
    SIDECAR_INDEX_VERSION,
    STATE_KEY,
    TASKS_PATH,
    VIDEO_PATH,
    column_array,
    read_parquet,
)
from contactflow.data.sidecar import read_episode_sidecar, read_json


class EncodedImageFrames:
    """Frames stored as encoded images (PNG/JPEG bytes, LeRobot ``image`` features), decoded lazily."""

    def __init__(self, encoded: list[bytes], frame_shape: tuple[int, ...], source: str):
        self.encoded = encoded
        self._shape = tuple(frame_shape)
        self.source = source

    def __len__(self) -> int:
        return len(self.encoded)

    @property
    def frame_shape(self) -> tuple[int, ...]:
        return self._shape

    def __getitem__(self, t: int) -> np.ndarray:
        try:
            return np.asarray(Image.open(io.BytesIO(self.encoded[t])).convert("RGB"))
        except (UnidentifiedImageError, OSError, TypeError) as exc:
            raise FileFormatError(self.source, f"frame {t} is not a decodable image: {exc}") from exc

    def read_all(self) -> np.ndarray:
        return np.stack([self[t] for t in range(len(self))])


@dataclass
class EpisodeEntry:
    """Where one episode lives in a dataset (read from the episodes metadata).

    Attributes:
        index: LeRobot ``episode_index``.
        episode_id: our id (from the sidecar index) or ``episode_XXXXXX``.
        length: number of frames.
        tasks: task strings of the episode.
        data_path: the parquet file holding its rows.
        videos: video key -> (mp4 path, index of the episode's first frame in that file).
        sidecar: its sidecar folder, or None.
        success: success label from the sidecar index, None if unknown.
    """

    index: int
    episode_id: str
    length: int
    tasks: list[str]
    data_path: Path
    videos: dict[str, tuple[Path, int]]
    sidecar: Path | None = None
    success: bool | None = None


class LeRobotDataset:
    """A LeRobot dataset on disk (v3.0, v2.1, v2.0), read as Episodes.

    Opening reads only the metadata (info, tasks, episode index); ``load_episode`` reads one
    episode's parquet rows, and its frames stay in the files until used (RGB from the shared mp4
    with a start offset, depth and segmentation from the sidecars).

    Datasets written by others have no sidecars: their episodes carry the RGB cameras, language,
    timestamps and (when the columns ``observation.state`` and ``observation.gripper_state`` exist)
    a robot track without URDF. Their cameras get a nominal pinhole (60 degree vertical field of
    view, identity pose) and ``calibrated=False``; ``episode.metadata["calibrated"]`` is False.
    Anything that needs real geometry calls ``CameraStream.require_calibration`` and fails there.
    The raw per-frame columns stay available through ``read_columns``.

    Raises:
        FileFormatError: a metadata file is missing, truncated or of an unsupported version.
        ValidationError: the metadata disagrees with itself (lengths, index ranges).
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileFormatError(self.root, "dataset folder not found")
        info_path = self.root / INFO_PATH
        self.info = read_json(info_path)
        for key in ("codebase_version", "fps", "features"):
            if key not in self.info:
                raise FileFormatError(info_path, f"missing entry '{key}'")
        self.version = str(self.info["codebase_version"])
        if self.version not in READABLE_VERSIONS:
            raise FileFormatError(info_path, f"unsupported codebase_version {self.version!r} "
                                             f"(readable: {', '.join(READABLE_VERSIONS)})")
        try:
            self.fps = float(self.info["fps"])
        except (TypeError, ValueError) as exc:
            raise FileFormatError(info_path, f"fps is not a number: {self.info['fps']!r}") from exc
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise FileFormatError(info_path, f"fps must be positive, found {self.fps}")
        if not isinstance(self.info["features"], dict):
            raise FileFormatError(info_path, "'features' is not an object")
        self.features: dict = self.info["features"]
        self.video_keys = [k for k, f in self.features.items() if isinstance(f, dict) and f.get("dtype") == "video"]
        self.image_keys = [k for k, f in self.features.items() if isinstance(f, dict) and f.get("dtype") == "image"]
        self._sidecars = self._read_sidecar_index()
        if self.version == "v3.0":
            self.tasks = self._read_tasks_v3()
            self._entries = self._read_episodes_v3()
        else:
            self.tasks = self._read_tasks_v2()
            self._entries = self._read_episodes_v2()
        self._by_id = {e.episode_id: i for i, e in enumerate(self._entries)}

    # ------------------------------------------------------------------ metadata
    def _read_sidecar_index(self) -> dict[int, dict]:
        path = self.root / SIDECAR_INDEX
        if not path.exists():
            return {}
        index = read_json(path)
        if index.get("format") != SIDECAR_INDEX_FORMAT:
            raise FileFormatError(path, f"not a contactflow sidecar index (format {index.get('format')!r})")
        if index.get("version") != SIDECAR_INDEX_VERSION:
            raise FileFormatError(path, f"unsupported sidecar index version {index.get('version')!r}")
        try:
            return {int(e["episode_index"]): e for e in index["episodes"]}
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(path, f"malformed episode list: {exc}") from exc

    def _read_tasks_v3(self) -> dict[int, str]:
        path = self.root / TASKS_PATH
        if not path.exists() and not int(self.info.get("total_episodes", 0) or 0):
            return {}
        table = read_parquet(path)
        task = "task" if "task" in table.column_names else _pandas_index_column(table)
        if "task_index" not in table.column_names or task is None:
            raise FileFormatError(path, "expected column task_index and the task strings as column 'task' or as the "
                                        f"pandas index, found columns {table.column_names}")
        return dict(zip(table.column("task_index").to_pylist(), (str(t) for t in table.column(task).to_pylist())))

    def _read_tasks_v2(self) -> dict[int, str]:
        return {int(r["task_index"]): str(r["task"]) for r in self._read_jsonl(self.root / LEGACY_TASKS_PATH,
                                                                               ("task_index", "task"))}

    @staticmethod
    def _read_jsonl(path: Path, required: tuple[str, ...]) -> list[dict]:
        if not path.is_file():
            raise FileFormatError(path, "file not found")
        records = []
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise FileFormatError(path, f"line {lineno} is not JSON ({exc})") from exc
            missing = [k for k in required if not isinstance(rec, dict) or k not in rec]
            if missing:
                raise FileFormatError(path, f"line {lineno} lacks {missing}")
            records.append(rec)
        return records

    def _entry(self, index: int, length: int, tasks: list[str], data_path: Path,
               videos: dict[str, tuple[Path, int]]) -> EpisodeEntry:
        side = self._sidecars.get(index)
        if side is not None:
            return EpisodeEntry(index, str(side.get("episode_id", f"episode_{index:06d}")), length, tasks, data_path,
                                videos, self.root / side["sidecar"] if side.get("sidecar") else None,
                                side.get("success"))
        return EpisodeEntry(index, f"episode_{index:06d}", length, tasks, data_path, videos)

    def _read_episodes_v3(self) -> list[EpisodeEntry]:
        folder = self.root / EPISODES_DIR
        files = sorted(folder.glob("chunk-*/file-*.parquet"))
        if not files:
            if int(self.info.get("total_episodes", 0) or 0) == 0:
                return []
            raise FileFormatError(folder, "no episode metadata files (chunk-XXX/file-XXX.parquet)")
        data_tmpl = str(self.info.get("data_path") or DATA_PATH)
        video_tmpl = str(self.info.get("video_path") or VIDEO_PATH)
        need = ["episode_index", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
                "dataset_to_index"]
        entries = []
        for path in files:
            table = read_parquet(path)
            missing = [c for c in need if c not in table.column_names]
            missing += [f"videos/{k}/{c}" for k in self.video_keys
                        for c in ("chunk_index", "file_index", "from_timestamp")
                        if f"videos/{k}/{c}" not in table.column_names]
            if missing:
                raise FileFormatError(path, f"missing columns {missing}")
            cols = [c for c in table.column_names if not c.startswith("stats/")]
            for row in table.select(cols).to_pylist():
                idx, length = int(row["episode_index"]), int(row["length"])
                src = f"{path} (episode {idx})"
                if row["dataset_to_index"] - row["dataset_from_index"] != length:
                    raise ValidationError("dataset_to_index - dataset_from_index", f"length {length}",
                                          f"{row['dataset_to_index'] - row['dataset_from_index']}", src)
                data_path = self.root / data_tmpl.format(chunk_index=row["data/chunk_index"],
                                                         file_index=row["data/file_index"])
                videos = {}
                for key in self.video_keys:
                    vpath = self.root / video_tmpl.format(video_key=key, chunk_index=row[f"videos/{key}/chunk_index"],
                                                          file_index=row[f"videos/{key}/file_index"])
                    start = int(round(row[f"videos/{key}/from_timestamp"] * self.fps))
                    to = row.get(f"videos/{key}/to_timestamp")
                    if to is not None and int(round((to - row[f"videos/{key}/from_timestamp"]) * self.fps)) != length:
                        raise ValidationError(f"videos/{key}/to_timestamp - from_timestamp",
                                              f"{length} frames at {self.fps:g} fps",
                                              f"{to - row[f'videos/{key}/from_timestamp']:.6g} s", src)
                    videos[key] = (vpath, start)
                tasks = row.get("tasks") or []
                entries.append(self._entry(idx, length, [str(t) for t in tasks], data_path, videos))
        return self._sorted(entries)

    def _read_episodes_v2(self) -> list[EpisodeEntry]:
        info_path = self.root / INFO_PATH
        chunks = int(self.info.get("chunks_size", 1000) or 1000)
        data_tmpl = self.info.get("data_path")
        if not data_tmpl:
            raise FileFormatError(info_path, "missing entry 'data_path'")
        video_tmpl = self.info.get("video_path")
        if self.video_keys and not video_tmpl:
            raise FileFormatError(info_path, "video features present but no 'video_path'")
        entries = []
        for rec in self._read_jsonl(self.root / LEGACY_EPISODES_PATH, ("episode_index", "length")):
            idx = int(rec["episode_index"])
            chunk = idx // chunks
            data_path = self.root / data_tmpl.format(episode_chunk=chunk, episode_index=idx)
            videos = {k: (self.root / video_tmpl.format(episode_chunk=chunk, video_key=k, episode_index=idx), 0)
                      for k in self.video_keys}
            entries.append(self._entry(idx, int(rec["length"]), [str(t) for t in rec.get("tasks", [])], data_path,
                                       videos))
        return self._sorted(entries)

    def _sorted(self, entries: list[EpisodeEntry]) -> list[EpisodeEntry]:
        entries.sort(key=lambda e: e.index)
        seen = [e.index for e in entries]
        if len(set(seen)) != len(seen):
            raise FileFormatError(self.root / "meta", "duplicate episode_index in the episode metadata")
        return entries

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return len(self._entries)

    @property
    def episode_ids(self) -> list[str]:
        return [e.episode_id for e in self._entries]

    @property
    def robot_type(self) -> str | None:
        return self.info.get("robot_type")

    @property
    def entries(self) -> list[EpisodeEntry]:
        return list(self._entries)

    def entry(self, index_or_id: int | str) -> EpisodeEntry:
        """The metadata entry of an episode, by position (int) or ``episode_id`` (str)."""
        if isinstance(index_or_id, (int, np.integer)) and not isinstance(index_or_id, bool):
            i = int(index_or_id)
            if not -len(self._entries) <= i < len(self._entries):
                raise IndexError(f"episode {i} out of range for a dataset of {len(self._entries)} episodes")
            return self._entries[i]
        if index_or_id not in self._by_id:
            raise ValidationError("episode", f"an index or one of {len(self._by_id)} episode ids", repr(index_or_id),
                                  self.root)
        return self._entries[self._by_id[index_or_id]]

    def read_columns(self, index_or_id: int | str) -> dict[str, np.ndarray]:
        """The episode's parquet rows as column -> array ((T,) or (T, d)), in frame order."""
        return self._read_columns(self.entry(index_or_id))

    def _read_columns(self, e: EpisodeEntry) -> dict[str, np.ndarray]:
        table = read_parquet(e.data_path, filters=[("episode_index", "=", e.index)])
        if "episode_index" not in table.column_names:
            raise FileFormatError(e.data_path, "no 'episode_index' column")
        if table.num_rows != e.length:
            raise ValidationError(f"rows of episode {e.index}", f"{e.length} (its length in the metadata)",
                                  f"{table.num_rows}", e.data_path)
        cols = {name: column_array(table, name, e.data_path) for name in table.column_names}
        if "frame_index" in cols:
            order = np.argsort(cols["frame_index"], kind="stable")
            cols = {k: v[order] for k, v in cols.items()}
        return cols

    def _frames(self, e: EpisodeEntry, columns: dict) -> dict[str, object]:
        frames = {}
        for key, (path, start) in e.videos.items():
            frames[key] = VideoFrames(path, start=start, length=e.length)
        for key in self.image_keys:
            if key not in columns:
                raise FileFormatError(e.data_path, f"image feature '{key}' has no column")
            encoded = [v.get("bytes") if isinstance(v, dict) else v for v in columns[key]]
            frames[key] = EncodedImageFrames(encoded, self._image_shape(key), str(e.data_path))
        return frames

    def _image_shape(self, key: str) -> tuple[int, int, int]:
        ft = self.features[key]
        info = ft.get("info") or ft.get("video_info") or {}
        if "video.height" in info and "video.width" in info:
            return int(info["video.height"]), int(info["video.width"]), 3
        shape, names = list(ft.get("shape", [])), list(ft.get("names") or [])
        if len(shape) != 3:
            raise FileFormatError(self.root / INFO_PATH, f"feature '{key}' has shape {shape}, expected 3 dims")
        if names and names[0] in ("channel", "channels"):
            return int(shape[1]), int(shape[2]), 3
        return int(shape[0]), int(shape[1]), 3

    @staticmethod
    def camera_name(key: str) -> str:
        """``observation.images.front`` -> ``front`` (other keys are kept whole)."""
        return key[len(IMAGES_PREFIX):] if key.startswith(IMAGES_PREFIX) else key

    def load_episode(self, index_or_id: int | str) -> Episode:
        """One episode as an Episode (frames lazy), by position or ``episode_id``."""
        e = self.entry(index_or_id)
        columns = self._read_columns(e)
        frames = self._frames(e, columns)
        if e.sidecar is not None:
            ep = read_episode_sidecar(e.sidecar, {self.camera_name(k): v for k, v in frames.items()})
            if ep.num_frames != e.length:
                raise ValidationError("num_frames", f"{e.length} (the episode's length in the dataset)",
                                      f"{ep.num_frames}", e.sidecar)
            return ep
        return self._episode_without_sidecar(e, columns, frames)

    def _episode_without_sidecar(self, e: EpisodeEntry, columns: dict, frames: dict) -> Episode:
        src = f"{self.root} episode {e.index}"
        cameras = {}
        for key, source in frames.items():
            name = self.camera_name(key)
            h, w, _ = self._image_shape(key)
            cam = Camera.from_fov(w, h, NOMINAL_FOV_Y_DEG)
            cameras[name] = CameraStream(name, cam, source, calibrated=False)
        robot = None
        if STATE_KEY in columns and GRIPPER_KEY in columns:
            state = np.asarray(columns[STATE_KEY], np.float64).reshape(e.length, -1)
            names = list((self.features.get(STATE_KEY) or {}).get("names") or [])
            names = names if len(names) == state.shape[1] else [f"state_{i}" for i in range(state.shape[1])]
            ee = columns.get(EE_POSE_KEY)
            width = columns.get(GRIPPER_WIDTH_KEY)
            robot = RobotTrack(
                embodiment=str(self.info.get("robot_type") or "unknown"), urdf_path="",
                joint_names=tuple(names[:-1]), joint_positions=state[:, :-1],
                gripper_state=np.asarray(columns[GRIPPER_KEY], np.float64).reshape(-1),
                ee_pose=None if ee is None else np.asarray(ee, np.float64).reshape(e.length, 4, 4),
                gripper_width=None if width is None else np.asarray(width, np.float64).reshape(-1),
            )
        timestamps = None
        if "timestamp" in columns:
            timestamps = np.asarray(columns["timestamp"], np.float64).reshape(-1)
        success = None
        for key in ("is_episode_successful", "next.success"):
            if key in columns:
                success = bool(np.any(np.asarray(columns[key]).astype(bool)))
                break
        language = " ".join(e.tasks) if e.tasks else self.tasks.get(
            int(columns["task_index"][0]) if "task_index" in columns and e.length else -1, "")
        metadata = {"source": "lerobot", "lerobot": {"dataset": str(self.root), "episode_index": e.index,
                                                     "codebase_version": self.version}}
        if cameras:
            metadata["calibrated"] = False  # nominal cameras only (see the class docstring)
        try:
            return Episode(e.episode_id, self.fps, language, cameras, robot, timestamps=timestamps,
                           success=success, metadata=metadata)
        except ValidationError as exc:
            raise ValidationError(exc.field, exc.expected, exc.found, src) from exc

    def __getitem__(self, index_or_id: int | str) -> Episode:
        return self.load_episode(index_or_id)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.load_episode(i)

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict:
        """JSON-serializable overview (what ``contactflow info DATASET`` prints)."""
        success = [e.success for e in self._entries]
        cameras = {self.camera_name(k): list(self._image_shape(k)[:2]) for k in self.video_keys + self.image_keys}
        return {
            "root": str(self.root),
            "format": f"LeRobot {self.version}",
            "episodes": len(self),
            "frames": int(sum(e.length for e in self._entries)),
            "fps": self.fps,
            "robot_type": self.robot_type,
            "cameras": cameras,
            "tasks": len(self.tasks) if self.tasks else len({t for e in self._entries for t in e.tasks}),
            "task_examples": sorted(self.tasks.values())[:5] if self.tasks else [],
            "success": {"succeeded": sum(s is True for s in success), "failed": sum(s is False for s in success),
                        "unknown": sum(s is None for s in success)},
            "sidecars": bool(self._sidecars),
            "features": sorted(self.features),
        }

    def __repr__(self) -> str:
        return f"LeRobotDataset({str(self.root)!r}, version={self.version}, episodes={len(self)}, fps={self.fps:g})"


def _pandas_index_column(table) -> str | None:
    """The stored column holding a pandas DataFrame's (single, string) index, or None.

    lerobot writes ``meta/tasks.parquet`` with ``DataFrame.to_parquet``, the tasks being the
    index: a named index is stored as that column (``task``), an unnamed one as
    ``__index_level_0__``; the schema's ``pandas`` metadata names it under ``index_columns``.
    """
    import pyarrow as pa

    meta = (table.schema.metadata or {}).get(b"pandas")
    names = []
    if meta:
        try:
            names = [c for c in json.loads(meta).get("index_columns", []) if isinstance(c, str)]
        except (ValueError, AttributeError):
            names = []
    names = names or [c for c in table.column_names if c.startswith("__index_level_")]
    names = [c for c in names if c in table.column_names and pa.types.is_string(table.schema.field(c).type)
             or c in table.column_names and pa.types.is_large_string(table.schema.field(c).type)]
    return names[0] if len(names) == 1 else None
