"""A log path means what it says: one .mcap file is that file, a folder is the bag in it.

Every log here is written by the project's own ``BagWriter`` (``test_log_tool.write_log``,
messages serialized by rclpy, no DDS) and copied into the layouts a user meets: a file on
its own, a file beside an unrelated MCAP, beside a garbage file named ``x.mcap``, a bag
folder, a run folder, a file of a finished bag with strangers beside it, and one file of a
bag that has two. Each verb of ``attitude-log`` (info, report, recover, the checks and
inputs of play and resim; ``test/ros/test_log_replay.py`` plays and re-simulates a single
file for real) and ``python -m attitude_log.report`` must read exactly the named log.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from test_log_tool import snapshot, write_log

from attitude_common import interfaces as itf
from attitude_log import cli, columns, play, report, resim
from attitude_log.reader import read_bag, read_metadata
from attitude_log.schema import METADATA_FILE

N_MAIN = 120        # samples of the log under test (per topic)
N_OTHER = 37        # samples of the unrelated log written beside it
TOPICS = [s.name for s in (itf.CLOCK, itf.ATTITUDE, itf.REFERENCE, itf.PLANT_TRUTH,
                           itf.CONTROLLER_STATE)]
GARBAGE = b"this is not an MCAP file, only named like one\n" * 20
K_S = 42.0          # the controller gain the run's params/controller.yaml records


@dataclass(frozen=True)
class Case:
    """One way of naming a log and what it must mean."""

    path: Path
    count: int                # messages per topic the log holds
    run_dir: Path | None      # the run it belongs to
    single_file: bool         # read as one file alone (no metadata.yaml describes it)
    files: tuple[str, ...]    # MCAP file names read


def _add_params(run: Path) -> None:
    (run / "params").mkdir()
    (run / "params" / "controller.yaml").write_text(yaml.safe_dump(
        {"controller": {"ros__parameters": {"k_s": K_S}}}), encoding="utf-8")


@pytest.fixture(scope="module")
def cases(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Case]:
    root = tmp_path_factory.mktemp("paths")
    run = root / "run"
    write_log(run, n=N_MAIN)
    _add_params(run)
    write_log(root / "other", n=N_OTHER)
    main_mcap = run / "bag" / "bag_0.mcap"
    other_mcap = root / "other" / "bag" / "bag_0.mcap"

    def folder_with(name: str, files: dict[str, Path | bytes]) -> Path:
        folder = root / name
        folder.mkdir()
        for fname, src in files.items():
            if isinstance(src, bytes):
                (folder / fname).write_bytes(src)
            else:
                shutil.copy(src, folder / fname)
        return folder

    folder_with("lone", {"one.mcap": main_mcap})
    folder_with("beside_other", {"one.mcap": main_mcap, "two.mcap": other_mcap})
    folder_with("beside_garbage", {"one.mcap": main_mcap, "x.mcap": GARBAGE})
    # a finished run whose bag folder got strangers: an unrelated MCAP and a garbage one
    shutil.copytree(run, root / "run_plus")
    shutil.copy(other_mcap, root / "run_plus" / "bag" / "two.mcap")
    (root / "run_plus" / "bag" / "x.mcap").write_bytes(GARBAGE)
    # a bag of two files (as a split recording leaves): metadata.yaml lists both
    split = folder_with("split", {"bag_0.mcap": main_mcap, "bag_1.mcap": other_mcap})
    meta = read_metadata(run / "bag")
    meta["relative_file_paths"] = ["bag_0.mcap", "bag_1.mcap"]
    meta["message_count"] = len(TOPICS) * (N_MAIN + N_OTHER)
    for t in meta["topics_with_message_count"]:
        t["message_count"] = N_MAIN + N_OTHER
    (split / METADATA_FILE).write_text(yaml.safe_dump(
        {"rosbag2_bagfile_information": meta}, sort_keys=False), encoding="utf-8")

    run_abs, plus_abs = run.absolute(), (root / "run_plus").absolute()
    return {
        "lone_file": Case(root / "lone" / "one.mcap", N_MAIN, None, True, ("one.mcap",)),
        "beside_unrelated_mcap": Case(root / "beside_other" / "one.mcap", N_MAIN, None, True,
                                      ("one.mcap",)),
        "beside_garbage_mcap": Case(root / "beside_garbage" / "one.mcap", N_MAIN, None, True,
                                    ("one.mcap",)),
        "bag_folder": Case(run / "bag", N_MAIN, run_abs, False, ("bag_0.mcap",)),
        "run_folder": Case(run, N_MAIN, run_abs, False, ("bag_0.mcap",)),
        # the one file metadata.yaml lists is that bag, strangers beside it or not
        "file_of_a_bag": Case(root / "run_plus" / "bag" / "bag_0.mcap", N_MAIN, plus_abs,
                              False, ("bag_0.mcap",)),
        "bag_folder_with_strangers": Case(root / "run_plus", N_MAIN, plus_abs, False,
                                          ("bag_0.mcap",)),
        # a file metadata.yaml does not list: that file alone, not part of the run
        "stranger_in_a_bag": Case(root / "run_plus" / "bag" / "two.mcap", N_OTHER, None, True,
                                  ("two.mcap",)),
        "one_of_two_files": Case(split / "bag_1.mcap", N_OTHER, None, True, ("bag_1.mcap",)),
        "two_file_bag": Case(split, N_MAIN + N_OTHER, None, False,
                             ("bag_0.mcap", "bag_1.mcap")),
    }


ALL = ["lone_file", "beside_unrelated_mcap", "beside_garbage_mcap", "bag_folder",
       "run_folder", "file_of_a_bag", "bag_folder_with_strangers", "stranger_in_a_bag",
       "one_of_two_files", "two_file_bag"]
# the report keeps one state per stamp: the two-file bag repeats the stamps of its first file
REPORTABLE = [c for c in ALL if c != "two_file_bag"]


@pytest.mark.parametrize("name", ALL)
def test_resolve(cases: dict[str, Case], name: str) -> None:
    case = cases[name]
    paths = columns.resolve_log(case.path)
    assert (paths.file is not None) == case.single_file
    assert paths.run_dir == case.run_dir
    assert tuple(f.name for f in paths.files()) == case.files
    assert paths.where == (case.path.absolute() if case.single_file else paths.bag_dir)
    assert columns.resolve_log(paths) is paths


@pytest.mark.parametrize("name", ALL)
def test_info(cases: dict[str, Case], name: str, capsys: pytest.CaptureFixture[str]) -> None:
    case = cases[name]
    before = snapshot(case.path.parent)
    assert cli.main(["info", str(case.path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["complete"] is True, out["problem"]
    assert {t: v["count"] for t, v in out["topics"].items()} == dict.fromkeys(TOPICS,
                                                                              case.count)
    assert out["message_count"] == len(TOPICS) * case.count
    assert tuple(out["files"]) == case.files and out["single_file"] == case.single_file
    assert cli.main(["info", str(case.path)]) == 0
    text = capsys.readouterr().out
    first = text.splitlines()[0]
    if case.single_file:
        assert first == f"log:       {case.path.absolute()} (this file alone)"
    else:
        assert "(this file alone)" not in first
    assert snapshot(case.path.parent) == before


def _report_cli(path: Path, out: Path) -> int:
    return cli.main(["report", str(path), "--out", str(out)])


def _report_py(path: Path, out: Path) -> int:
    return report.main([str(path), "--out", str(out)])


@pytest.mark.parametrize("front", [_report_cli, _report_py], ids=["attitude-log", "report.py"])
@pytest.mark.parametrize("name", REPORTABLE)
def test_report(cases: dict[str, Case], name: str, front: Callable[[Path, Path], int],
                tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    case = cases[name]
    before = snapshot(case.path.parent)
    out = tmp_path / "rep"
    assert front(case.path, out) == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples"] == case.count
    # the run's config.yaml (true inertia) is used exactly when the log is that run's
    assert ("theta_true" in summary) == (case.run_dir is not None)
    assert snapshot(case.path.parent) == before


@pytest.mark.parametrize("name", ALL)
def test_recover(cases: dict[str, Case], name: str, tmp_path: Path,
                 capsys: pytest.CaptureFixture[str]) -> None:
    case = cases[name]
    before = snapshot(case.path.parent)
    out = tmp_path / "saved"
    assert cli.main(["recover", str(case.path), "--out", str(out)]) == 0, \
        capsys.readouterr().err
    capsys.readouterr()
    assert read_metadata(out)["message_count"] == len(TOPICS) * case.count
    paths = columns.resolve_log(case.path)
    for topic in TOPICS:
        original = [m.data for _t, _ty, m in columns.iter_raw(paths, [topic])]
        assert len(original) == case.count
        assert sorted(m.data for m in read_bag(out, topics=[topic])) == sorted(original)
    assert snapshot(case.path.parent) == before


@pytest.mark.parametrize("name", ALL)
def test_play_plays_exactly_the_named_log(cases: dict[str, Case], name: str) -> None:
    """play's checks and its message source (what ``play`` publishes, in order)."""
    case = cases[name]
    paths, selected, synth = play.plan(case.path)
    assert set(selected) == set(TOPICS) - {itf.CLOCK.name} and not synth
    played = list(columns.iter_raw(paths, list(selected)))
    assert len(played) == len(selected) * case.count
    _paths, with_clock, _synth = play.plan(case.path, clock=True)
    assert itf.CLOCK.name in with_clock


