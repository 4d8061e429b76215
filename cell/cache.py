"""On-disk cache directory for generated geometry (collision OBJs, coacd results).

``BINPICK_CACHE`` overrides the default ``~/.cache/binpick``.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def cache_dir(*sub: str) -> Path:
    """A cache sub-directory, created on first use."""
    root = Path(os.environ.get("BINPICK_CACHE", Path.home() / ".cache" / "binpick"))
    path = root.joinpath(*sub)
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_text_atomic(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename, so a
    reader (another worker) never sees a half-written file."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)
