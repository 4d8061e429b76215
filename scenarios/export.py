"""``binpick export DIR``: the picks and candidates tables of a run store as CSV (or Parquet)."""
from __future__ import annotations

import csv
from pathlib import Path

from scenarios.run_store import RunStore, StoreError

TABLES = ("picks", "candidates", "scenes")


def export_store(out_dir: Path, fmt: str = "csv") -> list[Path]:
    """Write ``DIR/export/TABLE.csv`` (or ``.parquet``) for each table; returns the paths."""
    if fmt not in ("csv", "parquet"):
        raise StoreError(f"unknown export format {fmt!r}; available: csv, parquet")
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise StoreError("parquet export needs pyarrow, which binpick does not install: "
                             "'pip install pyarrow', or use --format csv") from None
    store = RunStore(out_dir, create=False)
    dest = Path(out_dir) / "export"
    dest.mkdir(parents=True, exist_ok=True)
    paths = []
    try:
        for table in TABLES:
            cur = store.db.execute(f"SELECT * FROM {table} ORDER BY 1, 2, 3")
            cols = [d[0] for d in cur.description]
            rows = cur.fetchall()
            path = dest / f"{table}.{fmt}"
            if fmt == "csv":
                with open(path, "w", newline="") as f:
                    w = csv.writer(f)
                    w.writerow(cols)
                    w.writerows(rows)
            else:
                import pyarrow as pa
                import pyarrow.parquet as pq

                pq.write_table(pa.table({c: [r[i] for r in rows] for i, c in enumerate(cols)}), path)
            paths.append(path)
    finally:
        store.close()
    return paths
