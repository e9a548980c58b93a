"""Persistence of a ContactFlow: one self-describing, versioned safetensors file per clip.

File layout (extension ``.cflow.safetensors``; no pickle anywhere):

- tensors: ``points`` (N, 7) float32, ``offsets`` (T + 1,) int64, ``track_ids`` (N,) int64,
  ``agent_ids`` (N,) int16;
- string metadata: ``format`` = ``"contactflow.contact_flow"``, ``version`` (integer, currently
  1), ``fps`` (repr of a float, exact), ``camera`` (JSON of :meth:`Camera.to_dict` or ``"null"``),
  ``agents`` (JSON list of labels), ``coordinate_frame``, ``metadata`` (JSON provenance).

Writes are atomic (a temporary file in the same directory, then ``os.replace``). Loading checks
the container (truncated, foreign, newer version) and then every field through the same
validation as the constructor; failures raise :class:`FileFormatError` or
:class:`ValidationError` naming the file and the field.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import safetensors.numpy
from safetensors import SafetensorError

from contactflow.core.atomic import atomic_write_bytes
from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.flow import ContactFlow

FORMAT_NAME = "contactflow.contact_flow"
FORMAT_VERSION = 1
FLOW_SUFFIX = ".cflow.safetensors"
TENSORS = {"points": ("F32", 2), "offsets": ("I64", 1), "track_ids": ("I64", 1), "agent_ids": ("I16", 1)}
METADATA_KEYS = ("format", "version", "fps", "camera", "agents", "coordinate_frame", "metadata")


def encode_flow(flow: ContactFlow) -> bytes:
    """The file contents of ``flow`` (safetensors bytes)."""
    tensors = {
        "points": np.ascontiguousarray(flow.points, np.float32),
        "offsets": np.ascontiguousarray(flow.offsets, np.int64),
        "track_ids": np.ascontiguousarray(flow.track_ids, np.int64),
        "agent_ids": np.ascontiguousarray(flow.agent_ids, np.int16),
    }
    metadata = {
        "format": FORMAT_NAME,
        "version": str(FORMAT_VERSION),
        "fps": repr(float(flow.fps)),
        "camera": json.dumps(None if flow.camera is None else flow.camera.to_dict()),
        "agents": json.dumps(list(flow.agents)),
        "coordinate_frame": flow.coordinate_frame,
        "metadata": json.dumps(flow.metadata),
    }
    return safetensors.numpy.save(tensors, metadata=metadata)


def save_flow(path: str | Path, flow: ContactFlow) -> Path:
    """Write ``flow`` to ``path`` (conventionally ``*.cflow.safetensors``), atomically."""
    return atomic_write_bytes(path, encode_flow(flow))


def _read_header(path: Path, data: bytes) -> dict:
    if len(data) < 8:
        raise FileFormatError(path, f"truncated or not a safetensors file ({len(data)} bytes)")
    (header_len,) = struct.unpack("<Q", data[:8])
    if header_len > len(data) - 8:
        raise FileFormatError(path, f"not a contact flow file, or truncated (its first 8 bytes announce a "
                                    f"{header_len}-byte safetensors header, {len(data) - 8} bytes follow)")
    try:
        header = json.loads(data[8:8 + header_len].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(path, f"not a safetensors file (unreadable header: {exc})") from exc
    if not isinstance(header, dict):
        raise FileFormatError(path, "not a safetensors file (header is not a JSON object)")
    meta = header.get("__metadata__") or {}
    if meta.get("format") != FORMAT_NAME:
        raise FileFormatError(path, f"not a contact flow file (metadata 'format' is {meta.get('format')!r}, "
                                    f"expected {FORMAT_NAME!r})")
    try:
        version = int(meta.get("version", ""))
    except ValueError as exc:
        raise FileFormatError(path, f"metadata 'version' is {meta.get('version')!r}, expected an integer") from exc
    if version > FORMAT_VERSION:
        raise FileFormatError(path, f"format version {version} is newer than this contactflow supports "
                                    f"({FORMAT_VERSION}); upgrade contactflow")
    if version < 1:
        raise FileFormatError(path, f"format version {version} is not valid")
    for key in METADATA_KEYS:
        if key not in meta:
            raise FileFormatError(path, f"metadata '{key}' is missing")
    end = 8 + header_len
    for name, (dtype, ndim) in TENSORS.items():
        info = header.get(name)
        if not isinstance(info, dict):
            raise FileFormatError(path, f"tensor '{name}' is missing")
        if info.get("dtype") != dtype or len(info.get("shape", ())) != ndim:
            raise ValidationError(name, f"dtype {dtype} with {ndim} dimension(s)",
                                  f"dtype {info.get('dtype')} with shape {info.get('shape')}", path)
    try:
        data_end = max(int(v["data_offsets"][1]) for k, v in header.items() if k != "__metadata__")
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise FileFormatError(path, f"not a safetensors file (bad tensor entry in the header: {exc!r})") from exc
    if end + data_end > len(data):
        raise FileFormatError(path, f"truncated file ({len(data)} bytes, tensors need {end + data_end})")
    return header


def _json_field(path: Path, meta: dict, key: str):
    try:
        return json.loads(meta[key])
    except json.JSONDecodeError as exc:
        raise ValidationError(key, "JSON text", repr(meta[key][:80]), path) from exc


def decode_flow(data: bytes, path: str | Path = "<bytes>") -> ContactFlow:
    """Parse and validate file contents (see :func:`load_flow`)."""
    path = Path(path)
    header = _read_header(path, data)
    meta = header["__metadata__"]
    try:
        tensors = safetensors.numpy.load(data)
    except (SafetensorError, ValueError) as exc:
        raise FileFormatError(path, f"corrupt tensor data: {exc}") from exc
    try:
        fps = float(meta["fps"])
    except ValueError as exc:
        raise ValidationError("fps", "a number", repr(meta["fps"]), path) from exc
    cam_dict = _json_field(path, meta, "camera")
    if cam_dict is not None and not isinstance(cam_dict, dict):
        raise ValidationError("camera", "a camera JSON object or null", type(cam_dict).__name__, path)
    try:
        camera = None if cam_dict is None else Camera.from_dict(cam_dict, source=path)
    except ValidationError:
        raise
    except (TypeError, ValueError) as exc:
        raise ValidationError("camera", "K (3x3), width, height, T_world_cam (4x4) numbers", str(exc)[:120],
                              path) from exc
    agents = _json_field(path, meta, "agents")
    if not isinstance(agents, list) or not all(isinstance(a, str) for a in agents):
        raise ValidationError("agents", "a JSON list of labels", repr(meta["agents"][:80]), path)
    metadata = _json_field(path, meta, "metadata")
    if not isinstance(metadata, dict):
        raise ValidationError("metadata", "a JSON object", type(metadata).__name__, path)
    pts = tensors["points"]
    if pts.ndim != 2 or pts.shape[1] != 7:
        raise ValidationError("points", "shape (N, 7)", f"shape {pts.shape}", path)
    try:
        return ContactFlow(pts, tensors["offsets"], fps, camera, tensors["track_ids"], tensors["agent_ids"],
                           tuple(agents), meta["coordinate_frame"], metadata)
    except ValidationError as exc:
        raise ValidationError(exc.field, exc.expected, exc.found, path) from exc


def load_flow(path: str | Path) -> ContactFlow:
    """Read and validate a contact flow file written by :func:`save_flow`.

    Raises:
        FileFormatError: missing, truncated, foreign (another safetensors file or random bytes),
            or written by a newer format version.
        ValidationError: a field is invalid (NaN/inf, w outside [0, 1], non-monotone offsets,
            bad camera K, ...); the message names the file and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "contact flow file not found")
    return decode_flow(path.read_bytes(), path)
