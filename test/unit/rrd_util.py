"""Helper of the live-view tests: what a Rerun recording holds, read back with Rerun's own
RRD reader."""

from __future__ import annotations

from pathlib import Path


def rrd_rows(path: Path) -> dict[str, int]:
    """Rows logged per entity path in the .rrd file ``path`` (static chunks left out)."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows
