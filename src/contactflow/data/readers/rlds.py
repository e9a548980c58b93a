"""RLDS datasets (TFDS prepared TFRecord folders) read as Episodes, without TensorFlow.

Layout of a TFDS prepared dataset (what ``tfds.builder(...).download_and_prepare`` writes and how
DROID (``droid``, ``droid_100``) and OpenVLA's regenerated LIBERO (``libero_*_no_noops``) are
distributed)::

    <name>/<version>/dataset_info.json       splits: name, shardLengths, filepathTemplate; fileFormat
    <name>/<version>/features.json           the FeaturesDict: shapes, dtypes, image encodings
    <name>/<version>/<name>-<split>.tfrecord-00000-of-000NN

Each record is one episode, a ``tf.train.Example`` whose keys are the flattened feature paths:
``steps/observation/image`` (bytes list, one encoded image per step), ``steps/action`` (float
list, T * 7), ``steps/is_first`` (int64 list), ``episode_metadata/file_path`` (bytes) ...
TFRecord framing: uint64 length, uint32 masked crc32c of the length, the data, uint32 masked
crc32c of the data; both checksums are verified.

What is read here:

- ``TFRecordShard``: the framing, with an index of record offsets built from the headers only
  (a record is read, and its data checksum checked, when its episode is loaded).
- ``parse_example``: ``tf.train.Example`` decoded with the ``protobuf`` package from descriptors
  built in code (no generated ``*_pb2`` module, no TensorFlow).
- ``read_features``: ``features.json`` flattened to ``{key: RldsFeature}``; every record is
  checked against it (value counts, dtypes, decoded image sizes).
- ``RldsDataset`` (any RLDS dataset: RGB cameras with nominal pinholes, no robot),
  ``RldsLiberoDataset`` (OpenVLA's LIBERO: ``state`` = eef pos + axis-angle + 2 finger joints, as
  LIBERO's ``ee_states`` + ``gripper_states``) and ``RldsDroidDataset`` (DROID: the raw release's
  conventions, ``contactflow.data.readers.droid``).

RLDS stores no depth and no camera calibration; see docs/readers.md ("RLDS").
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError, require
from contactflow.core.transforms import pose_from_axis_angle, pose_from_euler6
from contactflow.data.calibration import calibrate_episode, read_calibration
from contactflow.data.embodiments import EMBODIMENTS
from contactflow.data.episode import CameraStream, Episode, RobotTrack
from contactflow.data.lerobot import NOMINAL_FOV_Y_DEG
from contactflow.data.lerobot.reader import EncodedImageFrames
from contactflow.data.readers.droid import (
    DroidConfig,
    _entry_intrinsics,
    _JsonByEpisode,
    _warn_uncalibrated,
    camera_poses_from_extrinsics,
    check_6vec,
    check_principal_point,
    robot_track,
    scaled_camera,
)
from contactflow.data.readers.libero import (
    LIBERO_FPS,
    PANDA_JOINT_NAMES,
    PANDA_OPEN_WIDTH,
    RIGHT_HAND_TO_GRIP_SITE,
    gripper_state_from_fingers,
)
from contactflow.data.readers.listing import ListedEpisodes
from contactflow.data.sidecar import read_json

RLDS_DEFAULT_FPS = 10.0
"""Frame rate assumed for an RLDS dataset of unknown origin (RLDS stores none; most Open
X-Embodiment datasets are 10 Hz). ``RldsDataset(fps=...)`` sets it; ``metadata["rlds"]
["fps_assumed"]`` says when it was assumed."""

RLDS_KINDS = ("rlds_libero", "rlds_droid", "rlds")

LIBERO_CAMERAS = (("steps/observation/image", "agentview"), ("steps/observation/wrist_image", "eye_in_hand"))
"""OpenVLA's LIBERO image features -> camera names of the LIBERO hdf5 reader (robosuite's
``agentview`` and ``robot0_eye_in_hand``), so that one calibration JSON serves both."""

DROID_CAMERAS = (("steps/observation/exterior_image_1_left", "exterior_1_left"),
                 ("steps/observation/exterior_image_2_left", "exterior_2_left"),
                 ("steps/observation/wrist_image_left", "wrist_left"))
"""DROID's RLDS image features -> camera names of the LeRobot port (the same calibration keys)."""


# ---------------------------------------------------------------------- crc32c (Castagnoli)
_POLY = 0x82F63B78  # reflected Castagnoli polynomial


def _crc_table() -> np.ndarray:
    t = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        t = np.where(t & 1, (t >> 1) ^ np.uint32(_POLY), t >> 1).astype(np.uint32)
    return t


_TABLE = _crc_table()
_TABLE_LIST = [int(x) for x in _TABLE]


@lru_cache(maxsize=8)
def _zeros_operator(n: int) -> tuple[list[int], ...]:
    """Byte tables of the linear map "register after ``n`` zero bytes" (the register's four bytes
    looked up separately and XORed)."""
    c = np.array([1 << b for b in range(32)], np.uint32)
    for _ in range(n):
        c = _TABLE[c & 0xFF] ^ (c >> 8)
    v = np.arange(256, dtype=np.uint32)
    tables = []
    for k in range(4):
        acc = np.zeros(256, np.uint32)
        for b in range(8):
            acc ^= np.where((v >> b) & 1, c[8 * k + b], 0).astype(np.uint32)
        tables.append([int(x) for x in acc])
    return tuple(tables)


