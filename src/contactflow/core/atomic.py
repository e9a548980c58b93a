"""Crash-safe file output: atomic file writes, atomic directory commits, append-only JSONL manifests.

A reader never sees a half-written file or folder: data goes to a temporary sibling (same
directory, hence same file system), is flushed and fsync'ed, and is then renamed over the target
with ``os.replace`` (atomic on POSIX). A crash leaves either the old target or the new one, plus
possibly a stray ``*.tmp-*`` sibling that nothing reads.

The manifest is the log of a resumable job: one JSON record per line, appended and fsync'ed per
record. A crash in the middle of an append leaves a truncated last line, which ``records()``
ignores and the next ``add()`` cuts off before appending.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from contactflow.core.errors import ContactFlowError, FileFormatError, ValidationError

TMP_MARKER = ".tmp-"
"""Temporary siblings are named ``<name>.tmp-<random>``; never read them as data."""


class OutputError(ContactFlowError, OSError):
    """An output location cannot be written (missing permission, parent is a file, exists ...).

    Args:
        path: the file or folder that could not be written.
        problem: what went wrong and what to do about it.
    """

    def __init__(self, path: str | Path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def fsync_directory(path: str | Path) -> None:
    """Flush a directory entry (a rename inside it) to disk; a no-op where unsupported."""
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows cannot open directories
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse fsync on directories
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _make_parent(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        raise OutputError(path, f"cannot create folder {path.parent}: a file is in the way") from exc
    except PermissionError as exc:
        raise OutputError(path, f"no permission to create folder {path.parent}") from exc


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    For libraries that want a file name (safetensors, pyarrow, PyAV). On an exception the
    temporary file is removed and ``path`` is left untouched.
    """
    path = Path(path)
    _make_parent(path)
    try:
        # keep the suffix: some writers choose the format from the file name
        fd, tmp_name = tempfile.mkstemp(prefix=path.name + TMP_MARKER, suffix=path.suffix, dir=path.parent)
    except PermissionError as exc:
        raise OutputError(path, f"no permission to write in {path.parent}") from exc
    except OSError as exc:  # read-only file system, a pseudo file system, disk full ...
        raise OutputError(path, f"cannot write in {path.parent}: {exc.strerror or exc}") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the final file normal permissions
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return Path(path)


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb", encoding: str | None = None) -> Iterator[IO]:
    """Open a temporary file for writing; on success it is fsync'ed and renamed over ``path``.

    Args:
        path: the target file.
        mode: ``"wb"`` or ``"w"`` (text; ``encoding`` defaults to UTF-8).
    """
    if mode not in ("w", "wb"):
        raise ValidationError("mode", "'w' or 'wb'", repr(mode))
    if mode == "w" and encoding is None:
        encoding = "utf-8"
    with atomic_path(path) as tmp, open(tmp, mode, encoding=encoding) as f:
        yield f
        f.flush()


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj, indent: int | None = 2) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (NaN/inf refused: they are not JSON)."""
    try:
        text = json.dumps(obj, indent=indent, ensure_ascii=False, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValidationError(str(path), "JSON-serializable data (no NaN/inf)", str(exc)) from exc
    atomic_write_text(path, text + "\n")


# ---------------------------------------------------------------------- directories
def begin_directory(path: str | Path) -> Path:
    """Create and return an empty temporary folder ``<path>.tmp-XXXX`` next to ``path``."""
    path = Path(path)
    _make_parent(path)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=path.name + TMP_MARKER, dir=path.parent))
    except PermissionError as exc:
        raise OutputError(path, f"no permission to write in {path.parent}") from exc
    except OSError as exc:  # read-only file system, a pseudo file system, disk full ...
        raise OutputError(path, f"cannot write in {path.parent}: {exc.strerror or exc}") from exc
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp creates 0700
    return tmp


def commit_directory(tmp: str | Path, path: str | Path, overwrite: bool = False) -> Path:
    """Rename the finished folder ``tmp`` to ``path``.

    An existing ``path`` is replaced only with ``overwrite=True`` (an empty folder always is):
    it is first renamed aside, the new folder renamed in, then the old one deleted, so that at
    every instant ``path`` is either the complete old folder or the complete new one.
    """
    tmp, path = Path(tmp), Path(path)
    old = None
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise OutputError(path, "exists and is not a folder")
        if any(path.iterdir()):
            if not overwrite:
                raise OutputError(path, "exists and is not empty (pass overwrite=True to replace it)")
            old = Path(tempfile.mkdtemp(prefix=path.name + ".old-", dir=path.parent))
            os.replace(path, old / path.name)
        else:
            path.rmdir()
    os.replace(tmp, path)
    fsync_directory(path.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return path


def abort_directory(tmp: str | Path) -> None:
    """Delete an unfinished temporary folder."""
    shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def atomic_directory(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary folder; on success it becomes ``path`` (see ``commit_directory``).

    On an exception the temporary folder is deleted and ``path`` is left untouched.
    """
    path = Path(path)
    if path.exists() and not overwrite and (not path.is_dir() or any(path.iterdir())):
        raise OutputError(path, "exists (pass overwrite=True to replace it)")
    tmp = begin_directory(path)
    try:
        yield tmp
        commit_directory(tmp, path, overwrite=overwrite)
    except BaseException:
        abort_directory(tmp)
        raise


