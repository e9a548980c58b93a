"""The `contactflow` command. Each verb lives in its own module (``contactflow.cli.verbs``) that
defines ``register(subparsers)``; the parser it adds sets ``func`` to a callable taking the parsed
arguments and returning an exit code. Only the module of the verb being run is imported.

Exit codes: 0 success; 2 bad input, flag or output location (a one-line ``contactflow VERB:
error: ...`` on stderr, never a traceback); 3 finished, but some items were skipped (listed one by
one; ``--allow-skips`` makes it 0); 1 an unexpected internal error (a short message; ``--debug``,
anywhere on the command line, or ``CONTACTFLOW_DEBUG=1`` shows the traceback); 130 / 143
interrupted by Ctrl-C / SIGTERM (partial outputs removed, finished ones kept for ``--resume``).
Messages never contain secrets (URL credentials, values of ``*_KEY`` / ``*TOKEN*`` variables)."""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import signal
import sys

from contactflow import __version__
from contactflow.cli.verbs import VERBS, verb_module
from contactflow.core.errors import ContactFlowError, MissingDependencyError, TerminatedError, redact
from contactflow.core.optional import extra_of, missing_optional


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser with ``verb`` fully registered (every verb when None) and the others listed."""
    parser = argparse.ArgumentParser(
        prog="contactflow",
        description="Contact Flow: embodiment-agnostic action conditioning of video world models.",
    )
    parser.add_argument("--version", action="version", version=f"contactflow {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="log the library's progress notes (-v: info, -vv: debug; default: warnings only)")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an unexpected error (also accepted after the verb)")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for name, summary in VERBS.items():
        if verb is None or name == verb:
            try:
                module = importlib.import_module(verb_module(name))
            except ModuleNotFoundError as exc:
                missing = missing_optional(exc)
                if missing is None:
                    raise
                if verb is not None:
                    raise MissingDependencyError(missing, extra_of(missing), f"contactflow {name}") from exc
                sub.add_parser(name, help=f"{summary} (needs '{missing}')")
                continue
            module.register(sub)
        else:
            sub.add_parser(name, help=summary)
    return parser


def configure_logging(verbosity: int) -> None:
    """Send the ``contactflow`` logger to stderr: warnings, ``-v`` info, ``-vv`` debug.

    Library code logs (``logging.getLogger(__name__)``); commands print their results.
    """
    root = logging.getLogger("contactflow")
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    root.setLevel(level)
    if not any(isinstance(h, _StderrHandler) for h in root.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("contactflow: %(levelname)s: %(name)s: %(message)s"))
        root.addHandler(handler)


class _StderrHandler(logging.StreamHandler):
    """A stream handler writing to whatever ``sys.stderr`` is at the time of the record."""

    def __init__(self):
        super().__init__()

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # logging.StreamHandler.__init__ assigns it; the property wins
        pass


_OS_PROBLEMS = {errno.ENOSPC: "no space left on device (free space or choose another output folder)",
               errno.EDQUOT: "disk quota exceeded", errno.EROFS: "read-only file system",
               errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
               errno.EISDIR: "is a folder (a file path is expected)", errno.EEXIST: "already exists",
               errno.ENOTDIR: "a part of the path is a file, not a folder", errno.ENOENT: "no such file or folder",
               errno.ENAMETOOLONG: "file name too long"}


def one_line(exc: BaseException) -> str:
    """The one-line, secret-free message of an error."""
    if isinstance(exc, OSError) and not isinstance(exc, ContactFlowError) and exc.errno in _OS_PROBLEMS:
        where = exc.filename or ""
        text = f"{where}: {_OS_PROBLEMS[exc.errno]}" if where else _OS_PROBLEMS[exc.errno]
    elif isinstance(exc, MemoryError):
        text = (f"out of memory{': ' + str(exc) if str(exc) else ''} (an input or flag asks for more memory "
                "than this machine has)")
    else:
        text = str(exc) or type(exc).__name__
    return redact(" ".join(text.split()))[:2000]


def _raise_terminated(signum, frame):
    raise TerminatedError(signum)


def _chosen_verb(argv: list[str]) -> str | None:
    """The verb named in ``argv`` (the first argument that is not an option), if it is one."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in VERBS else None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("CONTACTFLOW_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    verb = _chosen_verb(argv)
    try:
        parser = build_parser(verb) if verb else build_parser("")
    except MissingDependencyError as exc:
        print(f"contactflow {verb}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    verb = f"contactflow {args.verb}"
    # SIGTERM / SIGHUP unwind like Ctrl-C: temporary outputs are removed, worker pools stopped
    previous = {}
    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:
            try:
                previous[sig] = signal.signal(sig, _raise_terminated)
            except ValueError:  # not the main thread (an embedding application)
                pass
    try:
        return int(args.func(args) or 0)
    except ContactFlowError as exc:
        print(f"{verb}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except TerminatedError as exc:
        print(f"{verb}: terminated by signal {exc.signum}; finished outputs are kept (--resume continues "
              "where supported)", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print(f"{verb}: interrupted", file=sys.stderr)
        return 130
    except (OSError, MemoryError) as exc:
        if debug:
            raise
        print(f"{verb}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - the last resort: a short message instead of a traceback
        if debug:
            raise
        print(f"{verb}: internal error: {type(exc).__name__}: {one_line(exc)} (rerun with --debug for the "
              "traceback, and please report it)", file=sys.stderr)
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
