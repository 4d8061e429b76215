"""The run store: one SQLite file per campaign, ``DIR/campaign.sqlite``.

WAL journal, one transaction per scene (the scene row, its picks and its candidates together), so
a campaign killed at any moment keeps every finished scene and none half-written; running the same
command again skips the finished scenes. The campaign's config and the code version that started it
(a content hash of the sources and weights, :mod:`scenarios.code_version`) are stored once, and every
scene row keeps the code version that picked it, so a campaign resumed after the code changed says
so in its report; a different config on an existing store is refused. Reports read only this file.
"""
from __future__ import annotations

import functools
import json
import sqlite3
from pathlib import Path

from scenarios.code_version import code_version

SCHEMA = """
CREATE TABLE IF NOT EXISTS campaign (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS scenes (
    refiner TEXT NOT NULL, scene_id INTEGER NOT NULL, seed INTEGER NOT NULL, parts INTEGER NOT NULL,
    occupancy REAL NOT NULL, picks INTEGER NOT NULL, seconds REAL NOT NULL, sweep_value REAL, code_version TEXT,
    PRIMARY KEY (refiner, scene_id));
CREATE TABLE IF NOT EXISTS picks (
    refiner TEXT NOT NULL, scene_id INTEGER NOT NULL, pick_index INTEGER NOT NULL,
    part TEXT NOT NULL, family TEXT NOT NULL, zone TEXT NOT NULL, occupancy REAL NOT NULL,
    tool TEXT NOT NULL, success INTEGER NOT NULL, cause TEXT NOT NULL,
    te_mm REAL, re_deg REAL, adds_mm REAL, coarse_te_mm REAL, coarse_re_deg REAL, confidence REAL,
    render_s REAL, propose_s REAL, refine_s REAL, plan_s REAL, execute_s REAL, sweep_value REAL, visib_fract REAL,
    PRIMARY KEY (refiner, scene_id, pick_index));
CREATE TABLE IF NOT EXISTS candidates (
    refiner TEXT NOT NULL, scene_id INTEGER NOT NULL, pick_index INTEGER NOT NULL, key INTEGER NOT NULL,
    part TEXT NOT NULL, stage TEXT NOT NULL, te_mm REAL, re_deg REAL, adds_mm REAL, confidence REAL,
    passed INTEGER, reason TEXT,
    PRIMARY KEY (refiner, scene_id, pick_index, key, stage));
"""
PICK_COLUMNS = ("refiner", "scene_id", "pick_index", "part", "family", "zone", "occupancy", "tool", "success",
                "cause", "te_mm", "re_deg", "adds_mm", "coarse_te_mm", "coarse_re_deg", "confidence",
                "render_s", "propose_s", "refine_s", "plan_s", "execute_s", "sweep_value", "visib_fract")


class StoreError(ValueError):
    """A store that cannot be used for this command: names the file and the problem."""


