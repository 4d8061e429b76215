"""Which code produced a result: a content hash of the project's sources and shipped weights.

A hash of the files themselves (not a git commit) works in any checkout, installed or not, and
changes with any edit, committed or not.
"""
from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("cell", "perception", "refiner", "planner", "scenarios", "reports")


def source_hash(*packages: str, extra: bytes = b"") -> str:
    """sha256 (16 hex digits) over the ``*.py`` files of ``packages`` (names and contents) and ``extra``."""
    h = hashlib.sha256(extra)
    for pkg in packages:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            h.update(str(path.relative_to(ROOT)).encode() + path.read_bytes())
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def code_version() -> str:
    """Content hash of every package's sources and the shipped refiner weights."""
    weights = b"".join(p.name.encode() + p.read_bytes() for p in sorted((ROOT / "refiner" / "weights").glob("*.pt")))
    return source_hash(*PACKAGES, extra=weights)
