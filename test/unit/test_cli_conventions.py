"""docs/cli.md against the code: the flags table, the renames and the exit codes are the
argparse definitions and ``attitude_common.cli.Exit``; every tool and node answers
``--help`` and ``--version``; optional-value flags leave the scenario alone.

~15 s: the parsers in process, one short process per console entry point."""

from __future__ import annotations

import argparse
import configparser
import re
import subprocess
import sys
from pathlib import Path

import pytest

from attitude_common import cli
from attitude_common.cli import Exit, subcommands

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "cli.md"


def tool_parsers() -> dict[str, argparse.ArgumentParser]:
    """'attitude-stack run' -> its parser, for every tool and sub-command."""
    from attitude_campaign.cli import parser as campaign_parser
    from attitude_hil.emulator import build_parser as emulator_parser
    from attitude_log.cli import build_parser as log_parser
    from attitude_view import log_view, viewer_node
    from launch_scripts.cli import build_parser as stack_parser

    out: dict[str, argparse.ArgumentParser] = {}

    def walk(name: str, p: argparse.ArgumentParser) -> None:
        subs = subcommands(p)
        for sub_name, sub in subs.items():
            if (name, sub_name) != ("attitude-log", "view"):   # a front: the real one below
                walk(f"{name} {sub_name}", sub)
        if not subs:
            out[name] = p

    walk("attitude-stack", stack_parser())
    walk("attitude-log", log_parser())
    view = argparse.ArgumentParser(prog="attitude-log view")
    log_view.add_arguments(view)
    out["attitude-log view"] = cli.conventions(view)
    walk("attitude-campaign", campaign_parser())
    out["attitude-view"] = viewer_node.build_parser()
    out["hw-emulator"] = emulator_parser()
    return out


def table(heading: str) -> list[list[str]]:
    """The rows (cells) of the first table under ``## heading`` in docs/cli.md."""
    text = DOC.read_text(encoding="utf-8")
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in r.strip("|").split("|")] for r in rows[2:]]


def flags_in(cell: str) -> list[str]:
    return re.findall(r"`(-[-\w]+)`", cell)


def current_flags(p: argparse.ArgumentParser) -> set[str]:
    return {o for a in p._actions if a.help != argparse.SUPPRESS for o in a.option_strings}


def test_the_flags_table_is_the_argparse_definitions() -> None:
    parsers = tool_parsers()
    documented: dict[str, set[str]] = {}
    for flag_cell, _value, _meaning, tools in table("Flags"):
        names = set(parsers) if tools == "every tool and node" else \
            {t.strip() for t in tools.split(",")}
        assert names <= set(parsers), f"{flag_cell}: unknown tools {names - set(parsers)}"
        for flag in flags_in(flag_cell):
            assert flag not in documented, f"{flag}: two rows (one meaning per flag name)"
            documented[flag] = names
    actual: dict[str, set[str]] = {}
    for tool, p in parsers.items():
        for flag in current_flags(p):
            actual.setdefault(flag, set()).add(tool)
    assert set(actual) == set(documented), (
        f"undocumented: {sorted(set(actual) - set(documented))}; "
        f"gone: {sorted(set(documented) - set(actual))}")
    for flag, tools in actual.items():
        assert tools == documented[flag], (flag, sorted(tools ^ documented[flag]))


def test_a_flag_with_a_unit_names_it() -> None:
    suffix = {"[s]": "-s", "[Hz]": "-hz", "[MB]": "-mb", "[ms]": "-ms"}
    for flag_cell, value, _meaning, _tools in table("Flags"):
        for flag in flags_in(flag_cell):
            if value in suffix:
                assert flag.endswith(suffix[value]), (flag, value)
            for unit, end in suffix.items():
                if flag.endswith(end) and flag not in ("--view-host",):
                    assert value == unit, (flag, value)


def test_every_default_is_in_the_help() -> None:
    for tool, p in tool_parsers().items():
        for a in p._actions:
            if a.help == argparse.SUPPRESS or isinstance(
                    a, argparse._HelpAction | argparse._VersionAction) or a.nargs == 0:
                continue
            shown = cli.HelpFormatter(tool)._get_help_string(a)
            where = f"{tool} {'/'.join(a.option_strings) or a.dest}"
            assert a.help, f"{where}: no help"
            if a.option_strings and not a.required:
                assert "default" in shown, f"{where}: the help shows no default: {shown!r}"


