"""The `contactflow` command. Each verb lives in its own module (``contactflow.cli.verbs``) that
defines ``register(subparsers)``; the parser it adds sets ``func`` to a callable taking the parsed
arguments and returning an exit code. Only the module of the verb being run is imported."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from contactflow import __version__
from contactflow.cli.verbs import VERBS, verb_module
from contactflow.core.errors import ContactFlowError, MissingDependencyError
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


def _chosen_verb(argv: list[str]) -> str | None:
    """The verb named in ``argv`` (the first argument that is not an option), if it is one."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in VERBS else None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    verb = _chosen_verb(argv)
    try:
        parser = build_parser(verb) if verb else build_parser("")
    except MissingDependencyError as exc:
        print(f"contactflow {verb}: error: {exc}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except ContactFlowError as exc:
        print(f"contactflow {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"contactflow {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