def crc32c(data: bytes) -> int:
    """CRC-32C of ``data`` (iSCSI / TFRecord), vectorized with numpy.

    The data is cut into lanes of equal length whose register values (from zero) are computed
    side by side; CRC registers are linear, so they are chained with the "n zero bytes" operator.
    About 30 MB/s on one core (pure Python table lookups: about 3 MB/s)."""
    buf = np.frombuffer(data, np.uint8)
    lane = 1 << min(10, max(6, int(np.log2(max(len(buf), 1)) / 2)))  # ~sqrt(size): few numpy steps, few lanes
    n = len(buf) // lane
    c = 0xFFFFFFFF
    rest = buf
    if n >= 8:
        lanes = np.ascontiguousarray(buf[: n * lane].reshape(n, lane).T).astype(np.uint32)
        reg = np.zeros(n, np.uint32)
        idx = np.empty_like(reg)
        for j in range(lane):
            np.bitwise_xor(reg, lanes[j], out=idx)
            np.bitwise_and(idx, 0xFF, out=idx)
            reg >>= 8
            reg ^= _TABLE.take(idx)
        t0, t1, t2, t3 = _zeros_operator(lane)
        for x in reg.tolist():
            c = t0[c & 255] ^ t1[(c >> 8) & 255] ^ t2[(c >> 16) & 255] ^ t3[c >> 24] ^ x
        rest = buf[n * lane:]
    table = _TABLE_LIST
    for b in rest.tobytes():
        c = table[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def masked_crc32c(data: bytes) -> int:
    """TFRecord's masked CRC: ``((crc >> 15) | (crc << 17)) + 0xa282ead8`` (mod 2**32)."""
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


# ---------------------------------------------------------------------- TFRecord framing
class TFRecordShard:
    """One TFRecord file: records found from their headers, read and checked one at a time."""

    def __init__(self, path: str | Path, expected_records: int | None = None):
        self.path = Path(path)
        self.expected_records = expected_records
        self._index: list[tuple[int, int]] | None = None

    def index(self) -> list[tuple[int, int]]:
        """``[(data offset, data length)]`` of every record (headers read, length CRCs checked)."""
        if self._index is not None:
            return self._index
        if not self.path.is_file():
            raise FileFormatError(self.path, "TFRecord shard not found")
        size = self.path.stat().st_size
        out, pos = [], 0
        with open(self.path, "rb") as f:
            while pos < size:
                header = f.read(12)
                i = len(out)
                if len(header) < 12:
                    raise FileFormatError(self.path, f"record {i} at byte {pos}: truncated header (expected 12 "
                                                     f"bytes: length + length crc, found {len(header)})")
                (length,), (crc,) = struct.unpack("<Q", header[:8]), struct.unpack("<I", header[8:])
                if masked_crc32c(header[:8]) != crc:
                    raise FileFormatError(self.path, f"record {i} at byte {pos}: length crc mismatch (expected "
                                                     f"{masked_crc32c(header[:8]):#010x}, found {crc:#010x}): "
                                                     "not a TFRecord file or a damaged one")
                end = pos + 12 + length + 4
                if end > size:
                    raise FileFormatError(self.path, f"record {i} at byte {pos}: truncated (expected {length} data "
                                                     f"bytes + 4 crc bytes, found {size - pos - 12})")
                out.append((pos + 12, length))
                pos = end
                f.seek(pos)
        if self.expected_records is not None and len(out) != self.expected_records:
            raise FileFormatError(self.path, f"expected {self.expected_records} records (dataset_info.json "
                                             f"shardLengths), found {len(out)}")
        self._index = out
        return out

    def __len__(self) -> int:
        return len(self.index())

    def read(self, i: int) -> bytes:
        """Record ``i``'s data, its masked crc32c checked."""
        offset, length = self.index()[i]
        with open(self.path, "rb") as f:
            f.seek(offset)
            data = f.read(length + 4)
        if len(data) < length + 4:
            raise FileFormatError(self.path, f"record {i}: truncated (expected {length + 4} bytes, found {len(data)})")
        (crc,) = struct.unpack("<I", data[length:])
        data = data[:length]
        if masked_crc32c(data) != crc:
            raise FileFormatError(self.path, f"record {i}: data crc mismatch (expected {masked_crc32c(data):#010x}, "
                                             f"found {crc:#010x}): the record is damaged")
        return data


# ---------------------------------------------------------------------- tf.train.Example
@lru_cache(maxsize=1)
def _example_class():
    """``tensorflow.Example`` (tensorflow/core/example/{example,feature}.proto) as a protobuf class
    built from descriptors in a private pool."""
    require("google.protobuf", "readers", "reading RLDS (TFRecord) datasets")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="contactflow_tf_example.proto", package="tensorflow",
                                             syntax="proto3")

    def message(name, fields, nested=()):
        m = fdp.message_type.add(name=name)
        for n in nested:
            m.nested_type.add().CopyFrom(n)
        for fname, number, ftype, label, type_name, packed, oneof in fields:
            f = m.field.add(name=fname, number=number, type=ftype, label=label)
            if type_name:
                f.type_name = type_name
            if packed:
                f.options.packed = True
            if oneof is not None:
                f.oneof_index = oneof
        return m

    rep, opt = F.LABEL_REPEATED, F.LABEL_OPTIONAL
    message("BytesList", [("value", 1, F.TYPE_BYTES, rep, None, False, None)])
    message("FloatList", [("value", 1, F.TYPE_FLOAT, rep, None, True, None)])
    message("Int64List", [("value", 1, F.TYPE_INT64, rep, None, True, None)])
    feat = message("Feature", [("bytes_list", 1, F.TYPE_MESSAGE, opt, ".tensorflow.BytesList", False, 0),
                               ("float_list", 2, F.TYPE_MESSAGE, opt, ".tensorflow.FloatList", False, 0),
                               ("int64_list", 3, F.TYPE_MESSAGE, opt, ".tensorflow.Int64List", False, 0)])
    feat.oneof_decl.add(name="kind")
    entry = descriptor_pb2.DescriptorProto(name="FeatureEntry")
    entry.field.add(name="key", number=1, type=F.TYPE_STRING, label=opt)
    entry.field.add(name="value", number=2, type=F.TYPE_MESSAGE, label=opt, type_name=".tensorflow.Feature")
    entry.options.map_entry = True
    message("Features", [("feature", 1, F.TYPE_MESSAGE, rep, ".tensorflow.Features.FeatureEntry", False, None)],
            nested=[entry])
    message("Example", [("features", 1, F.TYPE_MESSAGE, opt, ".tensorflow.Features", False, None)])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    descriptor = pool.FindMessageTypeByName("tensorflow.Example")
    if hasattr(message_factory, "GetMessageClass"):  # protobuf >= 4.22
        return message_factory.GetMessageClass(descriptor)
    return message_factory.MessageFactory(pool).GetPrototype(descriptor)  # pragma: no cover - protobuf 4.21


