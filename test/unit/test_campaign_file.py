"""Campaign files and the manifest: checked before any trial starts, naming the key.

Real campaign files written to tmp_path and loaded by ``campaign.load`` (the shipped one
too); a bad file through the real CLI (``cli.main``) exits non-zero naming the key and
leaves no results folder. The manifest: one line per key even when a result comes twice, a
torn last line (a killed coordinator) cut off, resume = exactly the missing keys, the CSV
is the same table. Cost: about 1 s (the first trials of each good campaign are checked
with ``scenario.load``).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from attitude_campaign import campaign, cli
from attitude_campaign import manifest as mf
from attitude_campaign.campaign import CampaignError, engine_options

GOOD: dict[str, Any] = {
    "name": "t", "scenario": "paper", "overrides": {"duration_s": 2.0}, "trials": 5,
    "seed": 7, "controllers": ["paper", "known_inertia"],
    "dispersions": {
        "plant.J_B": {"inertia": {"principal": [[18, 22], [15, 19], [13, 17]]}},
        "plant.sigma0": {"so3_uniform": {}},
        "plant.omega0": {"uniform": [-0.01, 0.01], "size": 3},
        "rate_hz": {"choice": [50.0, 100.0]},
        "transport_delay_samples": {"choice": [0, 1]},
    },
}


def write(tmp_path: Path, data: dict[str, Any], name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return p


def with_(**changes: Any) -> dict[str, Any]:
    d = json.loads(json.dumps(GOOD))
    for k, v in changes.items():
        if k.startswith("disp:"):
            d["dispersions"][k[5:]] = v
        else:
            d[k] = v
    return d


def test_shipped_campaign_loads_and_round_trips() -> None:
    camp = campaign.load("paper_dispersed")
    assert camp.name == "paper_dispersed" and camp.trials == 1000
    assert set(camp.controllers) == {"paper", "known_inertia", "nominal_inertia",
                                     "mrp_feedback", "filtered_pd"}
    assert camp.controllers["filtered_pd"] == {"Kp": 200.0, "Kd": 220.0, "cutoff_rad_s": 20.0}
    # nominal_inertia holds θ̂ at the base scenario's inertia (the paper's J), filled in
    assert camp.controllers["nominal_inertia"]["inertia_B"] == [
        20.0, 1.2, 0.9, 1.2, 17.0, 1.4, 0.9, 1.4, 15.0]
    assert engine_options("nominal_inertia", camp.controllers["nominal_inertia"]) == {
        "nominal_inertia_B": [20.0, 1.2, 0.9, 1.2, 17.0, 1.4, 0.9, 1.4, 15.0]}
    with pytest.raises(ValueError, match=r"inertia_B: .*positive definite"):
        engine_options("nominal_inertia", {"inertia_B": [1, 0, 0, 0, -1, 0, 0, 0, 1]})
    with pytest.raises(ValueError, match="K: unknown option"):
        engine_options("nominal_inertia", {"inertia_B": [1, 0, 0, 0, 1, 0, 0, 0, 1], "K": 1})
    keys = set(camp.dispersions)
    assert {"plant.J_B", "plant.sigma0", "plant.omega0", "plant.noise_std", "rate_hz",
            "transport_delay_samples"} <= keys
    assert camp.base["duration_s"] == 60.0 and camp.base["mode"] == "lockstep"
    again = campaign.from_mapping(camp.as_dict())
    assert again.as_dict() == camp.as_dict()


def test_good_file_resolves_base_and_overrides(tmp_path: Path) -> None:
    camp = campaign.load(write(tmp_path, GOOD))
    assert camp.base["reference"]["trajectory"] == "paper"  # the shipped paper scenario
    assert camp.base["duration_s"] == 2.0
    assert camp.controllers == {"paper": {}, "known_inertia": {}}
    sub = camp.with_selection(trials=2, controllers=["known_inertia"])
    assert sub.trials == 2 and list(sub.controllers) == ["known_inertia"]
    with pytest.raises(CampaignError, match="--controllers: mrp_feedback"):
        camp.with_selection(controllers=["mrp_feedback"])
    with pytest.raises(CampaignError, match="--trials"):
        camp.with_selection(trials=0)


@pytest.mark.parametrize(("data", "named"), [
    (with_(bogus=1), "bogus"),
    (with_(trials=0), "trials"),
    (with_(seed=-1), "seed"),
    (with_(seed="x"), "seed"),
    (with_(controllers=["paper", "pid"]), "controllers.pid"),
    (with_(controllers={"paper": [1]}), "controllers.paper"),
    (with_(scenario="no_such_scenario"), "scenario"),
    (with_(overrides={"rate_hz": -5.0}), "rate_hz"),
    (with_(**{"disp:plant.J_BB": {"uniform": [0, 1]}}), "dispersions.plant.J_BB"),
    (with_(**{"disp:plnt.J_B": {"uniform": [0, 1]}}), "dispersions.plnt.J_B"),
    (with_(**{"disp:mode": {"choice": ["realtime"]}}), "dispersions.mode"),
    (with_(**{"disp:plant.rate_hz": {"choice": [10.0]}}), "dispersions.plant.rate_hz"),
    (with_(**{"disp:reference.params.nope": {"uniform": [0, 1]}}),
     "dispersions.reference.params.nope"),
    (with_(**{"disp:plant.noise_std": {"uniform": [1]}}), "plant.noise_std"),
    (with_(**{"disp:plant.noise_std": {"gamma": [1, 2]}}), "plant.noise_std"),
    (with_(**{"disp:controller.k_s": {"normal": {"mean": 1, "std": 1, "truncate": [50, 60]}}}),
     "controller.k_s"),
    # moments that break the triangle inequality: no physical tensor
    (with_(**{"disp:plant.J_B": {"inertia": {"principal": [[50, 60], [1, 2], [1, 2]]}}}),
     "plant.J_B"),
    (with_(**{"disp:plant.J_B": {"inertia": {"principal": [[0, 2], [1, 2], [1, 2]]}}}),
     "plant.J_B"),
    # well-formed laws whose values no scenario accepts: found on the first trials
    (with_(**{"disp:rate_hz": {"choice": [0.5]}}), "rate_hz"),
    (with_(**{"disp:plant.noise_std": {"uniform": [-2.0, -1.0]}}), "noise_std"),
    (with_(**{"disp:plant.omega0": {"uniform": [0, 1], "size": 2}}), "omega0"),
])
def test_bad_file_stops_naming_the_key(tmp_path: Path, data: dict[str, Any],
                                       named: str) -> None:
    path = write(tmp_path, data)
    with pytest.raises(CampaignError, match=named.replace(".", r"\.").replace("[", r"\[")):
        campaign.load(path)


def test_cli_refuses_a_bad_file_before_any_trial(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    bad = write(tmp_path, with_(**{"disp:plant.J_B": {"inertia": {
        "principal": [[50, 60], [1, 2], [1, 2]]}}}))
    out = tmp_path / "results"
    assert cli.main(["run", str(bad), "--out", str(out), "--quiet"]) == 2  # usage
    err = capsys.readouterr().err
    assert "plant.J_B" in err and "triangle" in err
    assert not out.exists()  # no folder, no cluster, no trial
    assert cli.main(["run", "no_such_campaign", "--out", str(out)]) == 2
    assert "no shipped campaign" in capsys.readouterr().err


def rec(index: int, controller: str = "paper", status: str = "ok") -> dict[str, Any]:
    return {"index": index, "controller": controller, "seed": 1, "status": status,
            "error": None, "dispersions": {"plant.J_B": [float(index)] * 9, "rate_hz": 50.0},
            "metrics": {"e_norm_final": 0.1 * index, "theta_hat_final": {"J11": 1.0},
                        "time_e_below_0.01_s": None},
            "wall_s": 0.5, "worker": "w0", "e_norm_1hz": [1.0, float("nan")]}


def test_manifest_once_per_key_torn_line_and_missing(tmp_path: Path) -> None:
    with mf.ManifestWriter(tmp_path) as w:
        assert len(w.append([rec(0), rec(1), rec(0, "known_inertia")])) == 3
        again = w.append([rec(1), rec(2)])  # a batch that came again
        assert [r["index"] for r in again] == [2]
        assert w.n_duplicates == 1
    path = tmp_path / mf.MANIFEST
    lines = path.read_text().splitlines()
    assert len(lines) == 4 and all(json.loads(x)["e_norm_1hz"][1] is None for x in lines)
    # a coordinator killed in the middle of a line: the torn piece is cut off on reopening
    with open(path, "ab") as f:
        f.write(mf.line_of(rec(3)).encode()[:25])
    assert mf.done_keys(tmp_path) == {(0, "paper"), (1, "paper"), (2, "paper"),
                                      (0, "known_inertia")}
    assert mf.missing(tmp_path, 4, ["paper", "known_inertia"]) == [
        (3, "paper"), (1, "known_inertia"), (2, "known_inertia"), (3, "known_inertia")]
    with mf.ManifestWriter(tmp_path) as w:
        w.append([rec(3)])
    assert [json.loads(x)["index"] for x in path.read_text().splitlines()] == [0, 1, 0, 2, 3]
    with open(mf.write_csv(tmp_path), encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 5
    assert rows[0]["controller"] == "known_inertia" and rows[1]["plant.J_B[8]"] == "0.0"
    assert rows[-1]["metrics.e_norm_final"] == str(0.1 * 3)
    assert rows[-1]["metrics.theta_hat_final.J11"] == "1.0"


def test_plain_makes_json_ready_values() -> None:
    """Numpy scalars and arrays become numbers and lists, tuples lists, non-finite floats
    None (JSON has no NaN), bools stay bools; plain Python leaves pass unchanged."""
    got = mf.plain({"a": np.array([1.5, np.nan]), 3: (np.int64(2), np.float32(0.5)),
                    "b": [True, np.bool_(False), float("inf"), -0.0, 7, "x", None],
                    "c": np.float64(-np.inf)})
    assert got == {"a": [1.5, None], "3": [2, 0.5], "b": [True, False, None, -0.0, 7, "x",
                                                          None], "c": None}
    assert type(got["3"][0]) is int and type(got["b"][1]) is bool
    assert json.loads(json.dumps(got, allow_nan=False)) == got


def test_csv_of_rows_with_different_columns_is_the_plain_table(tmp_path: Path) -> None:
    """write_csv (one parse per line, rows spilled under their column layout) gives the
    table that holding every flat row and writing them with a DictWriter gives: columns in
    order of first appearance, a row's missing cells empty, the first line of a key kept."""
    failed = {**rec(4), "status": "failed", "error": "ValueError: boom", "metrics": {}}
    extra = rec(2, "mrp_feedback")
    extra["dispersions"]["plant.noise_std"] = 1e-5  # a column the first rows do not have
    lines = [rec(3), failed, extra, rec(1), rec(3), rec(0, "mrp_feedback")]
    with mf.ManifestWriter(tmp_path) as w:
        w.append(lines)
    with open(tmp_path / mf.MANIFEST, "a", encoding="utf-8") as f:  # a key written twice
        f.write(mf.line_of({**rec(1), "wall_s": 9.0}) + "\n")
    rows: dict[tuple[str, int], dict[str, Any]] = {}
    columns: list[str] = []
    for line in (tmp_path / mf.MANIFEST).read_text().splitlines():
        r = json.loads(line)
        row = mf.flat_row(r)
        rows.setdefault((r["controller"], r["index"]), row)
        columns += [k for k in row if k not in columns]
    want = tmp_path / "want.csv"
    with open(want, "w", newline="", encoding="utf-8") as f:
        dw = csv.DictWriter(f, fieldnames=columns)
        dw.writeheader()
        for k in sorted(rows):
            dw.writerow(rows[k])
    got = mf.write_csv(tmp_path)
    assert got.read_bytes() == want.read_bytes()
    table = list(csv.DictReader(got.open(encoding="utf-8")))
    assert [(r["controller"], r["index"]) for r in table] == [
        ("mrp_feedback", "0"), ("mrp_feedback", "2"), ("paper", "1"), ("paper", "3"),
        ("paper", "4")]
    assert table[0]["plant.noise_std"] == "" and table[1]["plant.noise_std"] == "1e-05"
    assert table[2]["wall_s"] == "0.5"  # the first line of (1, paper), not the later one
    assert table[4]["error"] == "ValueError: boom" and table[4]["metrics.e_norm_final"] == ""


