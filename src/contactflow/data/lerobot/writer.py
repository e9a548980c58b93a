"""Writing Episodes as a LeRobot v3.0 dataset: frames stream into rolling parquet and mp4 files,
metadata and sidecars are committed atomically (``contactflow.data.lerobot`` has the layout)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from contactflow.core.atomic import (
    OutputError,
    abort_directory,
    atomic_path,
    atomic_write_json,
    begin_directory,
    commit_directory,
)
from contactflow.core.errors import ValidationError
from contactflow.core.video import VideoAppender, VideoEncoding
from contactflow.data.episode import Episode
from contactflow.data.lerobot.layout import (
    ACTION_KEY,
    CODEBASE_VERSION,
    DATA_PATH,
    DEFAULT_FEATURES,
    EE_POSE_KEY,
    EPISODES_PATH,
    GRIPPER_KEY,
    GRIPPER_WIDTH_KEY,
    IMAGES_PREFIX,
    INFO_PATH,
    SIDECAR_EPISODE_DIR,
    SIDECAR_INDEX,
    SIDECAR_INDEX_FORMAT,
    SIDECAR_INDEX_VERSION,
    STATE_KEY,
    STATS_PATH,
    TASKS_PATH,
    VIDEO_PATH,
    tasks_table,
    vector_column,
)
from contactflow.data.lerobot.stats import ImageStats, aggregate_stats, feature_stats
from contactflow.data.sidecar import check_name, write_episode_sidecar


class DatasetExistsError(OutputError):
    """The output folder already holds data and ``overwrite`` was not given."""


@dataclass(frozen=True)
class WriterOptions:
    """How a LeRobot dataset is laid out on disk.

    Attributes:
        data_files_size_in_mb: start a new ``data/...parquet`` file once the current one reaches
            this size (LeRobot's default is 100).
        video_files_size_in_mb: start a new mp4 once the current one reaches this size (LeRobot: 500).
        max_episodes_per_file: also start new data and video files after this many episodes
            (None: size limits only).
        chunks_size: files per ``chunk-XXX`` folder (LeRobot: 1000).
        video: encoder settings of the RGB streams.
        depth_dtype: depth sidecar precision, ``"float32"`` (exact) or ``"float16"``.
        sidecars: write our ``contactflow/`` sidecars (calibration, depth, masks, tracks, ground
            truth); False gives a plain LeRobot dataset.
        image_stats_step: pixel step of the grid on which image statistics are estimated.
    """

    data_files_size_in_mb: float = 100.0
    video_files_size_in_mb: float = 500.0
    max_episodes_per_file: int | None = None
    chunks_size: int = 1000
    video: VideoEncoding = field(default_factory=VideoEncoding)
    depth_dtype: str = "float32"
    sidecars: bool = True
    image_stats_step: int = 4

    def __post_init__(self):
        for name in ("data_files_size_in_mb", "video_files_size_in_mb"):
            if not getattr(self, name) > 0:
                raise ValidationError(f"WriterOptions.{name}", "a positive size", repr(getattr(self, name)))
        if self.max_episodes_per_file is not None and self.max_episodes_per_file < 1:
            raise ValidationError("WriterOptions.max_episodes_per_file", "None or >= 1",
                                  repr(self.max_episodes_per_file))
        if self.chunks_size < 1:
            raise ValidationError("WriterOptions.chunks_size", "a positive integer", repr(self.chunks_size))
        if self.depth_dtype not in ("float32", "float16"):
            raise ValidationError("WriterOptions.depth_dtype", "'float32' or 'float16'", repr(self.depth_dtype))
        if self.image_stats_step < 1:
            raise ValidationError("WriterOptions.image_stats_step", "a positive integer", repr(self.image_stats_step))


@dataclass
class _Schema:
    """What the first episode fixes for the whole dataset."""

    cameras: dict[str, tuple[int, int]]
    joint_names: tuple[str, ...] | None
    ee_pose: bool
    gripper_width: bool

    @classmethod
    def of(cls, ep: Episode) -> _Schema:
        r = ep.robot
        return cls({n: (c.camera.height, c.camera.width) for n, c in ep.cameras.items()},
                   None if r is None else tuple(r.joint_names), r is not None and r.ee_pose is not None,
                   r is not None and r.gripper_width is not None)

    def check(self, ep: Episode) -> None:
        other = _Schema.of(ep)
        src = f"episode {ep.episode_id}"
        for name in ("cameras", "joint_names", "ee_pose", "gripper_width"):
            if getattr(self, name) != getattr(other, name):
                where = name if name in ("cameras", "joint_names") else f"robot.{name}"
                raise ValidationError(where, f"{getattr(self, name)!r} (as in the dataset's first episode)",
                                      repr(getattr(other, name)), src)


class _RollingFile:
    """Chunk/file indices of a stream of files that roll over on size or episode count."""

    def __init__(self, options: WriterOptions, limit_mb: float):
        self.chunk, self.file = 0, 0
        self.episodes = 0
        self.opened = False
        self.limit = limit_mb * 1024 * 1024
        self.options = options

    def needs_new(self, size_bytes: int) -> bool:
        if not self.opened:
            return True
        full = size_bytes >= self.limit
        many = self.options.max_episodes_per_file is not None and self.episodes >= self.options.max_episodes_per_file
        return full or many

    def advance(self) -> None:
        if self.opened:
            self.file += 1
            if self.file >= self.options.chunks_size:
                self.chunk, self.file = self.chunk + 1, 0
        self.opened = True
        self.episodes = 0


class LeRobotWriter:
    """Write Episodes into a LeRobot v3.0 dataset, one ``add_episode`` at a time.

    Everything is written into a temporary sibling folder ``<root>.tmp-XXXX`` and renamed to
    ``root`` on ``close()``: a crash or an exception inside the ``with`` block leaves ``root``
    as it was (the partial folder is deleted on an exception; after a hard crash it remains as
    ``*.tmp-*`` and can be deleted).

    Args:
        root: the dataset folder to create.
        fps: frame rate of every episode (frames per second).
        robot_type: LeRobot ``robot_type``; default: the first episode's ``robot.embodiment``.
        overwrite: replace an existing dataset at ``root``. A non-empty folder that is not a
            LeRobot dataset is never replaced.
        options: file layout and encoding options.

    Raises:
        DatasetExistsError: ``root`` holds data and ``overwrite`` is False.
        OutputError: ``root``'s folder cannot be written.

    Example::

        with LeRobotWriter("out/sim", fps=10) as writer:
            for ep in episodes:
                writer.add_episode(ep)
    """

    def __init__(self, root: str | Path, fps: float, robot_type: str = "", overwrite: bool = False,
                 options: WriterOptions | None = None):
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValidationError("fps", "a positive number", repr(fps))
        self.root = Path(root)
        self.fps = float(fps)
        self.robot_type = robot_type
        self.overwrite = overwrite
        self.options = options or WriterOptions()
        if self.root.exists() or self.root.is_symlink():
            if not self.root.is_dir():
                raise OutputError(self.root, "exists and is not a folder")
            if any(self.root.iterdir()):
                if not overwrite:
                    raise DatasetExistsError(self.root, "a dataset (or other data) is already here; "
                                                        "pass overwrite=True to replace it")
                if not (self.root / INFO_PATH).is_file():
                    raise DatasetExistsError(self.root, f"is not empty and has no {INFO_PATH}: refusing to "
                                                        "replace a folder that is not a LeRobot dataset")
        self._tmp = begin_directory(self.root)
        self._schema: _Schema | None = None
        self._first_embodiment: str | None = None
        self._tasks: dict[str, int] = {}
        self._episode_rows: list[dict] = []
        self._episode_stats: list[dict] = []
        self._sidecar_index: list[dict] = []
        self._ids: set[str] = set()
        self._total_frames = 0
        self._data_roll = _RollingFile(self.options, self.options.data_files_size_in_mb)
        self._data_writer = None
        self._data_path: Path | None = None
        self._video_rolls: dict[str, _RollingFile] = {}
        self._videos: dict[str, VideoAppender] = {}
        self._state = "open"

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> LeRobotWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    @property
    def num_episodes(self) -> int:
        return len(self._episode_rows)

    # ------------------------------------------------------------------ features
    def _features(self) -> dict:
        s, fps = self._schema, self._info_fps()
        feats = {}
        if s is not None:
            pix_fmt = self.options.video.pix_fmt
            for name, (h, w) in s.cameras.items():
                fmt = "yuv444p" if pix_fmt == "yuv420p" and (h % 2 or w % 2) else pix_fmt
                feats[IMAGES_PREFIX + name] = {
                    "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                    "info": {"video.height": h, "video.width": w, "video.codec": "h264", "video.pix_fmt": fmt,
                             "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False},
                }
            if s.joint_names is not None:
                names = [*s.joint_names, "gripper"]
                feats[STATE_KEY] = {"dtype": "float32", "shape": [len(names)], "names": names}
                feats[GRIPPER_KEY] = {"dtype": "float32", "shape": [1], "names": ["gripper_state"]}
                if s.gripper_width:
                    feats[GRIPPER_WIDTH_KEY] = {"dtype": "float32", "shape": [1], "names": ["gripper_width_m"]}
                if s.ee_pose:
                    feats[EE_POSE_KEY] = {"dtype": "float32", "shape": [16],
                                          "names": [f"T_world_ee_{r}{c}" for r in range(4) for c in range(4)]}
                feats[ACTION_KEY] = {"dtype": "float32", "shape": [len(names)], "names": names}
        feats.update(json.loads(json.dumps(DEFAULT_FEATURES)))
        return feats

    def _info_fps(self):
        return int(self.fps) if float(self.fps).is_integer() else self.fps

    # ------------------------------------------------------------------ episodes
    def _check_open(self) -> None:
        if self._state != "open":
            raise OutputError(self.root, f"the writer is {self._state}; no more episodes can be added")

    def add_episode(self, episode: Episode) -> int:
        """Append one episode (videos, frame rows, sidecar); returns its ``episode_index``.

        Raises:
            ValidationError: the episode is malformed, its fps differs from the dataset's, its id
                is already used, or its cameras / joints differ from the first episode's.
        """
        self._check_open()
        if not isinstance(episode, Episode):
            raise ValidationError("episode", "an Episode", type(episode).__name__)
        src = f"episode {episode.episode_id}"
        episode.validate()
        if abs(episode.fps - self.fps) > 1e-9 * self.fps:
            raise ValidationError("fps", f"{self.fps:g} (the dataset's fps)", f"{episode.fps:g}", src)
        if episode.episode_id in self._ids:
            raise ValidationError("episode_id", "an id not yet in the dataset", repr(episode.episode_id), src)
        for name, cam in episode.cameras.items():
            check_name(f"cameras[{name}]", name)
            if cam.rgb is None:
                raise ValidationError(f"cameras[{name}].rgb", "RGB frames", "None", src)
            # refuse before anything is written: a failure half-way through breaks the writer
            if len(cam.rgb) and np.asarray(cam.rgb[0]).dtype != np.uint8:
                raise ValidationError(f"cameras[{name}].rgb", "uint8 frames", f"dtype {np.asarray(cam.rgb[0]).dtype}",
                                      src)
            if cam.segmentation is not None and len(cam.segmentation) and \
                    np.asarray(cam.segmentation[0]).dtype.kind not in "iu":
                raise ValidationError(f"cameras[{name}].segmentation", "integer instance ids",
                                      f"dtype {np.asarray(cam.segmentation[0]).dtype}", src)
        try:
            json.dumps(episode.metadata, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValidationError("metadata", "JSON-serializable values (no NaN/inf)", str(exc), src) from exc
        T = episode.num_frames
        if T < 1:
            raise ValidationError("episode", "at least one frame", "0 frames", src)
        if self._schema is None:
            self._schema = _Schema.of(episode)
            self._first_embodiment = episode.robot.embodiment if episode.robot is not None else None
        else:
            self._schema.check(episode)
        try:
            return self._write_episode(episode, T)
        except BaseException:
            self._state = "broken by a failed add_episode"
            raise

    def _write_episode(self, ep: Episode, T: int) -> int:
        index = len(self._episode_rows)
        task = ep.language or ""
        task_index = self._tasks.setdefault(task, len(self._tasks))
        stats = {}
        row = {"episode_index": index, "tasks": [task], "length": T}

        if self.options.sidecars:
            final = self._tmp / SIDECAR_EPISODE_DIR.format(episode_index=index)
            side_tmp = begin_directory(final)
            try:
                write_episode_sidecar(side_tmp, ep, self.options.depth_dtype)
                commit_directory(side_tmp, final)
            except BaseException:
                abort_directory(side_tmp)
                raise

        for name, cam in ep.cameras.items():
            key = IMAGES_PREFIX + name
            roll = self._video_rolls.setdefault(key, _RollingFile(self.options, self.options.video_files_size_in_mb))
            current = self._videos.get(key)
            if roll.needs_new(current.size_bytes() if current else 0):
                if current is not None:
                    current.close()
                roll.advance()
                path = self._tmp / VIDEO_PATH.format(video_key=key, chunk_index=roll.chunk, file_index=roll.file)
                path.parent.mkdir(parents=True, exist_ok=True)
                current = self._videos[key] = VideoAppender(path, self.fps, cam.camera.width, cam.camera.height,
                                                            self.options.video)
            start = current.frames_written
            image_stats = ImageStats(self.options.image_stats_step)
            for t in range(T):
                frame = np.asarray(cam.rgb[t])
                if frame.dtype != np.uint8:
                    raise ValidationError(f"cameras[{name}].rgb", "uint8 frames", f"dtype {frame.dtype}",
                                          f"episode {ep.episode_id}")
                current.append(frame)
                image_stats.add(frame)
            roll.episodes += 1
            stats[key] = image_stats.result()
            row.update({f"videos/{key}/chunk_index": roll.chunk, f"videos/{key}/file_index": roll.file,
                        f"videos/{key}/from_timestamp": start / self.fps,
                        f"videos/{key}/to_timestamp": (start + T) / self.fps})

        frame_index = np.arange(T, dtype=np.int64)
        columns = {"timestamp": (frame_index / self.fps).astype(np.float32)}
        if ep.robot is not None:
            r = ep.robot
            state = np.concatenate([r.joint_positions, r.gripper_state[:, None]], axis=1).astype(np.float32)
            columns[STATE_KEY] = state
            columns[GRIPPER_KEY] = r.gripper_state.astype(np.float32)
            if r.gripper_width is not None:
                columns[GRIPPER_WIDTH_KEY] = np.asarray(r.gripper_width, np.float32)
            if r.ee_pose is not None:
                columns[EE_POSE_KEY] = np.asarray(r.ee_pose, np.float32).reshape(T, 16)
            columns[ACTION_KEY] = state[np.minimum(frame_index + 1, T - 1)]
        columns.update({"frame_index": frame_index, "episode_index": np.full(T, index, np.int64),
                        "index": self._total_frames + frame_index, "task_index": np.full(T, task_index, np.int64)})
        for key, values in columns.items():
            stats[key] = feature_stats(values)
        table = pa.table({k: vector_column(v, v.dtype) for k, v in columns.items()})

        size = self._data_path.stat().st_size if self._data_path is not None and self._data_path.exists() else 0
        if self._data_roll.needs_new(size):
            if self._data_writer is not None:
                self._data_writer.close()
            self._data_roll.advance()
            self._data_path = self._tmp / DATA_PATH.format(chunk_index=self._data_roll.chunk,
                                                           file_index=self._data_roll.file)
            self._data_path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = pq.ParquetWriter(self._data_path, table.schema, compression="snappy")
        self._data_writer.write_table(table)  # one row group per episode: readers can skip to it
        self._data_roll.episodes += 1

        row.update({"data/chunk_index": self._data_roll.chunk, "data/file_index": self._data_roll.file,
                    "dataset_from_index": self._total_frames, "dataset_to_index": self._total_frames + T,
                    "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        for key, st in stats.items():
            for name, value in st.items():
                row[f"stats/{key}/{name}"] = value
        self._episode_rows.append(row)
        self._episode_stats.append(stats)
        self._sidecar_index.append({"episode_index": index, "episode_id": ep.episode_id, "length": T,
                                    "success": ep.success,
                                    "sidecar": SIDECAR_EPISODE_DIR.format(episode_index=index)
                                    if self.options.sidecars else None})
        self._ids.add(ep.episode_id)
        self._total_frames += T
        return index

    # ------------------------------------------------------------------ finish
    def _write_meta(self) -> None:
        tmp = self._tmp
        n = len(self._episode_rows)
        if n:
            with atomic_path(tmp / TASKS_PATH) as p:
                pq.write_table(tasks_table(sorted(self._tasks, key=self._tasks.get)), p)
            with atomic_path(tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)) as p:
                pq.write_table(pa.Table.from_pylist(self._episode_rows), p)
        atomic_write_json(tmp / STATS_PATH, aggregate_stats(self._episode_stats))
        robot_type = self.robot_type or self._first_embodiment or None
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": n,
            "total_frames": self._total_frames,
            "total_tasks": len(self._tasks),
            "chunks_size": self.options.chunks_size,
            "data_files_size_in_mb": self.options.data_files_size_in_mb,
            "video_files_size_in_mb": self.options.video_files_size_in_mb,
            "fps": self._info_fps(),
            "splits": {"train": f"0:{n}"} if n else {},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if (self._schema and self._schema.cameras) else None,
            "features": self._features(),
        }
        atomic_write_json(tmp / INFO_PATH, info, indent=4)
        if self.options.sidecars:
            atomic_write_json(tmp / SIDECAR_INDEX, {"format": SIDECAR_INDEX_FORMAT, "version": SIDECAR_INDEX_VERSION,
                                                    "episodes": self._sidecar_index})

    def close(self) -> Path:
        """Finish the files, write the metadata and move the dataset into place; returns ``root``."""
        if self._state == "closed":
            return self.root
        if self._state != "open":
            self.abort()
            raise OutputError(self.root, f"the writer is {self._state}; the dataset was discarded")
        try:
            for video in self._videos.values():
                video.close()
            if self._data_writer is not None:
                self._data_writer.close()
            self._write_meta()
            commit_directory(self._tmp, self.root, overwrite=self.overwrite)
        except BaseException:
            self.abort()
            raise
        self._state = "closed"
        return self.root

    def abort(self) -> None:
        """Discard everything written so far; ``root`` stays as it was."""
        for video in self._videos.values():
            try:
                video.close()
            except Exception:  # noqa: BLE001 - discarding anyway
                pass
        if self._data_writer is not None:
            try:
                self._data_writer.close()
            except Exception:  # noqa: BLE001
                pass
        abort_directory(self._tmp)
        self._state = "aborted"


def write_dataset(root: str | Path, episodes: Iterable[Episode], fps: float, robot_type: str = "",
                  overwrite: bool = False, options: WriterOptions | None = None, progress: bool = False) -> Path:
    """Write all ``episodes`` into a new LeRobot v3.0 dataset at ``root`` (see ``LeRobotWriter``)."""
    with LeRobotWriter(root, fps, robot_type, overwrite, options) as writer:
        if progress:
            episodes = tqdm(episodes, desc="writing episodes", unit="episode")
        for ep in episodes:
            writer.add_episode(ep)
    return Path(root)