def parse_example(data: bytes, source, record: int) -> dict[str, tuple[str, object]]:
    """``{key: (kind, values)}`` of a serialized ``tf.train.Example``; kind is ``bytes_list``,
    ``float_list`` or ``int64_list`` (values: a list of bytes, a float32 / int64 array)."""
    from google.protobuf.message import DecodeError

    example = _example_class()()
    try:
        example.ParseFromString(data)
    except DecodeError as exc:
        raise FileFormatError(source, f"record {record}: not a tf.train.Example ({exc})") from exc
    out = {}
    for key, feature in example.features.feature.items():
        kind = feature.WhichOneof("kind")
        if kind == "bytes_list":
            out[key] = (kind, list(feature.bytes_list.value))
        elif kind == "float_list":
            out[key] = (kind, np.asarray(feature.float_list.value, np.float32))
        elif kind == "int64_list":
            out[key] = (kind, np.asarray(feature.int64_list.value, np.int64))
        else:
            out[key] = ("empty", [])
    return out


# ---------------------------------------------------------------------- features.json
@dataclass(frozen=True)
class RldsFeature:
    """One leaf of ``features.json``.

    Attributes:
        key: flattened path as in the records, e.g. ``steps/observation/image``.
        kind: ``tensor`` (Tensor / Scalar), ``image``, ``text``.
        dtype: numpy dtype name (``float32``, ``bool``, ``uint8``, ``string``).
        shape: per-step shape (``()`` for a scalar; None for an unknown dimension).
        in_steps: a field of the ``steps`` Dataset (one value per step) or of the episode.
        encoding: a Tensor's ``encoding`` (``none``, ``bytes``, ``zlib``); an Image's format.
    """

    key: str
    kind: str
    dtype: str
    shape: tuple
    in_steps: bool
    encoding: str = "none"

    @property
    def size(self) -> int | None:
        return int(np.prod(self.shape)) if all(d is not None for d in self.shape) else None

    def describe(self) -> str:
        return f"{self.kind} {self.dtype} {list(self.shape)}"


def _shape(proto: dict) -> tuple:
    dims = (proto.get("shape") or {}).get("dimensions") or []
    return tuple(None if int(d) < 0 else int(d) for d in dims)