def test_renames_keep_the_old_spelling_with_a_warning(
        capsys: pytest.CaptureFixture[str]) -> None:
    parsers = tool_parsers()
    rows = table("Renamed flags")
    documented = {(tool.strip(), old.strip("`")): new.strip("`")
                  for old, new, tools in rows for tool in tools.split(",")}
    actual = {(prog, old): new for (prog, old), new in cli.RENAMED.items() if prog in parsers}
    assert actual == documented
    values = {"--mode": "native", "--source": "stack", "--host": "127.0.0.2"}
    for (tool, old), new in documented.items():
        p = parsers[tool]
        value = values.get(old, "7")
        needs = {"attitude-log view": ["LOG"], "attitude-log play": ["LOG"],
                 "attitude-stack node": ["controller", "paper"]}.get(tool, [])
        old_args = p.parse_args([*needs, old, value])
        assert f"{old} is deprecated" in capsys.readouterr().err
        new_args = p.parse_args([*needs, new, value])
        assert capsys.readouterr().err == ""
        assert vars(old_args) == vars(new_args), (tool, old, new)


def test_every_help_ends_with_the_exit_codes() -> None:
    for tool, p in tool_parsers().items():
        assert "3 lockstep timeout" in p.format_help().replace("\n", " "), tool


def test_the_exit_code_table_is_the_enum() -> None:
    rows = [(int(code), name, meaning) for code, name, meaning in table("Exit codes")]
    assert rows == [(int(e), e.name, cli.EXIT_MEANING[e]) for e in Exit]
    assert len({int(e) for e in Exit}) == len(Exit)   # one cause per number


def test_the_old_users_of_a_code_take_it_from_the_table() -> None:
    from attitude_common import lockstep, params
    from attitude_hil import emulator
    from attitude_log import cli as log_cli
    from launch_scripts import remote

    assert lockstep.EXIT_LOCKSTEP_TIMEOUT == Exit.LOCKSTEP_TIMEOUT == 3
    assert params.EXIT_BAD_PARAMETER == Exit.USAGE
    assert emulator.EXIT_LINK == Exit.LINK_FAILED
    assert log_cli.EXIT_MISMATCH == Exit.MISMATCH
    assert remote.EXIT_VANISHED == Exit.LAUNCHER_GONE
    assert cli.node_failure_code(3) == 3 and cli.node_failure_code(-9) == 1
    assert cli.node_failure_code(0) == 1 and cli.node_failure_code(None) == 1


@pytest.mark.parametrize(("argv", "scenario", "view", "foxglove"), [
    (["--view", "paper"], "paper", "web", None),
    (["--view", "native", "slew"], "slew", "native", None),
    (["slew", "--view"], "slew", "web", None),
    (["--foxglove", "paper"], "paper", None, 8765),
    (["--foxglove", "9000", "spin"], "spin", None, 9000),
    (["--view", "--foxglove", "paper"], "paper", "web", 8765),
    (["--view=native", "paper"], "paper", "native", None),
])
def test_optional_values_never_swallow_the_scenario(argv: list[str], scenario: str,
                                                    view: str | None,
                                                    foxglove: int | None) -> None:
    from launch_scripts.cli import OPTIONAL_VALUES, build_parser

    args = build_parser().parse_args(cli.optional_values(["run", *argv], OPTIONAL_VALUES))
    assert (args.scenario, args.view, args.foxglove) == (scenario, view, foxglove)


def test_lists_are_comma_separated() -> None:
    p = tool_parsers()["attitude-log play"]
    a = p.parse_args(["LOG", "--topics", "/a,/b", "/c", "--exclude", "/d"])
    assert a.topics == ["/a", "/b", "/c"] and a.exclude == ["/d"]
    n = tool_parsers()["attitude-stack node"]
    assert n.parse_args(["controller", "paper", "--static-peers", "h1,h2"]).static_peers == \
        "h1;h2"


def console_scripts() -> dict[str, str]:
    """name -> module:function of setup.py's entry points."""
    text = (REPO / "setup.py").read_text(encoding="utf-8")
    return dict(re.findall(r'"([\w-]+) = ([\w.]+:\w+)"', text))


