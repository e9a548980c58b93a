"""LeRobot v3.0 layout: path templates, column names, schema constants, and the parquet helpers
the writer and the reader share (``contactflow.data.lerobot`` has the layout picture)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from contactflow.core.errors import FileFormatError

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


def vector_column(values: np.ndarray, dtype):
    values = np.ascontiguousarray(values, dtype=dtype)
    if values.ndim == 1:
        return pa.array(values)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def tasks_table(tasks: list[str]):
    """``meta/tasks.parquet`` as LeRobot writes it with pandas: column task_index, index "task"."""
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


def read_parquet(path: Path, filters=None):
    if not path.is_file():
        raise FileFormatError(path, "parquet file not found")
    try:
        return pq.read_table(path, filters=filters)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise FileFormatError(path, f"not a readable parquet file: {exc}") from exc


def column_array(table, name: str, path: Path) -> np.ndarray:
    """A parquet column as a numpy array; list columns become (rows, d) arrays."""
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