def read_features(path: str | Path) -> dict[str, RldsFeature]:
    """``features.json`` (TFDS' FeaturesDict as JSON) flattened to ``{key: RldsFeature}``."""
    path = Path(path)
    root = read_json(path)
    out: dict[str, RldsFeature] = {}

    def walk(node, prefix: str, in_steps: bool):
        if not isinstance(node, dict):
            raise FileFormatError(path, f"feature '{prefix}': expected a JSON object, found {type(node).__name__}")
        cls = str(node.get("pythonClassName", ""))
        if "featuresDict" in node:
            for name, child in sorted(((node["featuresDict"] or {}).get("features") or {}).items()):
                walk(child, f"{prefix}/{name}" if prefix else name, in_steps)
        elif "sequence" in node:
            if in_steps:
                raise FileFormatError(path, f"feature '{prefix}': nested sequences are not read")
            walk((node["sequence"] or {}).get("feature"), prefix, True)
        elif "image" in node:
            img = node["image"]
            out[prefix] = RldsFeature(prefix, "image", str(img.get("dtype", "uint8")), _shape(img), in_steps,
                                      str(img.get("encodingFormat", "png")))
        elif "tensor" in node:
            t = node["tensor"]
            out[prefix] = RldsFeature(prefix, "tensor", str(t.get("dtype")), _shape(t), in_steps,
                                      str(t.get("encoding", "none")).lower())
        elif "text" in node:
            out[prefix] = RldsFeature(prefix, "text", "string", (), in_steps)
        else:
            raise FileFormatError(path, f"feature '{prefix}': unsupported feature type {cls or sorted(node)}")

    walk(root, "", False)
    if not out:
        raise FileFormatError(path, "no features")
    return out


def find_rlds_root(path: str | Path) -> Path | None:
    """The prepared-dataset folder at ``path``: itself when it holds ``features.json`` and
    ``dataset_info.json``, else its newest version subfolder that does (``<name>/<version>``)."""
    path = Path(path)
    if not path.is_dir():
        return None
    if (path / "features.json").is_file() and (path / "dataset_info.json").is_file():
        return path
    versions = []
    for sub in path.iterdir():
        if sub.is_dir() and (sub / "features.json").is_file() and (sub / "dataset_info.json").is_file():
            try:
                versions.append((tuple(int(p) for p in sub.name.split(".")), sub))
            except ValueError:
                continue
    return max(versions)[1] if versions else None


def rlds_kind(features: dict[str, RldsFeature]) -> str:
    """``rlds_libero`` (OpenVLA's LIBERO features), ``rlds_droid`` (DROID's) or ``rlds``."""
    if all(k in features for k in ("steps/observation/cartesian_position", "steps/observation/joint_position",
                                   "steps/observation/gripper_position", "steps/observation/exterior_image_1_left")):
        return "rlds_droid"
    if all(k in features for k in ("steps/observation/image", "steps/observation/wrist_image")):
        return "rlds_libero"
    return "rlds"


def detect_rlds(path: str | Path) -> str | None:
    """The RLDS kind of the dataset at ``path`` (``RLDS_KINDS``), or None when it is not one."""
    root = find_rlds_root(path)
    return None if root is None else rlds_kind(read_features(root / "features.json"))


def rlds_libero_evidence(path: str | Path) -> str | None:
    """Why the RLDS dataset at ``path`` looks like OpenVLA's regenerated LIBERO, or None."""
    root = find_rlds_root(path)
    if root is None:
        return None
    features = read_features(root / "features.json")
    if rlds_kind(features) == "rlds_libero":
        return (f"{root / 'features.json'} has the OpenVLA LIBERO RLDS image features 'steps/observation/image' "
                "and 'steps/observation/wrist_image'")
    name = str(read_json(root / "dataset_info.json").get("name") or root.parent.name)
    if "libero" in name.lower():
        return f"its dataset_info.json names it {name!r}"
    return None


# ---------------------------------------------------------------------- frames
class RldsImageFrames(EncodedImageFrames):
    """One camera's encoded step images of one record, decoded on access and checked against
    the size ``features.json`` gives."""

    def __init__(self, encoded: list[bytes], feature: RldsFeature, shard: Path, record: int):
        shape = tuple(d if d is not None else -1 for d in feature.shape)
        super().__init__(encoded, shape, f"{shard} (record {record}, feature '{feature.key}')")
        self.feature = feature

    def __getitem__(self, t: int) -> np.ndarray:
        frame = super().__getitem__(t)
        want = self.feature.shape
        if frame.ndim != len(want) or any(w is not None and w != f for w, f in zip(want, frame.shape)):
            raise FileFormatError(self.source, f"step {t}: expected an image of shape {list(want)} (features.json), "
                                               f"found {list(frame.shape)}")
        return frame

    @property
    def frame_shape(self) -> tuple[int, ...]:
        if any(d is None for d in self.feature.shape) and len(self):
            return tuple(self[0].shape)
        return self._shape


# ---------------------------------------------------------------------- the dataset
@dataclass
class _Shard:
    split: str
    shard: TFRecordShard
    records: int | None


def _shard_name(template: str, dataset: str, split: str, index: int, count: int) -> str:
    """A shard's file name from ``dataset_info.json``'s ``filepathTemplate`` (TFDS ``ShardedFileTemplate``)."""
    return (template.replace("{DATASET}", dataset).replace("{SPLIT}", split).replace("{FILEFORMAT}", "tfrecord")
            .replace("{SHARD_X_OF_Y}", f"{index:05d}-of-{count:05d}").replace("{SHARD_INDEX}", f"{index:05d}")
            .replace("{NUM_SHARDS}", f"{count:05d}"))


