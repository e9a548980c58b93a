"""One writer per output folder: an advisory lock file held for the whole run.

``OutputLock(folder)`` takes an exclusive ``flock`` on ``<folder>/.contactflow.lock`` (created if
needed) and writes the holder's pid into it. The kernel releases the lock when the process exits,
however it exits (``kill -9`` included), so a stale lock file never blocks a later run; a second
live writer is refused at once with a one-line error naming the holder. On systems without
``fcntl`` the lock is a no-op.
"""

from __future__ import annotations

import os
from pathlib import Path

from contactflow.core.atomic import OutputError

LOCK_NAME = ".contactflow.lock"


class OutputLock:
    """Context manager: hold the write lock of ``folder`` (created when missing).

    Args:
        folder: the output folder.
        flag: the flag that named it, for the error message (e.g. ``"--out"``).

    Raises:
        OutputError: another live process holds the lock, or the folder cannot be created.
    """

    def __init__(self, folder: str | Path, flag: str = "--out"):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.flag = flag
        self._fd: int | None = None

    def acquire(self) -> OutputLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return self
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError) as exc:
            raise OutputError(self.folder, f"{self.flag} must be a folder, but a file is in the way") from exc
        except PermissionError as exc:
            raise OutputError(self.folder, f"no permission to create {self.flag} folder") from exc
        try:
            fd = os.open(str(self.path), os.O_RDWR | os.O_CREAT, 0o644)
        except PermissionError as exc:
            raise OutputError(self.folder, f"no permission to write in {self.flag} folder") from exc
        except IsADirectoryError as exc:
            raise OutputError(self.path, "the lock file is a folder; remove it") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise OutputError(self.folder, f"another contactflow process (pid {holder}) is writing into this "
                                           f"{self.flag} folder; wait for it to finish or choose another "
                                           f"{self.flag}") from exc
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            import fcntl

            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
