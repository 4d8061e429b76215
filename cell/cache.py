"""On-disk cache directory for generated geometry (collision OBJs, coacd results).

``BINPICK_CACHE`` overrides the default ``~/.cache/binpick``.
"""
from __future__ import annotations

import os
from pathlib import Path


def cache_dir(*sub: str) -> Path:
    """A cache sub-directory, created on first use."""
    root = Path(os.environ.get("BINPICK_CACHE", Path.home() / ".cache" / "binpick"))
    path = root.joinpath(*sub)
    path.mkdir(parents=True, exist_ok=True)
    return path