class RunStore:
    """Open (or create) ``DIR/campaign.sqlite``; ``config`` must match an existing store's."""

    FILE = "campaign.sqlite"

    def __init__(self, out_dir: Path, config: dict | None = None, create: bool = True):
        self.path = Path(out_dir) / self.FILE
        if not self.path.exists() and not create:
            raise StoreError(f"no run store at {self.path}; run 'binpick run' or 'binpick compare' with --out {out_dir}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path)
            self.db.execute("PRAGMA journal_mode=WAL")
            tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as e:
            raise StoreError(f"{self.path} is not a binpick run store ({e})") from None
        if tables and not {"campaign", "scenes", "picks", "candidates"} <= tables:
            self.db.close()
            raise StoreError(f"{self.path} is not a binpick run store (tables: {', '.join(sorted(tables))})")
        if not tables and not create:
            raise StoreError(f"{self.path} is empty")
        with self.db:
            self.db.executescript(SCHEMA)
            # a store from before these columns: its rows stay NULL (unrecorded)
            for table, column, kind in (("scenes", "code_version", "TEXT"), ("picks", "visib_fract", "REAL")):
                if column not in {r[1] for r in self.db.execute(f"PRAGMA table_info({table})")}:
                    self.db.execute(f"ALTER TABLE {table} ADD COLUMN {column} {kind}")
        stored = self.config()
        if config is not None:
            if stored is None:
                with self.db:
                    self.db.execute("INSERT INTO campaign VALUES ('config', ?)", (json.dumps(config, sort_keys=True),))
                    self.db.execute("INSERT INTO campaign VALUES ('code_version', ?)", (self.writer_code_version,))
            elif stored != json.loads(json.dumps(config, sort_keys=True)):
                diff = sorted(k for k in set(stored) | set(config) if stored.get(k) != config.get(k))
                self.db.close()
                raise StoreError(f"{self.path} holds a different campaign (differs in: {', '.join(diff)}); "
                                 f"use another --out or the same command as before")

    @functools.cached_property
    def writer_code_version(self) -> str:
        """The code version this process runs, read once, when it first writes (or compares) a scene."""
        return code_version()

    def close(self) -> None:
        self.db.close()

    def config(self) -> dict | None:
        row = self.db.execute("SELECT value FROM campaign WHERE key='config'").fetchone()
        return json.loads(row[0]) if row else None

    def code_version(self) -> str | None:
        """Content hash of the code that started the campaign (None for stores from before it was kept)."""
        row = self.db.execute("SELECT value FROM campaign WHERE key='code_version'").fetchone()
        return row[0] if row else None

    def scene_code_versions(self) -> dict[str, int]:
        """{code version: scenes it picked}; 'unrecorded' counts rows written before scenes kept it."""
        rows = self.db.execute("SELECT code_version, COUNT(*) FROM scenes GROUP BY code_version ORDER BY code_version")
        return {v or "unrecorded": n for v, n in rows}

    def done(self) -> set[tuple[str, int]]:
        """(refiner, scene_id) of every finished scene."""
        return {(r, s) for r, s in self.db.execute("SELECT refiner, scene_id FROM scenes")}

    def write_scene(self, refiner: str, scene_id: int, record: dict, seconds: float) -> None:
        """Store one picked scene (its row, picks and candidates) in one transaction."""
        picks = record["picks"]
        with self.db:
            for p in picks:
                sec = p["seconds"]
                self.db.execute(f"INSERT INTO picks ({', '.join(PICK_COLUMNS)}) VALUES ({', '.join('?' * len(PICK_COLUMNS))})", (
                    refiner, scene_id, p["pick_index"], p["part"], p["family"], p["zone"], p["occupancy"], p["tool"],
                    int(p["success"]), p["cause"], p["te_mm"], p["re_deg"], p["adds_mm"], p["coarse_te_mm"],
                    p["coarse_re_deg"], p["confidence"], sec.get("render"), sec.get("propose"), sec.get("refine"),
                    sec.get("plan"), sec.get("execute"), record.get("sweep_value"), p["facts"].get("visib_fract")))
            picked_frames = [f for f in record["frames"] if not f.get("shaken")]  # a shaken frame was imaged again
            for f in picked_frames:
                for c in f["candidates"]:
                    base = (refiner, scene_id, f["pick_index"], c["key"], c["part"])
                    passed = any(x["reason"] in ("ok", "screened") for x in c["checks"])
                    reasons = sorted({x["reason"] for x in c["checks"]})
                    for stage in ("coarse", "refined"):
                        e = c[stage]
                        conf = e.get("confidence", e.get("score"))
                        self.db.execute("INSERT INTO candidates VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                                        (*base, stage, e["te_mm"], e["re_deg"], e["adds_mm"], conf, None, None))
                    self.db.execute("INSERT INTO candidates VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                                    (*base, "checked", None, None, None, c["refined"]["confidence"], int(passed),
                                     ",".join(reasons)))
            for p in picks:  # the executed candidate of each pick
                f = next(fr for fr in picked_frames if fr["pick_index"] == p["pick_index"])
                key = p.get("candidate", -1)
                if key >= 0:
                    c = f["candidates"][key]
                    self.db.execute("INSERT INTO candidates VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                                    (refiner, scene_id, p["pick_index"], key, c["part"], "executed", p["te_mm"],
                                     p["re_deg"], p["adds_mm"], p["confidence"], int(p["success"]), p["cause"]))
            occ = picks[0]["occupancy"] if picks else 0.0
            self.db.execute("INSERT INTO scenes (refiner, scene_id, seed, parts, occupancy, picks, seconds, sweep_value, "
                            "code_version) VALUES (?,?,?,?,?,?,?,?,?)",
                            (refiner, scene_id, record["seed"], record.get("parts", 0), occ, len(picks), seconds,
                             record.get("sweep_value"), self.writer_code_version))

    def picks(self) -> list[dict]:
        """Every pick, ordered by refiner, scene and pick index."""
        cur = self.db.execute(f"SELECT {', '.join(PICK_COLUMNS)} FROM picks ORDER BY refiner, scene_id, pick_index")
        return [dict(zip(PICK_COLUMNS, r)) for r in cur]