def test_manifest_refuses_incomplete_records(tmp_path: Path) -> None:
    bad = rec(0)
    del bad["worker"]
    with mf.ManifestWriter(tmp_path) as w, pytest.raises(mf.ManifestError, match="worker"):
        w.append([bad])
    with mf.ManifestWriter(tmp_path) as w, pytest.raises(mf.ManifestError, match="status"):
        w.append([rec(0, status="maybe")])
    # the manifest is read as a stream: the first complete line that is not JSON is named
    (tmp_path / mf.MANIFEST).write_text(mf.line_of(rec(0)) + '\nnot json\n')
    with pytest.raises(mf.ManifestError, match="line 2"):
        mf.done_keys(tmp_path)


def test_a_trial_the_scenario_refuses_fails_alone_and_a_runaway_is_stopped(
        tmp_path: Path) -> None:
    """Real trials through the runner's task (no cluster): seed 0 draws a negative noise
    level for trials 5..7 only, past the first trials checked at load time; those are
    recorded as failed with the key in the error and the others fly. A rate bound below
    the initial rate stops every trial at its first sample as diverged."""
    from attitude_campaign import worker

    data = with_(seed=0, trials=8, controllers={"paper": {}, "known_inertia": {
        "omega_limit_rad_s": 0.05}}, overrides={"duration_s": 1.0, "rate_hz": 50.0},
        dispersions={"plant.noise_std": {"uniform": [-0.5e-4, 1e-4]},
                     "plant.omega0": {"uniform": [0.1, 0.2], "size": 3}})
    camp = campaign.load(write(tmp_path, data))
    recs = worker.run_trials(camp, "paper", list(range(8)))
    assert [r["status"] for r in recs] == ["ok"] * 5 + ["failed"] * 3
    for r in recs[5:]:
        assert "plant.noise_std" in r["error"] and r["metrics"] == {}
    assert all(r["metrics"]["samples"] == 51 for r in recs[:5])
    ran = worker.run_trials(camp, "known_inertia", [0, 1])
    assert [r["status"] for r in ran] == ["diverged", "diverged"]
    assert [r["metrics"]["samples"] for r in ran] == [1, 1]


