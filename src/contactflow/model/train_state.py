"""Training checkpoints that load without running code, and that are complete or absent.

A checkpoint is a folder ``checkpoint-<step>``:

- ``trainable.safetensors``: the trained parameters;
- ``optimizer.safetensors`` + ``optimizer.json``, ``scheduler.json``, ``rng_<process>.safetensors``
  + ``rng_<process>.json``: the optimizer, LR-schedule and RNG states, tensors in safetensors and
  the rest as plain JSON (:func:`save_state` / :func:`load_state` rebuild only dicts, lists,
  tuples, numbers, strings, tensors and numpy arrays: nothing is unpickled);
- ``state.json`` (written last): step, config and the size and SHA-256 of every other file.

It is written into ``checkpoint-<step>.tmp-save`` and renamed into place when complete, so a crash
(``kill -9`` included) leaves either a complete checkpoint or a ``*.tmp-*`` folder that nothing
reads. :func:`verify_checkpoint` checks a folder against its ``state.json``;
:func:`find_complete` picks the newest checkpoint that passes (``--resume latest``) and reports
the ones it passed over.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import numpy as np
import torch

from contactflow.core.atomic import TMP_MARKER
from contactflow.core.errors import FileFormatError

STATE = "state.json"
CHECKPOINT_RE = re.compile(r"^checkpoint-(\d+)$")
PARTIAL_SUFFIX = TMP_MARKER + "save"


# ------------------------------------------------------------------ code-free state files
def _flatten(obj, tensors: dict, prefix: str):
    if isinstance(obj, torch.Tensor):
        key = f"t{len(tensors)}"
        tensors[key] = obj.detach().cpu().contiguous().clone()
        return {"__tensor__": key}
    if isinstance(obj, np.ndarray):
        key = f"t{len(tensors)}"
        tensors[key] = torch.from_numpy(np.ascontiguousarray(obj).astype(np.int64) if obj.dtype.kind in "ui"
                                        else np.ascontiguousarray(obj))
        return {"__ndarray__": key, "dtype": str(obj.dtype)}
    if isinstance(obj, dict):
        if all(isinstance(k, str) for k in obj) and not any(k.startswith("__") for k in obj):
            return {k: _flatten(v, tensors, f"{prefix}.{k}") for k, v in obj.items()}
        return {"__items__": [[_flatten(k, tensors, prefix), _flatten(v, tensors, f"{prefix}.{k}")]
                              for k, v in obj.items()]}
    if isinstance(obj, tuple):
        return {"__tuple__": [_flatten(v, tensors, prefix) for v in obj]}
    if isinstance(obj, list):
        return [_flatten(v, tensors, prefix) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"{prefix}: cannot store a {type(obj).__name__} without pickling")


def _unflatten(obj, tensors: dict, path: Path):
    if isinstance(obj, list):
        return [_unflatten(v, tensors, path) for v in obj]
    if not isinstance(obj, dict):
        return obj
    if "__tensor__" in obj or "__ndarray__" in obj:
        key = obj.get("__tensor__", obj.get("__ndarray__"))
        if key not in tensors:
            raise FileFormatError(path, f"refers to tensor {key!r} that its .safetensors file lacks")
        t = tensors[key]
        return t if "__tensor__" in obj else t.numpy().astype(np.dtype(obj["dtype"]))
    if "__tuple__" in obj:
        return tuple(_unflatten(v, tensors, path) for v in obj["__tuple__"])
    if "__items__" in obj:
        return {_unflatten(k, tensors, path): _unflatten(v, tensors, path) for k, v in obj["__items__"]}
    return {k: _unflatten(v, tensors, path) for k, v in obj.items()}


def save_state(folder: Path, name: str, obj) -> list[str]:
    """Write ``obj`` as ``<name>.json`` (+ ``<name>.safetensors`` when it holds tensors); returns the file names."""
    from safetensors.torch import save_file

    tensors: dict[str, torch.Tensor] = {}
    skeleton = _flatten(obj, tensors, name)
    files = [f"{name}.json"]
    (folder / f"{name}.json").write_text(json.dumps(skeleton))
    if tensors:
        save_file(tensors, str(folder / f"{name}.safetensors"))
        files.append(f"{name}.safetensors")
    return files


def load_state(folder: Path, name: str):
    """Read what :func:`save_state` wrote (no unpickling; a damaged file raises FileFormatError)."""
    path = folder / f"{name}.json"
    try:
        skeleton = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise FileFormatError(path, "missing from the checkpoint") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FileFormatError(path, f"damaged or truncated ({exc})") from exc
    tensors = {}
    st = folder / f"{name}.safetensors"
    if st.exists():
        tensors = load_tensors(st)
    return _unflatten(skeleton, tensors, path)


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    """A safetensors file's tensors; a missing, truncated or foreign file raises FileFormatError."""
    from safetensors.torch import load_file

    if not path.is_file():
        raise FileFormatError(path, "missing from the checkpoint")
    try:
        return load_file(str(path))
    except Exception as exc:  # noqa: BLE001 - safetensors raises its own error types for damaged files
        raise FileFormatError(path, f"damaged or truncated safetensors file ({type(exc).__name__}: "
                                    f"{' '.join(str(exc).split())[:200]})") from exc