class RldsDataset(ListedEpisodes):
    """An RLDS (TFDS TFRecord) dataset, one episode per record: RGB cameras, language, steps.

    Args:
        path: ``<name>/<version>`` (the folder with ``features.json``), or ``<name>`` (its newest version).
        split: one split (``train``); None reads every split in ``dataset_info.json``'s order.
        fps: frame rate (RLDS stores none); None assumes ``RLDS_DEFAULT_FPS`` (the subclasses:
            the dataset's known rate).
        calibration: a calibration JSON (``data.calibration``) for the cameras (named after the
            image features: ``image``, ``wrist_image``, ...).

    Episode ids are ``<split>_<index:06d>`` in file order; ``read_steps(i)`` gives every decoded
    value of an episode (images as encoded bytes) and ``episode_length(i)`` its step count.
    """

    kind = "rlds"
    required: tuple[str, ...] = ()
    default_fps: float | None = None

    def __init__(self, path: str | Path, split: str | None = None, fps: float | None = None,
                 calibration=None):
        self.path = Path(path)
        root = find_rlds_root(self.path)
        if root is None:
            raise FileFormatError(self.path, "not an RLDS dataset folder (expected <name>/<version>/ with "
                                             "features.json and dataset_info.json)")
        self.root = root
        self.features_path = root / "features.json"
        self.features = read_features(self.features_path)
        missing = [k for k in self.required if k not in self.features]
        if missing:
            raise FileFormatError(self.features_path, f"feature '{missing[0]}' missing: a {self.kind} dataset has "
                                                      f"{list(self.required)}; found {sorted(self.features)}")
        self._check_features()
        self.info = read_json(root / "dataset_info.json")
        self.name = str(self.info.get("name") or root.parent.name)
        self.version = str(self.info.get("version") or root.name)
        fmt = str(self.info.get("fileFormat", "tfrecord")).lower()
        if fmt not in ("tfrecord", "file_format_tfrecord"):
            raise FileFormatError(root / "dataset_info.json", f"fileFormat: expected 'tfrecord', found {fmt!r} "
                                                              "(array_record and others are not read)")
        self.fps_assumed = fps is None and self.default_fps is None
        self.fps = float(fps if fps is not None else (self.default_fps or RLDS_DEFAULT_FPS))
        if not self.fps > 0:
            raise ValidationError("fps", "a positive frame rate", repr(fps), self.path)
        self._shards = self._find_shards(split)
        self._locations: list[tuple[int, int]] = []   # episode -> (shard, record)
        self._ids = []
        per_split: dict[str, int] = {}
        for s, sh in enumerate(self._shards):
            n = sh.records if sh.records is not None else len(sh.shard)
            for r in range(n):
                k = per_split.get(sh.split, 0)
                per_split[sh.split] = k + 1
                self._ids.append(f"{sh.split}_{k:06d}")
                self._locations.append((s, r))
        self.calibration = None
        if calibration is not None:
            self.calibration = read_calibration(calibration)
            self.calibration_source = calibration if isinstance(calibration, (str, Path)) else "calibration"

    def _check_features(self) -> None:
        """Subclasses: the shapes and dtypes their mapping needs (errors name features.json)."""

    def _expect(self, key: str, shape: tuple, kinds=("tensor",), dtypes=None) -> None:
        f = self.features[key]
        if f.kind not in kinds or f.shape != tuple(shape) or (dtypes and f.dtype not in dtypes):
            raise FileFormatError(self.features_path, f"feature '{key}': expected {kinds[0]} "
                                                      f"{'/'.join(dtypes) if dtypes else ''} {list(shape)}, found "
                                                      f"{f.describe()}")

    def _find_shards(self, split: str | None) -> list[_Shard]:
        splits = self.info.get("splits") or []
        if not isinstance(splits, list) or not splits:
            raise FileFormatError(self.root / "dataset_info.json", "no 'splits'")
        names = [str(s.get("name")) for s in splits]
        if split is not None and split not in names:
            raise ValidationError("split", f"one of {names}", repr(split), self.root / "dataset_info.json")
        out = []
        for s in splits:
            name = str(s.get("name"))
            if split is not None and name != split:
                continue
            lengths = [int(n) for n in s.get("shardLengths") or []]
            template = str(s.get("filepathTemplate") or "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}")
            if lengths:
                files = [self.root / _shard_name(template, self.name, name, i, len(lengths))
                         for i in range(len(lengths))]
            else:  # older dataset_info.json: no shard lengths; count the records from the headers
                files = sorted(self.root.glob(f"{self.name}-{name}.tfrecord-*"))
                lengths = [None] * len(files)
            for file, n in zip(files, lengths):
                if not file.is_file():
                    raise FileFormatError(file, f"TFRecord shard of split '{name}' listed in dataset_info.json "
                                                "not found")
                out.append(_Shard(name, TFRecordShard(file, n), n))
        return out

    # -- records
    def _record(self, index_or_id) -> tuple[int, Path, int, dict]:
        i = self._index(index_or_id, self.path)
        s, r = self._locations[i]
        shard = self._shards[s].shard
        return i, shard.path, r, parse_example(shard.read(r), shard.path, r)

    def read_steps(self, index_or_id: int | str) -> dict:
        """Every feature of one episode decoded per ``features.json``: step tensors ``(T, *shape)``
        in their dtype, texts as str, images as a list of encoded bytes; plus ``"_T"``."""
        _, path, r, example = self._record(index_or_id)
        return self._decode(example, path, r)

    def episode_length(self, index_or_id: int | str) -> int:
        return int(self.read_steps(index_or_id)["_T"])

    def _decode(self, example: dict, path: Path, r: int) -> dict:
        def where(key):
            return f"record {r}, feature '{key}'"

        for key in self.features:
            if key not in example:
                raise FileFormatError(path, f"{where(key)}: missing from the record (features.json lists it; the "
                                            f"record has {sorted(example)})")
        T = None
        for key in ("steps/is_first", "steps/is_last", "steps/reward"):
            if key in self.features and self.features[key].shape == ():
                T = len(example[key][1])
                break
        if T is None:
            f = next((f for f in self.features.values() if f.in_steps and f.kind in ("image", "text")), None)
            T = len(example[f.key][1]) if f is not None else 0
        out = {"_T": T}
        for key, f in self.features.items():
            kind, values = example[key]
            n = T if f.in_steps else 1
            if f.kind in ("image", "text") or f.encoding in ("bytes", "zlib"):
                if kind not in ("bytes_list", "empty") or len(values) != n:
                    raise FileFormatError(path, f"{where(key)}: expected {n} encoded values ({f.describe()}), "
                                                f"found {len(values)} in a {kind}")
                if f.kind == "text":
                    texts = [v.decode("utf-8", "replace") for v in values]
                    out[key] = texts if f.in_steps else texts[0]
                elif f.kind == "image":
                    out[key] = values
                else:
                    arrays = [np.frombuffer(zlib.decompress(v) if f.encoding == "zlib" else v, np.dtype(f.dtype))
                              for v in values]
                    out[key] = self._shaped(np.concatenate(arrays) if arrays else np.zeros(0), f, n, path, r)
                continue
            want_kind = "int64_list" if (f.dtype == "bool" or "int" in f.dtype) else "float_list"
            if kind not in (want_kind, "empty"):
                raise FileFormatError(path, f"{where(key)}: expected a {want_kind} ({f.describe()}), found a {kind}")
            out[key] = self._shaped(np.asarray(values), f, n, path, r)
        return out

    @staticmethod
    def _shaped(values: np.ndarray, f: RldsFeature, n: int, path: Path, r: int) -> np.ndarray:
        size = f.size
        if size is None:
            return values.astype(np.dtype(f.dtype), copy=False)
        if values.size != n * size:
            raise FileFormatError(path, f"record {r}, feature '{f.key}': expected {n} x {list(f.shape)} = "
                                        f"{n * size} values ({f.dtype}), found {values.size}")
        arr = values.astype(np.dtype(f.dtype), copy=False).reshape((n, *f.shape))
        return arr if f.in_steps else arr[0]

    # -- episodes
    def load_episode(self, index_or_id: int | str) -> Episode:
        i, path, r, example = self._record(index_or_id)
        steps = self._decode(example, path, r)
        episode = self._episode(i, steps, path, r)
        if self.calibration is not None:
            cal = {k: dataclasses.replace(v, depth_near=None, depth_far=None) for k, v in self.calibration.items()}
            episode = calibrate_episode(episode, cal, self.calibration_source)
        return episode

    def _cameras(self, steps: dict, path: Path, r: int, names) -> dict[str, CameraStream]:
        cameras = {}
        for key, name in names:
            f = self.features[key]
            frames = RldsImageFrames(steps[key], f, path, r)
            h, w = (f.shape[:2] if len(f.shape) >= 2 and None not in f.shape[:2]
                    else frames.frame_shape[:2])
            cameras[name] = CameraStream(name, Camera.from_fov(int(w), int(h), NOMINAL_FOV_Y_DEG), frames,
                                         calibrated=False)
        return cameras

    def _base_metadata(self, i: int, steps: dict, path: Path, r: int) -> dict:
        episode_meta = {k.split("/", 1)[1]: v for k, v in steps.items()
                        if k.startswith("episode_metadata/") and isinstance(v, str)}
        split = self._shards[self._locations[i][0]].split
        return {"source": self.kind, "rlds": {"file": str(path), "record": r, "dataset": self.name,
                                              "version": self.version, "split": split,
                                              "episode_metadata": episode_meta, "fps_assumed": self.fps_assumed}}

    def _language(self, steps: dict) -> str:
        texts = steps.get("steps/language_instruction")
        return texts[0] if texts else ""

    @staticmethod
    def _success(steps: dict) -> bool | None:
        reward = steps.get("steps/reward")
        return None if reward is None or not len(reward) else bool(np.max(reward) > 0)

    def _episode(self, i: int, steps: dict, path: Path, r: int) -> Episode:
        names = [(k, k.split("/")[-1]) for k, f in self.features.items()
                 if f.kind == "image" and f.in_steps and (len(f.shape) < 3 or f.shape[2] in (3, None))]
        cameras = self._cameras(steps, path, r, names)
        meta = self._base_metadata(i, steps, path, r)
        meta.update(uncalibrated_cameras=list(cameras), calibrated=False)
        return Episode(self._ids[i], self.fps, self._language(steps), cameras, None,
                       success=self._success(steps), metadata=meta)

    def summary(self) -> dict:
        return {"rlds": {"name": self.name, "version": self.version, "kind": self.kind, "fps": self.fps,
                         "splits": sorted({s.split for s in self._shards}), "shards": len(self._shards),
                         "features": len(self.features)}}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r}, episodes={len(self)})"


