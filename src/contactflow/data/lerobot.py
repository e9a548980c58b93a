"""LeRobot datasets: write Episodes as LeRobot v3.0, read v3.0 and v2.x back as Episodes.

Layout written (huggingface/lerobot ``CODEBASE_VERSION = "v3.0"``; see docs/data.md)::

    meta/info.json                                   schema, fps, totals, path templates
    meta/stats.json                                  per-feature min/max/mean/std/count
    meta/tasks.parquet                               task (pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode: length, tasks,
                                                     dataset_from_index/to_index, data/..., videos/<key>/...
    data/chunk-CCC/file-FFF.parquet                  one row per frame, many episodes per file
    videos/observation.images.<cam>/chunk-CCC/file-FFF.mp4   h264, many episodes per file
    contactflow/dataset.json                         our sidecar index (format "contactflow.dataset")
    contactflow/episode_XXXXXX/...                   our per-episode sidecar (contactflow.data.sidecar)

Per-frame columns: ``timestamp`` (float32, ``frame_index / fps``), ``frame_index``,
``episode_index``, ``index`` (global frame), ``task_index`` (int64); with a robot,
``observation.state`` = joint positions followed by the gripper state (float32, J + 1),
``observation.gripper_state`` (float32, 0 open .. 1 closed), ``observation.gripper_width``
(meters, when known), ``observation.ee_pose`` (the 4x4 ``T_world_ee`` flattened row-major, 16) and
``action`` = the *next* frame's ``observation.state`` (the last frame repeats its own state).
The float32 columns serve LeRobot consumers; our reader takes the exact float64 values from the
sidecar when it is there.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contactflow.core.atomic import (
    OutputError,
    abort_directory,
    atomic_path,
    atomic_write_json,
    begin_directory,
    commit_directory,
)
from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.video import VideoAppender, VideoEncoding
from contactflow.data.episode import CameraStream, Episode, RobotTrack
from contactflow.data.frames import VideoFrames
from contactflow.data.sidecar import check_name, read_episode_sidecar, read_json, write_episode_sidecar

CODEBASE_VERSION = "v3.0"
READABLE_VERSIONS = ("v2.0", "v2.1", "v3.0")

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
LEGACY_EPISODES_PATH = "meta/episodes.jsonl"
LEGACY_TASKS_PATH = "meta/tasks.jsonl"

SIDECAR_INDEX = "contactflow/dataset.json"
SIDECAR_EPISODE_DIR = "contactflow/episode_{episode_index:06d}"
SIDECAR_INDEX_FORMAT = "contactflow.dataset"
SIDECAR_INDEX_VERSION = 1

IMAGES_PREFIX = "observation.images."
STATE_KEY = "observation.state"
GRIPPER_KEY = "observation.gripper_state"
GRIPPER_WIDTH_KEY = "observation.gripper_width"
EE_POSE_KEY = "observation.ee_pose"
ACTION_KEY = "action"
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
NOMINAL_FOV_Y_DEG = 60.0
"""Vertical field of view of the stand-in camera given to uncalibrated cameras."""

DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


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


# ---------------------------------------------------------------------- statistics
def _stats(values: np.ndarray) -> dict:
    """LeRobot per-feature statistics of (T, d) values over the frame axis."""
    x = np.asarray(values, np.float64).reshape(len(values), -1)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [int(len(x))]}


class _ImageStats:
    """Running per-channel statistics of RGB frames in [0, 1], LeRobot's (3, 1, 1) shape."""

    def __init__(self, step: int):
        self.step = step
        self.n = 0
        self.sum = np.zeros(3)
        self.sumsq = np.zeros(3)
        self.min = np.full(3, np.inf)
        self.max = np.full(3, -np.inf)
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        px = frame[:: self.step, :: self.step].reshape(-1, 3).astype(np.float64) / 255.0
        self.n += len(px)
        self.sum += px.sum(0)
        self.sumsq += (px**2).sum(0)
        self.min = np.minimum(self.min, px.min(0))
        self.max = np.maximum(self.max, px.max(0))
        self.frames += 1

    def result(self) -> dict:
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sumsq / self.n - mean**2, 0.0))
        shape = lambda v: np.asarray(v).reshape(3, 1, 1).tolist()  # noqa: E731
        return {"min": shape(self.min), "max": shape(self.max), "mean": shape(mean), "std": shape(std),
                "count": [self.frames]}


