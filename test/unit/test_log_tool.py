"""attitude-log without DDS: info, column decoding, report + .rrd, recover, bad inputs.

Logs are written with the real ``BagWriter`` from messages serialized by rclpy (no DDS
involved), then read by the tool's library functions and its CLI front (``main``).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock

from attitude_common import interfaces as itf
from attitude_log import cli, columns
from attitude_log.reader import read_bag, read_metadata
from attitude_log.report import write_log_report
from attitude_log.schema import BagError, message_definition_text
from attitude_log.writer import BagWriter
from msg_defs.msg import AttitudeMRP, AttitudeReference, ControllerState, PlantTruth

N = 400           # samples at 100 Hz: 4 s of sim time
T0_NS = 1_700_000_000_000_000_000   # log (wall) time of the first message [ns]


def _stamp(msg: object, ns: int) -> None:
    header = msg.header  # type: ignore[attr-defined]
    header.stamp.sec, header.stamp.nanosec = divmod(ns, 1_000_000_000)


def write_log(folder: Path, n: int = N, with_summary: bool = True) -> dict[str, list[bytes]]:
    """A small run folder (config.yaml + bag/) with every topic the report reads."""
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text("plant:\n  J_B: [20, 1.2, 0.9, 1.2, 17, 1.4, 0.9, 1.4, "
                                        "15]\n", encoding="utf-8")
    sent: dict[str, list[bytes]] = {}
    writer = BagWriter(folder / "bag", chunk_size_bytes=4096)
    for k in range(n):
        t = k * 10_000_000
        log_t = T0_NS + k * 10_000_000
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(t, 1_000_000_000)
        att = AttitudeMRP(seq=k)
        att.q.x, att.q.y, att.q.z = 0.1 * np.sin(k * 0.01), 0.2, 0.01 * k
        _stamp(att, t)
        ref = AttitudeReference(trajectory="paper" if k % 2 else "x")
        ref.q_d.x, ref.q_d_dot.y = np.cos(k * 0.02), 0.3 + 1e-3 * k
        _stamp(ref, t)
        truth = PlantTruth(seq=k)
        truth.q.x, truth.omega.z = att.q.x, 0.05 * k
        _stamp(truth, t)
        state = ControllerState(seq=k, theta_hat=[k * 0.1 + i for i in range(6)],
                                n_rejected_attitude=k // 100, status_text="held" * (k % 3))
        state.e.x, state.torque.y = 1.0 / (1 + k), -0.5 * k
        _stamp(state, t)
        state.header.frame_id = "body" * (k % 2)   # varying string lengths shift the layout
        for spec, msg in ((itf.CLOCK, clock), (itf.ATTITUDE, att), (itf.REFERENCE, ref),
                          (itf.PLANT_TRUTH, truth), (itf.CONTROLLER_STATE, state)):
            data = serialize_message(msg)
            writer.write(spec.name, spec.type, data, log_t, log_t, k)
            sent.setdefault(spec.name, []).append(data)
    if with_summary:
        writer.close()
    else:   # what a SIGKILL leaves: flushed chunks, no summary, footer or metadata.yaml
        writer.flush()
        writer._stream.close()
    return sent


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[bytes]]]:
    folder = tmp_path_factory.mktemp("log") / "run"
    return folder, write_log(folder)


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_info_from_summary(run: tuple[Path, dict], capsys: pytest.CaptureFixture[str]) -> None:
    folder, sent = run
    s = columns.log_info(folder)
    assert s.complete and s.paths.bag_dir == (folder / "bag").absolute()
    assert {n: t.count for n, t in s.topics.items()} == {n: len(v) for n, v in sent.items()}
    assert s.topics[itf.ATTITUDE.name].ros_type == itf.ATTITUDE.type
    assert s.duration_s == pytest.approx((N - 1) * 0.01)
    assert s.rate_hz(itf.ATTITUDE.name) == pytest.approx(100.0)
    assert (s.sim_start_ns, s.sim_end_ns, s.sim_source) == (0, (N - 1) * 10_000_000, "/clock")
    assert cli.main(["info", str(folder), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["complete"] is True and out["topics"]["/clock"]["count"] == N


def test_decode_columns_equals_rclpy(run: tuple[Path, dict]) -> None:
    _folder, sent = run
    datas = sent[itf.CONTROLLER_STATE.name]
    cols = columns.decode_columns(itf.CONTROLLER_STATE.type,
                                 message_definition_text(itf.CONTROLLER_STATE.type), datas,
                                 ["seq", "e.x", "torque.y", "theta_hat", "n_rejected_attitude",
                                  "status", "header.stamp.nanosec"])
    msgs = [deserialize_message(d, ControllerState) for d in datas]
    assert np.array_equal(cols["theta_hat"], [list(m.theta_hat) for m in msgs])
    assert np.array_equal(cols["e.x"], [m.e.x for m in msgs])
    assert np.array_equal(cols["torque.y"], [m.torque.y for m in msgs])
    assert np.array_equal(cols["n_rejected_attitude"], [m.n_rejected_attitude for m in msgs])
    assert np.array_equal(cols["header.stamp.nanosec"], [m.header.stamp.nanosec for m in msgs])
    with pytest.raises(columns.LogError, match="no field"):
        columns.decode_columns(itf.CONTROLLER_STATE.type,
                              message_definition_text(itf.CONTROLLER_STATE.type), datas,
                              ["omega.x"])


def rclpy_run_data(folder: Path) -> object:
    """The report's series of the run ``folder`` from rclpy-deserialized messages, one by
    one (what the report's loader computed before it decoded columns)."""
    from attitude_common.mrp import omega_from_mrp_rates, theta_from_inertia
    from attitude_log import report

    def vec(v: object) -> list[float]:
        return [v.x, v.y, v.z]  # type: ignore[attr-defined]

    by_topic: dict[str, dict[int, object]] = {}
    for m in read_bag(folder / "bag"):
        if m.topic in (itf.CONTROLLER_STATE.name, itf.PLANT_TRUTH.name, itf.REFERENCE.name):
            msg = deserialize_message(m.data, {itf.CONTROLLER_STATE.name: ControllerState,
                                               itf.PLANT_TRUTH.name: PlantTruth,
                                               itf.REFERENCE.name: AttitudeReference}[m.topic])
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            by_topic.setdefault(m.topic, {})[stamp] = msg   # a repeated stamp keeps the last
    states, truth, refs = (by_topic.get(t.name, {}) for t in (
        itf.CONTROLLER_STATE, itf.PLANT_TRUTH, itf.REFERENCE))
    ts, tt = sorted(states), sorted(set(truth) & set(refs))
    om = np.array([omega_from_mrp_rates(np.array(vec(refs[t].q_d)), np.array(vec(
        refs[t].q_d_dot))) - np.array(vec(truth[t].omega)) for t in tt]).reshape(-1, 3)
    J = np.array([20, 1.2, 0.9, 1.2, 17, 1.4, 0.9, 1.4, 15], dtype=float).reshape(3, 3)
    # e from the truth at each state stamp, with the reference brought there one sample at
    # a time as the controller's buffer does (newest reference at or before the stamp)
    from attitude_ctrl.reference import ReferenceSample
    from attitude_ctrl.reference_buffer import extrapolate

    ref_ts = sorted(refs)
    e_truth = np.full((len(ts), 3), np.nan)
    for k, t in enumerate(ts):
        older = [r for r in ref_ts if r <= t]
        if t in truth and older and t - older[-1] <= 500_000_000:
            m = refs[older[-1]]
            r = extrapolate(ReferenceSample(*(np.array(vec(getattr(m, f))) for f in (
                "q_d", "q_d_dot", "q_d_ddot", "q_d_dddot"))), (t - older[-1]) * 1e-9)
            e_truth[k] = r.q_d - np.array(vec(truth[t].q))
    return report.RunData(
        (np.array(ts) - ts[0]) * 1e-9, np.array([vec(states[t].e) for t in ts]),
        np.array([list(states[t].theta_hat) for t in ts]),
        np.array([vec(states[t].torque) for t in ts]), (np.array(tt) - ts[0]) * 1e-9, om,
        theta_from_inertia(J), int(states[ts[-1]].n_rejected_attitude),
        n_rejected_unmatched=int(truth[max(truth)].n_rejected_unmatched) if truth else None,
        e_truth=e_truth if truth else None)


def summary_of(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_report_and_rrd_match_the_log(run: tuple[Path, dict], tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    from attitude_log import report

    folder, sent = run
    out = write_log_report(folder, tmp_path / "rep")
    for name in ("fig1_attitude_error", "fig2_angular_velocity_error",
                 "fig3_inertia_estimates", "fig4_control_torque"):
        assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    summary = json.loads((out / "summary.json").read_text())
    reference = report.summary(rclpy_run_data(folder))   # independent of the column loader
    assert report.summary(report.load_run(folder / "bag")) == summary_of(out)
    assert summary.keys() == reference.keys()
    for key, value in reference.items():
        assert summary[key] == (value if value is None else
                                pytest.approx(value, rel=1e-12, abs=1e-15)), key
    last = deserialize_message(sent[itf.CONTROLLER_STATE.name][-1], ControllerState)
    assert summary["theta_hat_final"]["J12"] == last.theta_hat[3]

    rows: dict[str, int] = {}
    values: dict[str, np.ndarray] = {}
    for chunk in RrdReader(out / "recording.rrd").stream().collect().stream():
        if chunk.is_static:
            continue
        assert chunk.timeline_names == ["sim_time"]
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        batch = chunk.to_record_batch()
        for col in batch.schema.names:
            if col.startswith(("Scalars:", "Transform3D:quaternion")):
                values[chunk.entity_path] = np.array(batch.column(col).to_pylist())
    assert rows == {e: N for e in ("/world/body/actual", "/world/body/desired", "/plots/e",
                                   "/plots/e_truth", "/plots/omega_tilde", "/plots/theta_hat",
                                   "/plots/tau")}
    assert values["/plots/theta_hat"].shape == (N, 6)
    assert values["/plots/theta_hat"][-1].tolist() == list(last.theta_hat)
    q = values["/world/body/actual"][0]
    assert np.linalg.norm(q) == pytest.approx(1.0)


def test_recover_a_cut_off_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "run"
    sent = write_log(folder, with_summary=False)
    mcap = folder / "bag" / "bag_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[:-1000])        # and a torn last chunk
    before = snapshot(folder)
    s = columns.log_info(folder)
    assert not s.complete and "cut off" in s.problem
    with pytest.raises(BagError, match="recover"):
        list(read_bag(folder / "bag"))
    assert cli.main(["recover", str(folder)]) == 0
    assert "recovered" in capsys.readouterr().out
    out = folder / "bag_recovered"
    assert snapshot(folder / "bag") == {k[4:]: v for k, v in before.items()
                                        if k.startswith("bag/")}
    info = read_metadata(out)
    got = {t: [m.data for m in read_bag(out, topics=[t])] for t in sent}
    total = sum(len(v) for v in got.values())
    assert info["message_count"] == total and total >= 0.9 * sum(len(v) for v in sent.values())
    for topic, datas in got.items():     # a prefix of what was written, byte for byte
        assert datas == sent[topic][:len(datas)], topic
    assert columns.log_info(out).complete
    # never over an existing output
    assert cli.main(["recover", str(folder)]) == 1
    assert "not empty" in capsys.readouterr().err


def _bad_inputs(tmp: Path) -> dict[str, Path]:
    base = tmp / "good"
    write_log(base, n=50)
    cases: dict[str, Path] = {}

    def clone(name: str) -> Path:
        dst = tmp / name
        shutil.copytree(base, dst)
        cases[name] = dst
        return dst / "bag"

    b = clone("truncated")
    m = b / "bag_0.mcap"
    m.write_bytes(m.read_bytes()[: m.stat().st_size // 2])
    b = clone("corrupted")
    m = b / "bag_0.mcap"
    raw = bytearray(m.read_bytes())
    raw[200:260] = bytes(60)
    m.write_bytes(bytes(raw))
    b = clone("not_ros2")
    from mcap.writer import Writer

    with open(b / "bag_0.mcap", "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("Thing", "jsonschema", b"{}")
        cid = w.register_channel("/thing", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    empty = tmp / "no_log"
    empty.mkdir()
    cases["no_log"] = empty
    b = clone("metadata_disagrees")
    meta = (b / "metadata.yaml").read_text()
    (b / "metadata.yaml").write_text(meta.replace("message_count: 50\n", "message_count: 49\n",
                                                  1))
    return cases


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return _bad_inputs(tmp_path_factory.mktemp("bad"))


BAD_TARGETS = [(case, named) for case in ("truncated", "corrupted", "not_ros2", "no_log",
                                          "metadata_disagrees")
               for named in ("folder", "mcap_file") if (case, named) != ("no_log", "mcap_file")]


@pytest.mark.parametrize(("case", "named"), BAD_TARGETS)
@pytest.mark.parametrize("command", ["info", "report", "play", "resim"])
def test_bad_input_one_line_nonzero_nothing_written(
        bad_inputs: dict[str, Path], case: str, command: str, named: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Also when the bag is named by its MCAP file: the one file metadata.yaml lists is
    that bag, so metadata.yaml is still checked against it."""
    folder = bad_inputs[case]
    target = folder / "bag" / "bag_0.mcap" if named == "mcap_file" else folder
    before = snapshot(folder.parent)
    code = cli.main([command, str(target)])
    err = capsys.readouterr().err
    assert code == 1, err
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"attitude-log {command}: ")
    assert "Traceback" not in err
    assert str((folder if case == "no_log" else folder / "bag").absolute()) in err, err
    assert snapshot(folder.parent) == before


def test_unknown_topic_and_bad_remap(run: tuple[Path, dict],
                                     capsys: pytest.CaptureFixture[str]) -> None:
    folder, _ = run
    assert cli.main(["play", str(folder), "--topics", "/nope"]) == 1
    err = capsys.readouterr().err
    assert "unknown topic '/nope'" in err and len(err.strip().splitlines()) == 1
    assert cli.main(["play", str(folder), "--remap", "attitude=x"]) == 1
    assert "bad remap" in capsys.readouterr().err


def test_recover_rejects_non_ros2_and_empty(bad_inputs: dict[str, Path], tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["recover", str(bad_inputs["not_ros2"]), "--out",
                          str(tmp_path / "o1")]) == 1
    assert "not a ROS 2 MCAP" in capsys.readouterr().err
    assert cli.main(["recover", str(bad_inputs["no_log"])]) == 1
    assert "no log" in capsys.readouterr().err
    assert not (tmp_path / "o1").exists()


def test_every_subcommand_has_help(capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in ("info", "play", "resim", "report", "recover"):
        with pytest.raises(SystemExit) as exc:
            cli.main([cmd, "--help"])
        assert exc.value.code == 0
        assert "usage: attitude-log " + cmd in capsys.readouterr().out


def _sim_log(folder: Path, span_s: float | None) -> BagWriter:
    """4 s of 100 Hz /attitude and /reference on the sim timeline (log time = stamp), the
    references 0.1 s ahead as in lockstep; left open (the caller closes or cuts it)."""
    writer = BagWriter(folder, chunk_span_s=span_s, timeline="sim_time", flush_period_s=1.0)
    for k in range(N):
        for spec, cls, t in ((itf.REFERENCE, AttitudeReference, (k + 10) * 10_000_000),
                             (itf.ATTITUDE, AttitudeMRP, k * 10_000_000)):
            msg = cls()
            _stamp(msg, t)
            writer.write(spec.name, spec.type, serialize_message(msg), t, T0_NS + t, k + 1)
    return writer


def _chunk_spans_s(mcap: Path) -> list[float]:
    from mcap.reader import make_reader

    with open(mcap, "rb") as f:
        return [(c.message_end_time - c.message_start_time) * 1e-9
                for c in make_reader(f).get_summary().chunk_indexes]


def test_chunks_span_at_most_chunk_span_s_of_log_time(tmp_path: Path) -> None:
    """The log-time bound closes chunks that the (wall) flush rule and the 1 MiB size would
    not: 4 s of sim time written at once is one chunk without it."""
    with _sim_log(tmp_path / "bounded", 0.25) as writer:
        pass
    spans = _chunk_spans_s(writer.mcap_path)
    assert max(spans) <= 0.25 + 1e-12
    assert len(spans) >= (N * 0.01 + 0.1) / 0.25   # none longer, so at least this many
    assert writer.span_closes == len(spans) - 1 and writer.flush_count == 0
    with _sim_log(tmp_path / "unbounded", 0) as writer:
        pass
    assert len(_chunk_spans_s(writer.mcap_path)) == 1
    for bad, key in (({"chunk_span_s": -1.0}, "chunk_span_s"),
                     ({"timeline": "wall"}, "timeline")):
        with pytest.raises(BagError, match=key):
            BagWriter(tmp_path / f"bad_{key}", **bad)


def test_a_cut_off_log_keeps_its_timeline_through_info_and_recover(tmp_path: Path) -> None:
    """The timeline record precedes the first chunk: info of the cut file and the recovered
    log say sim_time; a log that says nothing is on reception time (older logs)."""
    from attitude_log.schema import TIMELINE_KEY

    bag = tmp_path / "bag"
    writer = _sim_log(bag, 0.25)
    writer.flush()
    writer._stream.close()      # what a SIGKILL leaves
    data = writer.mcap_path.read_bytes()
    writer.mcap_path.write_bytes(data[:len(data) // 2])
    cut = columns.log_info(bag)
    assert cut.cut_off and cut.timeline == "sim_time" and cut.sim_timeline
    assert cli.main(["recover", str(bag)]) == 0
    out = tmp_path / "bag_recovered"
    assert read_metadata(out)["custom_data"][TIMELINE_KEY] == "sim_time"
    recovered = columns.log_info(out)
    assert recovered.timeline == "sim_time" and recovered.as_dict()["log_time"] == "sim_time"
    assert max(_chunk_spans_s(out / "bag_recovered_0.mcap")) <= 0.25 + 1e-12
    # about the half that survived, less the one chunk (<= 0.25 s: 50 messages) the cut split
    assert recovered.complete and 0.4 * 2 * N < recovered.message_count < 2 * N


def test_a_log_without_a_timeline_record_is_on_reception_time(
        run: tuple[Path, dict]) -> None:
    folder, _sent = run
    assert columns.log_info(folder).timeline == "reception"


def test_info_finds_the_last_clock_when_chunks_end_together(tmp_path: Path) -> None:
    """Two chunks that both end at the 6.1 s of a reference sent ahead, the first holding
    /clock up to 5.9 s, the second its 6.0 s: the sim span ends at 6.0 s (info took the
    chunk with the latest end, the first of the tie, and said 5.9 s: a fresh-clone pass)."""
    writer = BagWriter(tmp_path / "bag", timeline="sim_time", flush_period_s=1.0)

    def put(spec: itf.TopicSpec, t_ns: int) -> None:
        if spec is itf.CLOCK:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
        else:
            msg = AttitudeReference()
            _stamp(msg, t_ns)
        writer.write(spec.name, spec.type, serialize_message(msg), t_ns, T0_NS + t_ns)

    put(itf.CLOCK, 100_000_000)        # chunk 1: /clock 0.1 .. 5.9 s, a reference at 6.1 s
    put(itf.CLOCK, 5_900_000_000)
    put(itf.REFERENCE, 6_100_000_000)
    writer.flush()
    put(itf.REFERENCE, 6_100_000_000)  # chunk 2: the same end, the last /clock (6.0 s)
    put(itf.CLOCK, 6_000_000_000)
    writer.close()
    summary = columns.log_info(tmp_path / "bag")
    assert (summary.sim_start_ns, summary.sim_end_ns) == (100_000_000, 6_000_000_000)
    assert summary.topics[itf.CLOCK.name].last_log_ns == 6_000_000_000
    assert summary.topics[itf.CLOCK.name].first_log_ns == 100_000_000