class RldsLiberoDataset(RldsDataset):
    """OpenVLA's regenerated LIBERO RLDS (``libero_{spatial,object,goal,10}_no_noops``) as Episodes.

    ``steps/observation/state`` (8) = LIBERO's ``ee_states`` (eef position + axis-angle of the
    ``robot0_right_hand`` body) + ``gripper_states`` (the two finger joints), ``joint_state`` (7) =
    ``joint_states``: mapped exactly as ``LiberoDataset`` maps them (``ee_pose`` turned to the
    grip site, gripper width from the fingers). Cameras ``agentview`` (``image``) and
    ``eye_in_hand`` (``wrist_image``), 20 fps (LIBERO's control rate).

    The images are stored rotated 180 degrees from robosuite's observation (mirrored against its
    camera model): ``open_dataset`` asks for ``--image-transform`` (``hflip`` undoes it).

    Args:
        base_pose: (4, 4) ``T_world_base`` (RLDS drops LIBERO's ``model_file``, which holds it);
            None: identity, ``metadata["libero"]["base_pose_known"] = False``.
        calibration: a LIBERO calibration JSON (``agentview``, ``eye_in_hand``; its depth planes are
            ignored: RLDS has no depth).
    """

    kind = "rlds_libero"
    default_fps = LIBERO_FPS
    required = ("steps/observation/image", "steps/observation/wrist_image", "steps/observation/state",
                "steps/observation/joint_state", "steps/language_instruction")

    def __init__(self, path, split=None, fps=None, calibration=None, base_pose=None,
                 open_width: float = PANDA_OPEN_WIDTH):
        super().__init__(path, split, fps, calibration)
        self.base_pose = None if base_pose is None else np.asarray(base_pose, np.float64)
        self.open_width = float(open_width)

    def _check_features(self) -> None:
        self._expect("steps/observation/state", (8,), dtypes=("float32", "float64"))
        self._expect("steps/observation/joint_state", (7,), dtypes=("float32", "float64"))
        for key, _ in LIBERO_CAMERAS:
            f = self.features[key]
            if f.kind != "image" or len(f.shape) != 3 or f.shape[2] != 3:
                raise FileFormatError(self.features_path, f"feature '{key}': expected image uint8 [H, W, 3], found "
                                                          f"{f.describe()}")

    def _episode(self, i, steps, path, r):
        state = np.asarray(steps["steps/observation/state"], np.float64)
        joints = np.asarray(steps["steps/observation/joint_state"], np.float64)
        T = len(state)
        ee = np.stack([pose_from_axis_angle(p[:3], p[3:6]) for p in state]) if T else np.zeros((0, 4, 4))
        ee[:, :3, :3] = ee[:, :3, :3] @ RIGHT_HAND_TO_GRIP_SITE
        gripper, width = gripper_state_from_fingers(state[:, 6:8], self.open_width)
        joints = np.concatenate([joints, np.clip(state[:, 6:7], 0.0, self.open_width / 2)], axis=1)
        spec = EMBODIMENTS.get("panda")
        robot = RobotTrack("panda", spec.resolve_path() if spec is not None else "", PANDA_JOINT_NAMES, joints,
                           gripper, np.eye(4) if self.base_pose is None else self.base_pose, width, ee)
        cameras = self._cameras(steps, path, r, LIBERO_CAMERAS)
        meta = self._base_metadata(i, steps, path, r)
        meta["libero"] = {"file": str(path), "base_pose_known": self.base_pose is not None,
                          "cameras": {name: key for key, name in LIBERO_CAMERAS}}
        meta.update(uncalibrated_cameras=list(cameras), calibrated=False)
        where = f"{path} (record {r})"
        try:
            return Episode(self._ids[i], self.fps, self._language(steps), cameras, robot,
                           success=self._success(steps), metadata=meta)
        except ValidationError as exc:
            raise ValidationError(exc.field, exc.expected, exc.found, where) from exc