# ---------------------------------------------------------------------- manifest
class Manifest:
    """Append-only JSONL log of finished work items, robust to a crash mid-append.

    Each record is a JSON object with an id under ``key``; a record whose ``status`` is present
    and not ``"done"`` (e.g. ``"failed"``) is logged but not counted as done. One writer per file
    (the resumable runner); any number of readers.

    Args:
        path: the ``.jsonl`` file (created on the first ``add``).
        key: the record field holding the work item's id.
        fsync: fsync after every record (the point of a manifest; off only for tests of speed).
    """

    def __init__(self, path: str | Path, key: str = "id", fsync: bool = True):
        self.path = Path(path)
        self.key = key
        self.fsync = fsync
        self._repaired = False

    def _parse(self) -> tuple[list[dict], int]:
        """Records and the byte length of the complete (newline-terminated) prefix."""
        if not self.path.exists():
            return [], 0
        try:
            raw = self.path.read_bytes()
        except OSError as exc:
            raise FileFormatError(self.path, f"cannot read manifest: {exc}") from exc
        end = raw.rfind(b"\n") + 1  # bytes after the last newline: a truncated record
        records = []
        for lineno, line in enumerate(raw[:end].split(b"\n")[:-1], 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise FileFormatError(self.path, f"line {lineno} is not JSON ({exc}); only the last line "
                                                 "may be damaged by a crash") from exc
            if not isinstance(rec, dict):
                raise FileFormatError(self.path, f"line {lineno} is not a JSON object")
            records.append(rec)
        return records, end

    def records(self) -> list[dict]:
        """All complete records, in order (a truncated last line is ignored)."""
        return self._parse()[0]

    def done_ids(self, statuses: tuple[str, ...] = ("done",)) -> set:
        """Ids of the records whose ``status`` is one of ``statuses`` (a record without one is ``"done"``).

        Args:
            statuses: the final statuses, e.g. ``("done", "skipped")`` when skipped items must
                not be retried either.
        """
        return {r[self.key] for r in self.records() if self.key in r and r.get("status", "done") in statuses}

    def add(self, record: dict) -> None:
        """Append one record (a JSON object with ``record[key]``) and make it durable."""
        if not isinstance(record, dict) or self.key not in record:
            raise ValidationError("record", f"a dict with an '{self.key}' entry", repr(record)[:200], self.path)
        try:
            line = json.dumps(record, ensure_ascii=False, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValidationError("record", "JSON-serializable values (no NaN/inf)", str(exc), self.path) from exc
        _make_parent(self.path)
        if not self._repaired:
            # cut off a record that a crash left half-written, so the new one starts on its own line
            _, end = self._parse()
            if self.path.exists() and self.path.stat().st_size != end:
                with open(self.path, "rb+") as f:
                    f.truncate(end)
            self._repaired = True
        try:
            with open(self.path, "ab") as f:
                f.write(line.encode("utf-8") + b"\n")
                f.flush()
                if self.fsync:
                    os.fsync(f.fileno())
        except PermissionError as exc:
            raise OutputError(self.path, "no permission to append to the manifest") from exc

    def __len__(self) -> int:
        return len(self.records())
