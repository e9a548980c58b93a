"""Atomic writes and the crash-tolerant manifest."""

import json
import os

import pytest

from contactflow.core.atomic import (
    Manifest,
    OutputError,
    atomic_directory,
    atomic_open,
    atomic_path,
    atomic_write_json,
    atomic_write_text,
)
from contactflow.core.errors import FileFormatError, ValidationError


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "report.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(target, "w") as f:
        f.write("half of the new conte")
        raise RuntimeError("crash in the middle")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_atomic_write_replaces_the_file_with_normal_permissions(tmp_path):
    target = tmp_path / "sub" / "a.txt"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two"
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    assert [p.name for p in target.parent.iterdir()] == ["a.txt"]


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_atomic_path_keeps_the_suffix_for_writers_that_look_at_it(tmp_path):
    with atomic_path(tmp_path / "clip.mp4") as tmp:
        assert tmp.suffix == ".mp4" and tmp.parent == tmp_path
        tmp.write_bytes(b"x")
    assert (tmp_path / "clip.mp4").read_bytes() == b"x"


def test_json_with_nan_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValidationError):
        atomic_write_json(tmp_path / "a.json", {"x": float("nan")})
    assert not any(tmp_path.iterdir())


def test_writing_below_a_regular_file_is_a_clear_output_error(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match="file is in the way"):
        atomic_write_text(tmp_path / "file" / "a.txt", "x")


def test_directory_appears_complete_or_not_at_all(tmp_path):
    target = tmp_path / "episode"
    with pytest.raises(RuntimeError), atomic_directory(target) as tmp:
        (tmp / "a.bin").write_bytes(b"1")
        raise RuntimeError("crash")
    assert not target.exists() and not any(tmp_path.iterdir())
    with atomic_directory(target) as tmp:
        (tmp / "a.bin").write_bytes(b"1")
        assert not target.exists()
    assert (target / "a.bin").read_bytes() == b"1"
    assert [p.name for p in tmp_path.iterdir()] == ["episode"]


def test_directory_is_replaced_only_with_overwrite(tmp_path):
    target = tmp_path / "d"
    with atomic_directory(target) as tmp:
        (tmp / "old").write_text("")
    with pytest.raises(OutputError, match="overwrite"), atomic_directory(target):
        pass
    with atomic_directory(target, overwrite=True) as tmp:
        (tmp / "new").write_text("")
    assert [p.name for p in target.iterdir()] == ["new"]
    assert [p.name for p in tmp_path.iterdir()] == ["d"]


def test_manifest_records_and_done_ids(tmp_path):
    m = Manifest(tmp_path / "runs" / "manifest.jsonl")
    assert m.records() == [] and m.done_ids() == set()
    m.add({"id": "clip_0", "frames": 49})
    m.add({"id": "clip_1", "status": "failed", "error": "no contact"})
    m.add({"id": "clip_2", "status": "done"})
    assert [r["id"] for r in m.records()] == ["clip_0", "clip_1", "clip_2"]
    assert Manifest(m.path).done_ids() == {"clip_0", "clip_2"}
    assert m.done_ids(statuses=("done", "failed")) == {"clip_0", "clip_1", "clip_2"}
    assert len(m) == 3


def test_manifest_ignores_a_truncated_last_line_and_repairs_it_on_the_next_add(tmp_path):
    path = tmp_path / "manifest.jsonl"
    m = Manifest(path)
    m.add({"id": 1})
    m.add({"id": 2})
    # a crash in the middle of the third append: the line is cut short, no newline
    with open(path, "ab") as f:
        f.write(b'{"id": 3, "fra')
    resumed = Manifest(path)
    assert resumed.done_ids() == {1, 2}
    resumed.add({"id": 3, "frames": 5})
    assert [r["id"] for r in Manifest(path).records()] == [1, 2, 3]
    assert path.read_text().splitlines()[-1] == json.dumps({"id": 3, "frames": 5})


def test_manifest_with_a_damaged_middle_line_names_the_file_and_line(tmp_path):
    path = tmp_path / "manifest.jsonl"
    path.write_text('{"id": 1}\n{"id": 2, oops\n{"id": 3}\n')
    with pytest.raises(FileFormatError, match="line 2") as err:
        Manifest(path).records()
    assert str(path) in str(err.value)


def test_manifest_refuses_records_without_an_id(tmp_path):
    with pytest.raises(ValidationError, match="'id'"):
        Manifest(tmp_path / "m.jsonl").add({"frames": 3})
    assert not (tmp_path / "m.jsonl").exists()
