"""Project exceptions. Every user-facing failure raises one of these with a message that names
the file (where there is one), the field, what was expected and what was found."""

from __future__ import annotations

import importlib
from pathlib import Path


class ContactFlowError(Exception):
    """Base class of every error this project raises on purpose."""


class ValidationError(ContactFlowError, ValueError):
    """A value has the wrong shape, dtype, range or is not finite.

    Args:
        field: dotted name of the offending field, e.g. ``"camera.K"`` or ``"points[:, 6]"``.
        expected: what a valid value looks like.
        found: what was given.
        source: the file or object the value came from, when known.
    """

    def __init__(self, field: str, expected: str, found: str, source: str | Path | None = None):
        self.field = field
        self.expected = expected
        self.found = found
        self.source = str(source) if source is not None else None
        where = f"{self.source}: " if self.source else ""
        super().__init__(f"{where}field '{field}': expected {expected}, found {found}")


class FileFormatError(ContactFlowError):
    """A file is missing, truncated, foreign or of an unsupported version."""

    def __init__(self, path: str | Path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class MissingWeightsError(ContactFlowError, FileNotFoundError):
    """A learned model's weights are not present locally (they are never downloaded silently)."""

    def __init__(self, model: str, expected_path: str | Path, source: str, hint: str = ""):
        self.model = model
        self.expected_path = str(expected_path)
        self.source = source
        msg = (
            f"weights for '{model}' not found at {self.expected_path}; "
            f"obtain them from {source} and place them there"
        )
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)


class MissingDependencyError(ContactFlowError, ImportError):
    """An optional dependency is not installed."""

    def __init__(self, package: str, extra: str, purpose: str):
        self.package = package
        self.extra = extra
        super().__init__(
            f"'{package}' is needed for {purpose}; install it with "
            f"`pip install 'contactflow[{extra}]'` (or `pip install {package}`)"
        )


def require(module: str, extra: str, purpose: str):
    """Import an optional module or raise MissingDependencyError naming the extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(module.split(".")[0], extra, purpose) from exc


class TerminatedError(KeyboardInterrupt):
    """The process received SIGTERM (or SIGHUP): raised like Ctrl-C so that every ``finally`` and
    atomic-output cleanup runs; ``signum`` gives the exit code ``128 + signum``."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(f"terminated by signal {self.signum}")


_SECRET_ENV_WORDS = ("KEY", "TOKEN", "SECRET", "PASSWORD", "PASSWD", "CREDENTIAL")


def redact(text: str) -> str:
    """``text`` with secrets replaced by ``***``: the user-info part of URLs
    (``http://user:KEY@host`` -> ``http://***@host``) and the value of every environment
    variable whose name contains KEY, TOKEN, SECRET, PASSWORD or CREDENTIAL (values of 6+ chars)."""
    import os
    import re

    text = re.sub(r"(?i)\b([a-z][a-z0-9+.-]*://)[^/\s@'\"]+@", r"\1***@", str(text))
    for name, value in os.environ.items():
        if len(value) >= 6 and any(w in name.upper() for w in _SECRET_ENV_WORDS) and value in text:
            text = text.replace(value, "***")
    return text