def aggregate_stats(per_episode: list[dict]) -> dict:
    """Combine per-episode statistics (count-weighted mean, pooled variance, global min/max)."""
    out = {}
    for key in per_episode[0] if per_episode else []:
        parts = [s[key] for s in per_episode if key in s]
        counts = np.array([p["count"][0] for p in parts], np.float64)
        means = np.array([p["mean"] for p in parts], np.float64)
        stds = np.array([p["std"] for p in parts], np.float64)
        w = (counts / counts.sum()).reshape(-1, *([1] * (means.ndim - 1)))
        mean = (w * means).sum(0)
        var = (w * (stds**2 + (means - mean) ** 2)).sum(0)
        out[key] = {"min": np.min([p["min"] for p in parts], 0).tolist(),
                    "max": np.max([p["max"] for p in parts], 0).tolist(),
                    "mean": mean.tolist(), "std": np.sqrt(var).tolist(), "count": [int(counts.sum())]}
    return out


# ---------------------------------------------------------------------- parquet helpers
def _vector_column(values: np.ndarray, dtype):
    import pyarrow as pa

    values = np.ascontiguousarray(values, dtype=dtype)
    if values.ndim == 1:
        return pa.array(values)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def _tasks_table(tasks: list[str]):
    """``meta/tasks.parquet`` as LeRobot writes it with pandas: column task_index, index "task"."""
    import pyarrow as pa

    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _read_parquet(path: Path, filters=None):
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise FileFormatError(path, "parquet file not found")
    try:
        return pq.read_table(path, filters=filters)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise FileFormatError(path, f"not a readable parquet file: {exc}") from exc


def _column_array(table, name: str, path: Path) -> np.ndarray:
    """A parquet column as a numpy array; list columns become (rows, d) arrays."""
    import pyarrow as pa

    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        rows = col.to_pylist()
        try:
            return np.asarray(rows, dtype=np.float64 if rows and not isinstance(rows[0][0], int) else None)
        except (ValueError, TypeError, IndexError) as exc:
            raise FileFormatError(path, f"column '{name}' has rows of unequal length") from exc
    if pa.types.is_struct(col.type):
        return np.asarray(col.to_pylist(), dtype=object)
    return col.to_numpy(zero_copy_only=False)


# ---------------------------------------------------------------------- writer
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
        import pyarrow as pa
        import pyarrow.parquet as pq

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
            image_stats = _ImageStats(self.options.image_stats_step)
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
            stats[key] = _stats(values)
        table = pa.table({k: _vector_column(v, v.dtype) for k, v in columns.items()})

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
        import pyarrow as pa
        import pyarrow.parquet as pq

        tmp = self._tmp
        n = len(self._episode_rows)
        if n:
            with atomic_path(tmp / TASKS_PATH) as p:
                pq.write_table(_tasks_table(sorted(self._tasks, key=self._tasks.get)), p)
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
            from tqdm import tqdm

            episodes = tqdm(episodes, desc="writing episodes", unit="episode")
        for ep in episodes:
            writer.add_episode(ep)
    return Path(root)


# ---------------------------------------------------------------------- reader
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
        import io

        from PIL import Image, UnidentifiedImageError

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
        table = _read_parquet(path)
        if "task_index" not in table.column_names or "task" not in table.column_names:
            raise FileFormatError(path, f"expected columns task_index and task, found {table.column_names}")
        return dict(zip(table.column("task_index").to_pylist(), table.column("task").to_pylist()))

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
            table = _read_parquet(path)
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
        table = _read_parquet(e.data_path, filters=[("episode_index", "=", e.index)])
        if "episode_index" not in table.column_names:
            raise FileFormatError(e.data_path, "no 'episode_index' column")
        if table.num_rows != e.length:
            raise ValidationError(f"rows of episode {e.index}", f"{e.length} (its length in the metadata)",
                                  f"{table.num_rows}", e.data_path)
        cols = {name: _column_array(table, name, e.data_path) for name in table.column_names}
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
