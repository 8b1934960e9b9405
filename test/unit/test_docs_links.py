"""The documentation stays inside the repository and its references resolve: no page points
outside the repository (``../shared/...``), every markdown link and every backticked
``docs/``, ``bench/``, ``test/`` ... path names a file or folder that exists, and the README
and docs/README.md list every page of docs/. <1 s."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PAGES = [REPO / "README.md", REPO / "bench" / "results" / "README.md",
         *sorted((REPO / "docs").glob("*.md"))]
TOP = ("docs/", "bench/", "test/", "tools/", "attitude_", "launch_scripts/", "sim_plant/",
       "msg_defs/", "requirements/")


def test_no_page_points_outside_the_repository() -> None:
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        assert "shared/design" not in text and "../shared" not in text, page
        for target in re.findall(r"\]\(([^)#\s]+)", text):
            if "://" in target:
                continue
            resolved = (page.parent / target).resolve()
            assert resolved.is_relative_to(REPO), (page, target)
            assert resolved.exists(), (page.relative_to(REPO), target)


def test_backticked_repository_paths_exist() -> None:
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for path in re.findall(r"`((?:\.\./)*[\w./-]+\.(?:md|py|yaml|msg|xml|txt|json))`", text):
            bare = path.lstrip("./")
            if not bare.startswith(TOP):
                continue
            on_page = (page.parent / path).resolve()
            assert (REPO / bare).exists() or on_page.exists(), (page.relative_to(REPO), path)


def test_every_docs_page_is_indexed() -> None:
    index = (REPO / "docs" / "README.md").read_text(encoding="utf-8")
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    for page in sorted((REPO / "docs").glob("*.md")):
        if page.name == "README.md":
            continue
        assert f"]({page.name})" in index, f"docs/README.md does not list {page.name}"
        assert f"docs/{page.name}" in readme, f"README.md does not point to {page.name}"
