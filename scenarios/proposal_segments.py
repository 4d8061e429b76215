"""The image segments of a results CSV's rows: ``SOURCE.segments.npz`` beside ``SOURCE.csv``.

A proposal source that estimates poses from segments (``detector``, ``template``, and ``perturbed``
with the segmenter's masks) writes the mask of each row, so that refiners reading the CSV later see
the same segments a pick session hands them. The file holds the CSV's content hash; a sidecar that
does not belong to its CSV is refused rather than silently applied to other rows.

Arrays: ``lines`` (R,) the CSV line of each stored mask (1 = header), ``offsets`` (R + 1,) into
``pixels`` (P,), the flat (row-major) pixel indices of the masks, ``shape`` (2,) = (H, W), and
``csv_sha256``.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from scenarios.bop_results import ResultsError


class SegmentsError(ResultsError):
    """A segments sidecar that cannot be used; names the file and the problem."""


def segments_path(csv_path: Path) -> Path:
    """The sidecar of a results CSV: ``NAME.csv`` -> ``NAME.segments.npz``."""
    csv_path = Path(csv_path)
    return csv_path.with_name(csv_path.stem + ".segments.npz")


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_segments(csv_path: Path, masks: list) -> Path | None:
    """Write the sidecar of ``csv_path`` (already written, its rows in order) from ``masks``, one
    (H, W) bool mask or None per row; removes a stale sidecar and writes none when no row has one."""
    out = segments_path(csv_path)
    out.unlink(missing_ok=True)
    kept = [(i + 2, m) for i, m in enumerate(masks) if m is not None]
    if not kept:
        return None
    flat = [np.flatnonzero(m).astype(np.int32) for _, m in kept]
    tmp = out.with_name(out.name + ".tmp")
    with tmp.open("wb") as f:
        np.savez_compressed(f, lines=np.array([line for line, _ in kept], np.int64),
                            offsets=np.cumsum([0] + [len(p) for p in flat]).astype(np.int64),
                            pixels=np.concatenate(flat), shape=np.array(kept[0][1].shape, np.int64),
                            csv_sha256=np.array(_sha256(csv_path)))
    tmp.replace(out)
    return out


class RowSegments:
    """The masks of a list of estimates, decoded on access: ``segments[i]`` is estimate i's (H, W)
    bool mask or None (a dataset's masks would not all fit in memory at once)."""

    def __init__(self, rows: list, offsets: np.ndarray, pixels: np.ndarray, shape: tuple):
        self._rows, self._offsets, self._pixels, self._shape = rows, offsets, pixels, shape

    def __len__(self) -> int:
        return len(self._rows)

    def __getitem__(self, i: int) -> np.ndarray | None:
        k = self._rows[i]
        if k is None:
            return None
        mask = np.zeros(self._shape[0] * self._shape[1], bool)
        mask[self._pixels[self._offsets[k]:self._offsets[k + 1]]] = True
        return mask.reshape(self._shape)


def read_segments(csv_path: Path, estimates: list) -> RowSegments | None:
    """The masks of ``estimates`` (read from ``csv_path``, matched by ``Estimate.line``), or None when
    the CSV has no sidecar; SegmentsError when the sidecar is unreadable or belongs to another
    version of the CSV."""
    path = segments_path(csv_path)
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            lines, offsets, pixels = z["lines"], z["offsets"], z["pixels"]
            shape, digest = tuple(int(v) for v in z["shape"]), str(z["csv_sha256"])
    except Exception as e:
        raise SegmentsError(f"{path}: not a readable segments file ({type(e).__name__}); delete it or re-run "
                            f"'binpick propose'") from None
    if digest != _sha256(csv_path):
        raise SegmentsError(f"{path} was written for another version of {Path(csv_path).name}; delete it or "
                            f"re-run 'binpick propose' to write both again")
    if len(offsets) != len(lines) + 1 or offsets[-1] != len(pixels) or (len(pixels) and pixels.max() >= np.prod(shape)):
        raise SegmentsError(f"{path}: inconsistent arrays (lines, offsets, pixels, shape); re-run 'binpick propose'")
    at = {int(line): k for k, line in enumerate(lines)}
    return RowSegments([at.get(e.line) for e in estimates], offsets, pixels, shape)
