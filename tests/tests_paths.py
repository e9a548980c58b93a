"""Paths of the committed test fixtures."""

from pathlib import Path

UPSTREAM = Path(__file__).resolve().parent / "fixtures" / "upstream"
"""Files written by the upstream projects' own code (tests/fixtures/upstream/README.md)."""