@pytest.mark.parametrize("name", ALL)
def test_resim_reads_the_named_log_and_its_run(cases: dict[str, Case], name: str) -> None:
    """resim's inputs before its controller process starts: the checked log, the recorded
    samples fed, the recorded parameters (from the run only when the log is the run's)."""
    case = cases[name]
    paths = columns.open_log(case.path)
    assert columns.resolve_log(case.path) == paths
    raw = columns.collect_topics(paths, [itf.ATTITUDE.name, itf.REFERENCE.name,
                                        itf.CONTROLLER_STATE.name])
    assert {t: len(v) for t, v in raw.items()} == {
        itf.ATTITUDE.name: case.count, itf.REFERENCE.name: case.count,
        itf.CONTROLLER_STATE.name: case.count}
    params, changed = resim.merged_params(paths, None)
    assert params == ({"k_s": K_S} if case.run_dir is not None else {}) and not changed


# --------------------------------------------------------------------------- bad inputs


@pytest.mark.parametrize("command", ["info", "report", "play", "resim", "recover"])
def test_a_garbage_mcap_named_fails_naming_it(cases: dict[str, Case], command: str,
                                              tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    garbage = cases["beside_garbage_mcap"].path.with_name("x.mcap")
    before = snapshot(garbage.parent)
    extra = ["--out", str(tmp_path / "o")] if command in ("report", "recover") else []
    assert cli.main([command, str(garbage), *extra]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"attitude-log {command}: ")
    assert str(garbage.absolute()) in err and "MCAP" in err, err
    assert "one.mcap" not in err          # the good file beside it is not involved
    assert snapshot(garbage.parent) == before
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["info", "report", "play", "resim", "recover"])
def test_a_path_that_is_not_a_log(tmp_path: Path, command: str,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    assert cli.main([command, str(text)]) == 1
    assert f"{text} is not a log" in capsys.readouterr().err
    assert cli.main([command, str(tmp_path / "missing.mcap")]) == 1
    assert f"no log at {tmp_path / 'missing.mcap'}" in capsys.readouterr().err


def test_a_cut_off_file_beside_a_finished_one(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """A file without a summary (its recorder died) is reported and salvaged on its own;
    the finished file beside it is neither merged in nor blamed."""
    sent = write_log(tmp_path / "cut", n=N_MAIN, with_summary=False)
    write_log(tmp_path / "done", n=N_OTHER)
    folder = tmp_path / "mixed"
    folder.mkdir()
    shutil.copy(tmp_path / "cut" / "bag" / "bag_0.mcap", folder / "one.mcap")
    shutil.copy(tmp_path / "done" / "bag" / "bag_0.mcap", folder / "two.mcap")
    before = snapshot(folder)
    s = columns.log_info(folder / "one.mcap")
    assert not s.complete and "no MCAP summary" in s.problem and s.files == ["one.mcap"]
    assert 0 < s.topics[itf.ATTITUDE.name].count <= N_MAIN
    assert columns.log_info(folder / "two.mcap").complete
    for command in ("report", "play", "resim"):   # these need a finished log
        assert cli.main([command, str(folder / "one.mcap")]) == 1
        err = capsys.readouterr().err
        assert f"{(folder / 'one.mcap').absolute()} has no MCAP summary" in err, err
    assert cli.main(["recover", str(folder / "one.mcap")]) == 0
    capsys.readouterr()
    out = folder / "one_recovered"             # beside the file, named after it
    got = [m.data for m in read_bag(out, topics=[itf.ATTITUDE.name])]
    assert got == sent[itf.ATTITUDE.name][:len(got)] and len(got) == s.topics[
        itf.ATTITUDE.name].count
    assert {k: v for k, v in snapshot(folder).items()
            if not k.startswith("one_recovered")} == before


# --------------------------------------------------------------------------- outputs


def test_default_outputs_never_go_into_the_input(cases: dict[str, Case]) -> None:
    c = {n: columns.resolve_log(cases[n].path) for n in ALL}
    lone = cases["lone_file"].path
    assert c["lone_file"].default_output("report") == lone.with_name("one_report").absolute()
    assert c["lone_file"].default_output("recovered") == lone.with_name(
        "one_recovered").absolute()
    assert c["beside_garbage_mcap"].default_output("resim") == cases[
        "beside_garbage_mcap"].path.with_name("one_resim").absolute()
    run = cases["run_folder"].path.absolute()
    for name in ("bag_folder", "run_folder"):
        assert c[name].default_output("report") == run / "report"
        assert c[name].default_output("resim") == run / "resim"
        assert c[name].default_output("recovered") == run / "bag_recovered"
    plus = cases["file_of_a_bag"].run_dir
    assert plus is not None
    assert c["file_of_a_bag"].default_output("report") == plus / "report"
    # a stranger in a run's bag folder: beside that folder, named after the file
    assert c["stranger_in_a_bag"].default_output("report") == plus / "two_report"
    assert c["stranger_in_a_bag"].default_output("recovered") == plus / "two_recovered"
    split = cases["two_file_bag"].path.absolute()
    assert c["one_of_two_files"].default_output("report") == split.parent / "bag_1_report"
    for name, paths in c.items():
        for kind in ("report", "resim", "recovered"):
            assert not paths.inside_input(paths.default_output(kind)), (name, kind)
        if paths.file is not None:
            assert paths.inside_input(paths.file)
        assert paths.inside_input(paths.bag_dir) == paths.in_bag_folder


def test_report_and_recover_by_default_beside_a_lone_file(cases: dict[str, Case],
                                                          tmp_path: Path) -> None:
    folder = tmp_path / "loose"
    shutil.copytree(cases["beside_unrelated_mcap"].path.parent, folder)
    assert cli.main(["report", str(folder / "one.mcap")]) == 0
    assert json.loads((folder / "one_report" / "summary.json").read_text())[
        "samples"] == N_MAIN
    assert cli.main(["recover", str(folder / "two.mcap")]) == 0
    assert read_metadata(folder / "two_recovered")["message_count"] == len(
        TOPICS) * N_OTHER
    assert cli.main(["info", str(folder / "one.mcap")]) == 0   # outputs change nothing


def test_refuses_to_write_into_a_bag_folder(cases: dict[str, Case], tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    shutil.copytree(cases["bag_folder_with_strangers"].path, run)
    before = snapshot(run / "bag")
    stranger = run / "bag" / "two.mcap"
    assert cli.main(["report", str(stranger), "--out", str(run / "bag" / "r")]) == 1
    assert "refusing to write a report into the input" in capsys.readouterr().err
    assert cli.main(["recover", str(run / "bag" / "bag_0.mcap"), "--out",
                          str(run / "bag" / "r")]) == 1
    assert "refusing to write the recovered log into the input" in capsys.readouterr().err
    assert snapshot(run / "bag") == before