def test_default_core_batches_cover_every_key_in_equal_consecutive_runs() -> None:
    """The coordinator's default core-engine tasks: every key once, one controller per
    task, consecutive indices, at least TASKS_PER_WORKER per worker, at most MAX_BATCH
    trials, sizes within one of each other; made from the keys alone (no campaign, so no
    per-trial draw)."""
    from attitude_campaign import coordinator as runner

    keys = [(i, c) for c in ("paper", "known_inertia") for i in range(40)]
    got = list(runner.core_batches(keys, workers=2))
    assert sorted((i, c) for c, idx in got for i in idx) == sorted(keys)
    assert [c for c, _ in got] == ["paper"] * 8 + ["known_inertia"] * 8
    for _c, idx in got:
        assert idx == list(range(idx[0], idx[0] + len(idx)))
    assert {len(idx) for _, idx in got} == {5}
    many = [(i, "paper") for i in range(100_000)]
    sizes = [len(idx) for _, idx in runner.core_batches(many, workers=2)]
    assert sum(sizes) == 100_000 and max(sizes) <= runner.MAX_BATCH and len(sizes) == 100
    assert max(sizes) - min(sizes) <= 1
    assert [len(idx) for _, idx in runner.core_batches(many[:3], workers=2)] == [1, 1, 1]


