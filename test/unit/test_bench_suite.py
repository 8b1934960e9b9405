"""``bench/`` is one suite: every result file is written by ``bench.common.write_result`` in
one layout, and ``make bench`` (``bench.run_all``) runs every benchmark there is.

Read from the source (no benchmark is run here: they take minutes and belong to ``make
bench``), plus one real ``write_result`` into a temporary folder. <1 s.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from bench import common

BENCH = Path(__file__).resolve().parents[2] / "bench"
#: modules of bench/ that are helpers of the benchmarks, not benchmarks
HELPERS = {"__init__", "common", "run_all", "stall_probe", "pingpong", "basilisk_loop"}


def _modules() -> dict[str, ast.Module]:
    return {p.stem: ast.parse(p.read_text(encoding="utf-8")) for p in BENCH.glob("*.py")}


def _writes(node: ast.AST) -> bool:
    """A call that writes a file: ``.write_text/.write_bytes/.replace/.mkdir``, ``json.dump``
    or ``open(..., "w"...)``."""
    if not isinstance(node, ast.Call):
        return False
    f = node.func
    if isinstance(f, ast.Attribute) and f.attr in ("write_text", "write_bytes", "replace",
                                                     "mkdir", "dump"):
        return True
    mode = node.args[1] if len(node.args) > 1 else next(
        (k.value for k in node.keywords if k.arg == "mode"), None)
    return (isinstance(f, ast.Name) and f.id == "open" and isinstance(mode, ast.Constant)
            and "w" in str(mode.value))


def test_only_write_result_writes_into_results() -> None:
    """No benchmark writes into bench/results/ itself (its own paths, headers or JSON
    layout): every write whose target names the results folder is in bench.common."""
    bad = []
    for name, tree in _modules().items():
        if name == "common":
            continue
        for node in ast.walk(tree):
            text = ast.unparse(node) if _writes(node) else ""
            if "RESULTS" in text or "results" in text:
                bad.append(f"{name}:{getattr(node, 'lineno', '?')}: {text[:80]}")
    assert not bad, bad


def test_make_bench_runs_every_benchmark() -> None:
    run_all = (BENCH / "run_all.py").read_text(encoding="utf-8")
    missing = sorted(n for n in _modules() if n not in HELPERS and f"    {n},\n" not in run_all)
    assert not missing, f"bench.run_all does not run {missing}"


def test_write_result_writes_the_one_layout(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(common, "RESULTS", tmp_path)
    info = common.machine()
    common.write_result("demo", "A demo", "| a | b |\n| --- | --- |\n| 1 | 2 |",
                        {"rows": [1, 2]}, info,
                        figures=[common.Figure("speed", 1.5, "µs", "<= 2 µs"),
                                 common.Figure("unmeasured", None, "-")])
    doc = json.loads((tmp_path / "demo.json").read_text(encoding="utf-8"))
    assert doc["schema"] == common.SCHEMA and doc["name"] == "demo"
    assert doc["title"] == "A demo" and doc["utc"] == info["utc"]
    assert doc["git_revision"] == info["git_revision"] != ""
    assert doc["figures"][0] == {"name": "speed", "value": 1.5, "unit": "µs",
                                 "target": "<= 2 µs"}
    assert doc["rows"] == [1, 2] and doc["machine"]["cpu_count"] == info["cpu_count"]
    md = (tmp_path / "demo.md").read_text(encoding="utf-8")
    assert md.startswith("# A demo\n") and info["git_revision"] in md
    assert "| speed | 1.5 | µs | <= 2 µs |" in md and "| unmeasured | — | - |  |" in md
    assert not list(tmp_path.glob("*.tmp"))


def test_a_page_with_its_own_title_is_split() -> None:
    assert common.split_title("# T\n\nbody") == ("T", "body")
    with pytest.raises(ValueError, match="title"):
        common.split_title("no title")
