"""BOP results CSV (``scene_id,im_id,obj_id,score,R,t,time``): writing, and reading with validation.

R is row-major and space-separated, t in millimetres, time in seconds per image. A malformed or
foreign file is rejected with a message naming the file and line.
"""
from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

COLUMNS = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


class ResultsError(ValueError):
    """A results CSV that cannot be read; names the file and line."""


@dataclasses.dataclass(frozen=True)
class Estimate:
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    T_cam_part: np.ndarray
    """(4, 4) metres."""
    time_s: float
    line: int
    """Line in the CSV (1 = header), for messages."""


def write_results(path: Path, estimates) -> None:
    """Write estimates (objects with the Estimate fields; line is ignored) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for e in estimates:
            R = " ".join(f"{v:.8f}" for v in e.T_cam_part[:3, :3].ravel())
            t = " ".join(f"{v:.4f}" for v in e.T_cam_part[:3, 3] * 1000.0)
            w.writerow([e.scene_id, e.im_id, e.obj_id, f"{e.score:.6f}", R, t, f"{e.time_s:.6f}"])
    tmp.replace(path)


def read_results(path: Path, known_obj_ids) -> list[Estimate]:
    """Parse and validate a results CSV; ``known_obj_ids`` are the dataset's objects."""
    path = Path(path)
    if not path.is_file():
        there = sorted(p.stem for p in path.parent.glob("*.csv")) if path.parent.is_dir() else []
        hint = f"; {path.parent} holds: {', '.join(there)}" if there else ""
        if not there and path.parent.name == "proposals":
            hint = "; write proposals with 'binpick propose DATASET --source SOURCE'"
        raise ResultsError(f"{path}: no such results file{hint}")
    known = set(known_obj_ids)
    out = []
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or [h.strip() for h in header] != list(COLUMNS):
            missing = [c for c in COLUMNS if c not in (header or [])]
            raise ResultsError(f"{path}:1: header must be {','.join(COLUMNS)}"
                               + (f"; missing {', '.join(missing)}" if missing else f"; got {','.join(header or [])}"))
        for line, row in enumerate(reader, start=2):
            if not row:
                continue
            where = f"{path}:{line}"
            if len(row) != len(COLUMNS):
                raise ResultsError(f"{where}: {len(row)} fields, expected {len(COLUMNS)} ({','.join(COLUMNS)})")
            try:
                scene_id, im_id, obj_id = int(row[0]), int(row[1]), int(row[2])
                score, time_s = float(row[3]), float(row[6])
                R = np.array(row[4].split(), float)
                t = np.array(row[5].split(), float)
            except ValueError as e:
                raise ResultsError(f"{where}: unreadable number ({e})") from None
            if obj_id not in known:
                raise ResultsError(f"{where}: unknown obj_id {obj_id}; the dataset has {sorted(known)}")
            if R.size != 9 or t.size != 3:
                raise ResultsError(f"{where}: R needs 9 values and t 3, got {R.size} and {t.size}")
            R = R.reshape(3, 3)
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0.999:
                raise ResultsError(f"{where}: R is not a rotation (R R^T = I and det R = 1 within 1e-4)")
            if not np.all(np.isfinite(t)):
                raise ResultsError(f"{where}: t is not finite")
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, t * 1e-3
            out.append(Estimate(scene_id, im_id, obj_id, score, T, time_s, line))
    return out
