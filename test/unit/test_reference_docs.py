"""docs/parameters.md and docs/topics.md are what tools/reference_docs.py makes from the code
now: a ParamSpec, a TopicSpec, an expected endpoint or a .msg that changed without the pages
fails here (run ``.venv/bin/python tools/reference_docs.py``). ~1 s."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[2]


def generator() -> ModuleType:
    spec = importlib.util.spec_from_file_location("reference_docs",
                                                  REPO / "tools" / "reference_docs.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_generated_pages_are_current() -> None:
    gen = generator()
    for page, make in gen.PAGES.items():
        assert page.read_text(encoding="utf-8") == make(), (
            f"{page.relative_to(REPO)} is stale: run .venv/bin/python tools/reference_docs.py")


def test_every_parameter_and_topic_is_on_its_page() -> None:
    gen = generator()
    params = gen.PARAMETERS_MD.read_text(encoding="utf-8")
    for name, _entry, _section, specs in gen.nodes():
        section = params.split(f"## `{name}`\n", 1)[1].split("\n## ", 1)[0]
        for s in specs:
            assert f"| `{s.name}` |" in section, (name, s.name)
    topics = gen.TOPICS_MD.read_text(encoding="utf-8")
    for spec in gen.topic_specs():
        assert f"| `{spec.name}` | `{spec.type}` |" in topics, spec.name


def test_the_check_names_a_stale_page(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    """--check exits 1 naming a page that differs (copies of the pages under tmp_path)."""
    gen = generator()
    gen.REPO = tmp_path
    copies = {}
    for page, make in gen.PAGES.items():
        copy = tmp_path / "docs" / page.name
        copy.parent.mkdir(exist_ok=True)
        copy.write_text(make(), encoding="utf-8")
        copies[copy] = make
    gen.PAGES = copies
    assert gen.main(["--check"]) == 0
    (tmp_path / "docs" / "topics.md").write_text("edited by hand\n", encoding="utf-8")
    assert gen.main(["--check"]) == 1
    assert "docs/topics.md is stale" in capsys.readouterr().err