def run_entry(target: str, name: str, *args: str) -> subprocess.CompletedProcess[str]:
    module, func = target.split(":")
    code = (f"import sys; sys.argv = [{name!r}, *{list(args)!r}]; from {module} import {func}; "
            f"sys.exit({func}())")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, check=False, cwd=REPO)


def test_every_console_entry_point_prints_its_version() -> None:
    scripts = console_scripts()
    assert len(scripts) == 10, scripts
    setup_cfg = configparser.ConfigParser()
    setup_cfg.read(REPO / "setup.cfg")
    for name, target in scripts.items():
        proc = run_entry(target, name, "--version")
        assert proc.returncode == 0, (name, proc.stderr)
        assert proc.stdout.strip() == f"{name} (attitude_stack) {cli.version()}", (name, proc)


@pytest.mark.parametrize(("name", "ros_name", "param"), [
    ("controller_node", "controller", "k_s"),
    ("reference_node", "reference", "trajectory"),
    ("plant_node", "plant", "J_B"),
    ("recorder_node", "recorder", "flush_period_s"),
    ("hil_bridge", "hil_bridge", "key_file"),
])
def test_a_node_answers_help_without_starting(name: str, ros_name: str, param: str) -> None:
    """--help before --ros-args: the ROS node name and the parameters, exit 0, and no node
    (a started node logs its ready line and would wait for a stop signal: the timeout)."""
    proc = run_entry(console_scripts()[name], name, "--help", "--ros-args", "-p", "x:=1")
    assert proc.returncode == 0, proc.stderr
    assert f"ROS node name: {ros_name} " in proc.stdout
    assert f"\n  {param} = " in proc.stdout, proc.stdout
    assert "ready" not in proc.stdout + proc.stderr


def test_the_viewer_parameter_memory_limit_mb_keeps_its_old_spelling(
        capsys: pytest.CaptureFixture[str]) -> None:
    from attitude_view.viewer_node import memory_limit_mb

    assert memory_limit_mb({"memory_limit_mb": 100, "memory_limit_MB": 0}) == 100
    assert capsys.readouterr().err == ""
    assert memory_limit_mb({"memory_limit_mb": 100, "memory_limit_MB": 64}) == 64
    assert "memory_limit_MB is deprecated" in capsys.readouterr().err


@pytest.mark.parametrize(("counts", "interrupted", "code"), [
    ({"ok": 3, "diverged": 1, "failed": 0}, False, Exit.OK),       # diverged is a result
    ({"ok": 3, "diverged": 0, "failed": 1}, False, Exit.TRIALS_FAILED),
    ({"ok": 1, "diverged": 0, "failed": 1}, True, Exit.INTERRUPTED),
])
def test_a_campaign_with_failed_trials_exits_non_zero(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], counts: dict[str, int],
        interrupted: bool, code: Exit) -> None:
    from attitude_campaign import cli as campaign_cli
    from attitude_campaign.coordinator import RunSummary

    summary = RunSummary(tmp_path, sum(counts.values()), sum(counts.values()), counts, 0, 1.0,
                         interrupted=interrupted, workers=1)
    assert campaign_cli._finish(summary, argparse.Namespace(no_report=True)) == code
    assert capsys.readouterr().out == f"{tmp_path}\n"   # the folder: stdout, alone


def test_library_errors_name_values_and_each_cli_names_its_flags(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]
                                                                  ) -> None:
    """A library function's error names its parameter; the CLI says the flag that sets it
    (attitude-log play: --speed, not the library's rate)."""
    from attitude_common.cli import as_flags

    assert as_flags("rate: must be positive, got -1", {"rate": "--speed"}) == \
        "--speed: must be positive, got -1"
    assert as_flags("engine stack: no node", {"engine": "--engine"}) == "--engine stack: no node"
    assert as_flags("other: x", {"rate": "--speed"}) == "other: x"
    from attitude_log import cli as log_cli
    from attitude_log import play

    with pytest.raises(play.LogError, match=r"^rate: must be positive"):
        play.play(tmp_path / "none", rate=-1.0)
    assert log_cli.main(["play", str(tmp_path / "none"), "--speed", "-1"]) != 0
    assert "--speed: must be positive" in capsys.readouterr().err