class RldsDroidDataset(RldsDataset):
    """DROID's RLDS release (``droid``, ``droid_100``) as Episodes, with the raw release's conventions.

    ``steps/observation/{cartesian_position (6: panda_link8 flange, extrinsic xyz Euler),
    joint_position (7), gripper_position (1: 0 open .. 1 closed)}`` -> ``robot_track`` (the same
    function as the raw and LeRobot readers); cameras ``exterior_1_left``, ``exterior_2_left``,
    ``wrist_left`` (the LeRobot port's names), 15 fps.

    RLDS carries no calibration: exterior cameras are calibrated only from
    ``config.extrinsics_path`` (``cam2base_extrinsics.json``) plus ``config.intrinsics_path``, the
    wrist camera from ``config.wrist_offset``; both files are keyed by the episode id
    (``train_000012``), its index (``"12"``), ``episode_metadata/file_path``,
    ``episode_metadata/recording_folderpath`` or ``"*"``, then by camera name. Without them the
    cameras are uncalibrated (a warning, ``metadata["uncalibrated_cameras"]``).
    """

    kind = "rlds_droid"
    default_fps = None
    required = ("steps/observation/cartesian_position", "steps/observation/joint_position",
                "steps/observation/gripper_position", "steps/observation/exterior_image_1_left")

    def __init__(self, path, split=None, config: DroidConfig | None = None):
        self.config = config or DroidConfig()
        super().__init__(path, split, self.config.fps)
        self._intrinsics = _JsonByEpisode(self.config.intrinsics_path)
        self._extrinsics = _JsonByEpisode(self.config.extrinsics_path)

    def _check_features(self) -> None:
        for key, n in (("cartesian_position", 6), ("joint_position", 7), ("gripper_position", 1)):
            self._expect(f"steps/observation/{key}", (n,), dtypes=("float32", "float64"))

    def _episode(self, i, steps, path, r):
        cfg = self.config
        where = f"{path} (record {r})"
        cartesian = np.asarray(steps["steps/observation/cartesian_position"], np.float64)
        robot = robot_track(steps["steps/observation/joint_position"],
                            np.asarray(steps["steps/observation/gripper_position"])[:, 0], cartesian, cfg, where)
        flange = pose_from_euler6(cartesian)
        meta = self._base_metadata(i, steps, path, r)
        em = meta["rlds"]["episode_metadata"]
        keys = [self._ids[i], str(i)] + [em[k] for k in ("file_path", "recording_folderpath") if em.get(k)]
        present = [(k, n) for k, n in DROID_CAMERAS if k in self.features]
        cameras, uncalibrated = {}, []
        for name, stream in self._cameras(steps, path, r, present).items():
            h, w = stream.rgb.frame_shape[:2]
            T_world_cam, poses, calibrated = np.eye(4), None, False
            if name.startswith("wrist"):
                if cfg.wrist_offset is not None:
                    poses = flange @ pose_from_euler6(np.asarray(cfg.wrist_offset, np.float64))
                    T_world_cam, calibrated = poses[0], True
            else:
                ext = self._extrinsics.lookup(keys, [name])
                if ext is not None:
                    T_world_cam, poses = camera_poses_from_extrinsics(check_6vec(ext, name, cfg.extrinsics_path))
                    calibrated = True
            entry = self._intrinsics.lookup(keys, [name])
            if entry is not None:
                K, size = _entry_intrinsics(entry, cfg, f"intrinsics[{self._ids[i]}][{name}]", cfg.intrinsics_path)
                camera = scaled_camera(K, size, (w, h), T_world_cam)
                check_principal_point(camera, f"intrinsics[{self._ids[i]}][{name}]", size, cfg.intrinsics_path)
            elif calibrated and cfg.require_intrinsics:
                raise ValidationError(f"intrinsics[{self._ids[i]}][{name}]",
                                      f"intrinsics of camera {name} in the intrinsics.json given as "
                                      "DroidConfig.intrinsics_path / --calibration (keyed by episode id, index, "
                                      "file_path, recording_folderpath or '*')", "none", cfg.intrinsics_path or where)
            else:
                camera, calibrated = Camera.from_fov(w, h, NOMINAL_FOV_Y_DEG, T_world_cam), False
            if not calibrated:
                uncalibrated.append(name)
            cameras[name] = dataclasses.replace(stream, camera=camera, poses=poses, calibrated=calibrated)
        instructions = [steps[k][0] for k in ("steps/language_instruction", "steps/language_instruction_2",
                                              "steps/language_instruction_3")
                        if k in steps and steps[k] and steps[k][0]]
        paths = " ".join(em.get(k, "") for k in ("file_path", "recording_folderpath"))
        success = True if "/success/" in paths else False if "/failure/" in paths else self._success(steps)
        meta["droid"] = {"instructions": instructions, "tcp_offset_m": list(cfg.tcp),
                         "ee_pose": "panda_link8 flange @ tcp_offset", "embodiment": cfg.embodiment}
        meta.update(uncalibrated_cameras=uncalibrated, calibrated=not uncalibrated)
        _warn_uncalibrated(uncalibrated)
        try:
            return Episode(self._ids[i], self.fps, instructions[0] if instructions else "", cameras, robot,
                           success=success, metadata=meta)
        except ValidationError as exc:
            raise ValidationError(exc.field, exc.expected, exc.found, where) from exc


READERS = {"rlds": RldsDataset, "rlds_libero": RldsLiberoDataset, "rlds_droid": RldsDroidDataset}
