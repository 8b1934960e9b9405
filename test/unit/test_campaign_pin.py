"""The shipped campaign's numbers do not move: 200 trials of ``paper_dispersed``, its five
controllers, every metric and the 1 Hz |e| series against a record made before the one
controller core (issue 30) and kept as ``test/data/campaign_pin_200.json.gz``.

The record is the campaign's own manifest (``attitude-campaign run paper_dispersed --trials
200``) on main 9d82a71, reduced to what a trial computes (index, controller, status,
metrics, e_norm_1hz). Here the same trials are flown as a worker flies them
(``worker.run_trials``, the core engine, in this process) and compared to 1e-12 relative.

Cost: about 10 s (the hosted law's compile included).
"""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path
from typing import Any

import pytest

from attitude_campaign import campaign, worker

PIN = Path(__file__).resolve().parents[1] / "data" / "campaign_pin_200.json.gz"
REL = 1e-12


def _pin() -> dict[str, Any]:
    with gzip.open(PIN, "rt", encoding="utf-8") as f:
        return json.load(f)


def _close(a: Any, b: Any, where: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{where}: keys {set(a) ^ set(b)}"
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{where}: length"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=REL, abs_tol=0.0) or a == b, \
            f"{where}: {a!r} now, {b!r} recorded"
    else:
        assert a == b, f"{where}: {a!r} now, {b!r} recorded"


PINNED = _pin()
CONTROLLERS = sorted({r["controller"] for r in PINNED["rows"]})


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_the_shipped_campaign_flies_the_recorded_numbers(controller: str) -> None:
    camp = campaign.load(PINNED["campaign"])
    assert controller in camp.controllers
    recorded = {r["index"]: r for r in PINNED["rows"] if r["controller"] == controller}
    assert sorted(recorded) == list(range(PINNED["trials"]))
    records = worker.run_trials(camp, controller, sorted(recorded))
    for rec in records:
        pin = recorded[rec["index"]]
        where = f"{controller} trial {rec['index']}"
        assert rec["status"] == pin["status"], f"{where}: {rec.get('error')}"
        _close(rec["metrics"], pin["metrics"], f"{where} metrics")
        _close(rec["e_norm_1hz"], pin["e_norm_1hz"], f"{where} e_norm_1hz")