def test_small_core_campaign_flies_in_process_and_reruns_exactly(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """No --workers, a few trials: flown in this process with the compiled engine (the
    kernel's compile/load time printed first); ``rerun`` of any line with the campaign's
    engine reproduces its metrics exactly (exit 0), for every controller."""
    data = dict(GOOD, controllers={"paper": {}, "nominal_inertia": {},
                                   "mrp_feedback": {"Ki": 0.01, "gyro_noise_std_rad_s": 1e-4}},
                trials=3)
    data["dispersions"] = dict(GOOD["dispersions"], **{"plant.noise_std": {"uniform": [0, 1e-4]}})
    out = tmp_path / "res"
    assert cli.main(["run", str(write(tmp_path, data)), "--out", str(out), "--no-report"]) == 0
    err = capsys.readouterr().err
    assert "core engine: kernel " in err and "flown in this process" in err
    recs = list(mf.read(out))
    assert len(recs) == 9 and {r["status"] for r in recs} == {"ok"}
    nominal = next(r for r in recs if r["controller"] == "nominal_inertia")
    assert nominal["metrics"]["theta_hat_final"] == {  # the paper's J, never adapted
        "J11": 20.0, "J22": 17.0, "J33": 15.0, "J12": 1.2, "J13": 0.9, "J23": 1.4}
    for controller in ("paper", "nominal_inertia", "mrp_feedback"):
        assert cli.main(["rerun", str(out), "2", "--controller", controller]) == 0
        assert "reproduces the manifest's metrics exactly" in capsys.readouterr().err


def test_a_small_campaign_does_not_import_dask() -> None:
    """worker_name outside a worker: host:pid, without importing distributed (0.2 s of a
    40-trial iteration's 2 s)."""
    import subprocess
    import sys

    code = ("import sys, attitude_campaign.worker as r; name = r.worker_name(); "
            "print(name.count(':'), 'distributed' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split()
    assert out == ["1", "False"], out
