"""LeRobot datasets: write Episodes as LeRobot v3.0 (``writer``), read v3.0 and v2.x back as
Episodes (``reader``); ``stats`` computes ``meta/stats.json``, ``layout`` holds the paths and columns.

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

from contactflow.data.lerobot.layout import (
    CODEBASE_VERSION,
    NOMINAL_FOV_Y_DEG,
    READABLE_VERSIONS,
)
from contactflow.data.lerobot.reader import EncodedImageFrames, EpisodeEntry, LeRobotDataset
from contactflow.data.lerobot.stats import aggregate_stats
from contactflow.data.lerobot.writer import DatasetExistsError, LeRobotWriter, WriterOptions, write_dataset

__all__ = [
    "CODEBASE_VERSION", "NOMINAL_FOV_Y_DEG", "READABLE_VERSIONS", "DatasetExistsError", "EncodedImageFrames",
    "EpisodeEntry", "LeRobotDataset", "LeRobotWriter", "WriterOptions", "aggregate_stats", "write_dataset",
]
