"""Contact flow files: bit-exact round trip, atomic writes, and every bad-file case named."""

import json
import os

import numpy as np
import pytest
import safetensors.numpy

from contactflow.core.atomic import atomic_path
from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.io import FORMAT_NAME, FORMAT_VERSION, encode_flow, load_flow, save_flow


@pytest.fixture
def flow():
    rng = np.random.default_rng(0)
    cam = Camera.look_at(np.array([[500.0, 0, 319.5], [0, 510.0, 239.5], [0, 0, 1]]), 640, 480,
                         eye=[0.7, -1.1, 0.9], target=[0.0, 0.0, 0.1])
    pos = rng.normal(size=(6, 4, 3)).astype(np.float32) + [0, 0, 2]
    vis = rng.random((6, 4)) > 0.3
    w = rng.random((6, 4)).astype(np.float32)
    return ContactFlow.from_tracks(pos, vis, 15.0 / 1.001, camera=cam, weights=w, track_agents=np.array([0, 0, 1, 1]),
                                   agents=("gripper/left_finger", "gripper/right_finger"),
                                   metadata={"episode": "ep_0001", "extractor": {"name": "robot", "params": [1, 2.5]}})


def test_round_trip_is_bit_exact(tmp_path, flow):
    path = save_flow(tmp_path / "clip.cflow.safetensors", flow)
    back = load_flow(path)
    for name in ("points", "offsets", "track_ids", "agent_ids"):
        a, b = getattr(flow, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert back.fps == flow.fps and back.agents == flow.agents
    assert back.coordinate_frame == flow.coordinate_frame and back.metadata == flow.metadata
    assert np.array_equal(back.camera.K, flow.camera.K)
    assert np.array_equal(back.camera.T_world_cam, flow.camera.T_world_cam)
    assert (back.camera.width, back.camera.height) == (640, 480)


def test_round_trip_of_world_frame_clip_without_camera_and_empty_frames(tmp_path):
    flow = ContactFlow.empty(4, 10.0, coordinate_frame="world")
    back = load_flow(save_flow(tmp_path / "e.cflow.safetensors", flow))
    assert back.camera is None and back.num_frames == 4 and back.num_points == 0
    assert back.coordinate_frame == "world"


def test_file_is_self_describing_safetensors(tmp_path, flow):
    path = save_flow(tmp_path / "clip.cflow.safetensors", flow)
    from safetensors import safe_open

    with safe_open(str(path), framework="np") as f:
        meta = f.metadata()
        assert set(f.keys()) == {"points", "offsets", "track_ids", "agent_ids"}
    assert meta["format"] == FORMAT_NAME and meta["version"] == str(FORMAT_VERSION)
    assert json.loads(meta["camera"])["width"] == 640
    assert json.loads(meta["agents"]) == ["gripper/left_finger", "gripper/right_finger"]


def test_save_is_atomic_and_leaves_no_temporary_files(tmp_path, flow):
    path = tmp_path / "clip.cflow.safetensors"
    save_flow(path, flow)
    save_flow(path, flow.with_weights(np.zeros(flow.num_points)))
    assert os.listdir(tmp_path) == ["clip.cflow.safetensors"]
    assert load_flow(path).weights.max() == 0.0
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_bytes(b"half written")
            raise RuntimeError("crash while writing")
    assert os.listdir(tmp_path) == ["clip.cflow.safetensors"]
    assert load_flow(path).num_points == flow.num_points


def _write_raw(path, flow, meta_changes=None, tensor_changes=None):
    """Encode like save_flow, then alter metadata / tensors (bypassing ContactFlow validation)."""
    base = safetensors.numpy.load(encode_flow(flow))
    from safetensors import safe_open

    tmp = path.with_suffix(".orig")
    tmp.write_bytes(encode_flow(flow))
    with safe_open(str(tmp), framework="np") as f:
        meta = dict(f.metadata())
    tmp.unlink()
    meta.update(meta_changes or {})
    base.update(tensor_changes or {})
    path.write_bytes(safetensors.numpy.save(base, metadata=meta))
    return path


def test_truncated_file_is_a_file_format_error_naming_the_file(tmp_path, flow):
    path = save_flow(tmp_path / "clip.cflow.safetensors", flow)
    data = path.read_bytes()
    for cut in (len(data) - 5, 40, 4, 0):
        path.write_bytes(data[:cut])
        with pytest.raises(FileFormatError) as info:
            load_flow(path)
        assert str(path) in str(info.value)


def test_foreign_safetensors_file_is_rejected(tmp_path):
    path = tmp_path / "model.safetensors"
    safetensors.numpy.save_file({"weight": np.zeros((2, 2), np.float32)}, str(path), metadata={"format": "pt"})
    with pytest.raises(FileFormatError, match="not a contact flow file"):
        load_flow(path)


def test_random_bytes_are_rejected(tmp_path):
    path = tmp_path / "noise.cflow.safetensors"
    path.write_bytes(np.random.default_rng(0).bytes(3000))
    with pytest.raises(FileFormatError):
        load_flow(path)
    path.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all!")
    with pytest.raises(FileFormatError, match="not a safetensors file"):
        load_flow(path)


def test_missing_file_is_rejected(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        load_flow(tmp_path / "nope.cflow.safetensors")


def test_newer_format_version_is_rejected(tmp_path, flow):
    path = _write_raw(tmp_path / "v2.cflow.safetensors", flow, {"version": str(FORMAT_VERSION + 1)})
    with pytest.raises(FileFormatError, match="newer"):
        load_flow(path)


def test_missing_metadata_key_is_rejected(tmp_path, flow):
    path = tmp_path / "m.cflow.safetensors"
    _write_raw(path, flow)
    tensors = safetensors.numpy.load(path.read_bytes())
    path.write_bytes(safetensors.numpy.save(tensors, metadata={"format": FORMAT_NAME, "version": "1"}))
    with pytest.raises(FileFormatError, match="fps"):
        load_flow(path)


def _bad_points(flow, row, col, value):
    p = np.array(flow.points)
    p[row, col] = value
    return {"points": p}


@pytest.mark.parametrize(
    "case, field",
    [
        (lambda f: ({}, _bad_points(f, 0, 1, np.nan)), "points"),
        (lambda f: ({}, _bad_points(f, 2, 0, np.inf)), "points"),
        (lambda f: ({}, _bad_points(f, 1, 6, 1.25)), "points[:, 6] (w)"),
        (lambda f: ({}, _bad_points(f, 1, 6, -0.5)), "points[:, 6] (w)"),
        (lambda f: ({}, {"offsets": np.array([0, 5, 3] + list(f.offsets[3:]), np.int64)}), "offsets"),
        (lambda f: ({}, {"points": np.zeros((f.num_points, 6), np.float32)}), "points"),
        (lambda f: ({}, {"offsets": f.offsets.astype(np.int32)}), "offsets"),
        (lambda f: ({"camera": json.dumps(dict(f.camera.to_dict(), K=[[1, 0], [0, 1]]))}, {}), "camera.K"),
        (lambda f: ({"camera": json.dumps(dict(f.camera.to_dict(), K=[[-5.0, 0, 1], [0, 5.0, 1], [0, 0, 1]]))}, {}),
         "camera.K"),
        (lambda f: ({"fps": "fast"}, {}), "fps"),
        (lambda f: ({"agents": "{not json"}, {}), "agents"),
        (lambda f: ({"coordinate_frame": "opengl"}, {}), "coordinate_frame"),
    ],
)
def test_invalid_field_is_a_validation_error_naming_file_and_field(tmp_path, flow, case, field):
    meta, tensors = case(flow)
    path = _write_raw(tmp_path / "bad.cflow.safetensors", flow, meta, tensors)
    with pytest.raises(ValidationError) as info:
        load_flow(path)
    assert info.value.field == field
    assert str(path) in str(info.value) and field in str(info.value)


def test_randomly_corrupted_files_raise_only_project_errors(flow):
    from contactflow.core.errors import ContactFlowError
    from contactflow.core.io import decode_flow

    data = encode_flow(flow)
    rng = np.random.default_rng(5)
    header_len = int.from_bytes(data[:8], "little") + 8
    raised = {"truncated": 0, "header": 0}
    tried = {"truncated": 0, "header": 0}
    for _ in range(400):
        b = bytearray(data)
        kind = "header"
        for _ in range(rng.integers(1, 4)):  # mostly in the header, where parsing can go wrong
            b[rng.integers(0, header_len if rng.random() < 0.8 else len(b))] = rng.integers(0, 256)
        if rng.random() < 0.2:
            b, kind = b[: rng.integers(0, len(b))], "truncated"
        tried[kind] += 1
        try:
            decoded = decode_flow(bytes(b), "corrupt.cflow.safetensors")
        except ContactFlowError as exc:
            raised[kind] += 1
            assert "corrupt.cflow.safetensors" in str(exc)  # the message names the file
            continue
        # what still decodes is a valid flow: it round-trips through the writer unchanged
        again = decode_flow(encode_flow(decoded))
        assert again.num_frames == decoded.num_frames and np.array_equal(again.points, decoded.points)
    assert raised["truncated"] == tried["truncated"] > 0  # a cut file never decodes
    # most header damage is caught (measured 94%; the rest falls on bytes no field uses)
    assert raised["header"] > 0.8 * tried["header"]