# ------------------------------------------------------------------ completeness
def file_digest(path: Path) -> dict:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return {"bytes": path.stat().st_size, "sha256": h.hexdigest()}


def write_state(folder: Path, step: int, config: dict) -> None:
    """Write ``state.json`` last: the step, the config and the digest of every other file."""
    files = {p.name: file_digest(p) for p in sorted(folder.iterdir()) if p.is_file() and p.name != STATE}
    text = json.dumps({"step": int(step), "config": config, "files": files}, indent=2)
    with open(folder / STATE, "w") as f:
        f.write(text)
        f.flush()
        import os

        os.fsync(f.fileno())


def verify_checkpoint(path: Path) -> dict:
    """The checkpoint's ``state.json`` when every file it lists is present and intact.

    Raises:
        FileFormatError: not a checkpoint, ``state.json`` damaged, a file missing, truncated or changed.
    """
    path = Path(path)
    state_path = path / STATE
    if not path.is_dir():
        raise FileFormatError(path, "resume checkpoint not found")
    if not state_path.is_file():
        raise FileFormatError(path, "not a complete training checkpoint (no state.json)")
    try:
        state = json.loads(state_path.read_text())
        int(state["step"])
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(state_path, f"damaged or truncated ({type(exc).__name__})") from exc
    for name, want in (state.get("files") or {}).items():
        f = path / name
        if not f.is_file():
            raise FileFormatError(f, "missing from the checkpoint")
        if f.stat().st_size != want["bytes"]:
            raise FileFormatError(f, f"truncated or changed: {f.stat().st_size} bytes, the checkpoint recorded "
                                     f"{want['bytes']}")
        if file_digest(f)["sha256"] != want["sha256"]:
            raise FileFormatError(f, "changed since the checkpoint was written (SHA-256 differs)")
    return state


def checkpoints(out: Path) -> list[Path]:
    """The ``checkpoint-<step>`` folders of ``out``, oldest first (temporary ones excluded)."""
    found = [p for p in Path(out).glob("checkpoint-*") if p.is_dir() and CHECKPOINT_RE.match(p.name)]
    return sorted(found, key=lambda p: int(CHECKPOINT_RE.match(p.name).group(1)))


def find_complete(out: Path) -> tuple[Path | None, list[str]]:
    """The newest complete checkpoint of ``out`` and why each newer one was passed over."""
    passed = []
    for path in reversed(checkpoints(out)):
        try:
            verify_checkpoint(path)
            return path, passed
        except FileFormatError as exc:
            passed.append(f"{path.name}: {exc.problem}")
    return None, passed


def remove_partial(out: Path) -> list[Path]:
    """Delete ``checkpoint-*.tmp-*`` folders a crash left behind; returns them."""
    stale = [p for p in Path(out).glob(f"checkpoint-*{TMP_MARKER}*") if p.is_dir()]
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)
    return stale
