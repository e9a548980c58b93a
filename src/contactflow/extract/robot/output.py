"""Stage 12: the output files of one episode, written atomically.

``<out>/flows/<id>.cflow.safetensors`` (contact flow, camera frame; ``contactflow.core.io``),
``<out>/masks/<id>.agentmask.npz`` (``packed``: the (T, H, W) bool agent masks bit-packed along
the last axis, ``shape``), ``<out>/qc/<id>.qc.json`` (the QC record).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from contactflow.core.agent_masks import encode_agent_masks, load_agent_masks  # noqa: F401 (load_agent_masks: re-exported)
from contactflow.core.atomic import atomic_write_bytes, atomic_write_json
from contactflow.core.io import save_flow


def safe_name(episode_id: str) -> str:
    """A file-name-safe version of an episode id."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", str(episode_id)) or "episode"


def output_paths(out_dir: str | Path, episode_id: str) -> dict[str, Path]:
    out, name = Path(out_dir), safe_name(episode_id)
    return {"flow": out / "flows" / f"{name}.cflow.safetensors", "agent_masks": out / "masks" / f"{name}.agentmask.npz",
            "qc": out / "qc" / f"{name}.qc.json"}


def write_outputs(out_dir: str | Path, episode_id: str, flow, agent_masks: np.ndarray | None,
                  qc: dict) -> dict[str, str]:
    """Write the episode's files (each atomically; the QC record last) and return their paths."""
    paths = output_paths(out_dir, episode_id)
    written = {}
    if flow is not None:
        save_flow(paths["flow"], flow)
        written["flow"] = str(paths["flow"])
    if agent_masks is not None:
        atomic_write_bytes(paths["agent_masks"], encode_agent_masks(agent_masks))
        written["agent_masks"] = str(paths["agent_masks"])
    atomic_write_json(paths["qc"], json.loads(json.dumps(qc, default=_json_default)))
    written["qc"] = str(paths["qc"])
    return written


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
