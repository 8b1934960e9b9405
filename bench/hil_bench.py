"""HIL benchmark: the loop's accuracy against the simulated plant, the device round trip,
the latency the bridge adds, and the highest loop rate it sustains.

Whole-stack runs through the launcher (every node its own process, real DDS, loopback UDP
to hw_emulator), realtime, on an exclusive ROS domain:

* accuracy: ``attitude-stack run hil_udp --mode realtime --duration 60`` against
  ``attitude-stack run paper --mode realtime --duration 60``, ACCURACY_RUNS of each,
  interleaved; |e(60)| (median |e| over the run's last 0.25 s of controller states), the
  median of each kind and their ratio (target: HIL within 20 % of the sim plant). A stall
  probe per CPU (``bench/stall_probe.py``, SCHED_FIFO 99) runs beside every run.
* device round trip at 100 Hz (emulator: attitude frame sent -> its torque frame
  accepted), per sample from the HIL accuracy runs, split by the probes into round trips a
  host stall overlaps and the stack's own (target: p99 <= 2 ms outside host stalls).
* latency at 100 Hz: the bridge's own "device frame in -> torque frame out" per sample
  (monotonic clock in hil_bridge), against the simulated plant's equivalent from the bag
  of a sim run: attitude publish time (plant) -> torque receive time (a subscriber; DDS
  source timestamp and recorder log time, same host clock).
* rate sweep: short runs at increasing rates; "sustained" means no device frame lost
  (gaps 0) and every published sample answered by a torque frame (at most the last 2
  samples of a run unanswered at the stop), with no silence > stale_timeout_s.

Run: ``python -m bench.hil_bench [--quick]``; ``make bench`` writes
bench/results/hil_bench.{md,json}.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from attitude_common.domains import reserve_domain
from attitude_log.reader import read_bag
from bench.common import STALL_THRESHOLD_MS, start_probes, stop_probes
from bench.stall_probe import overlaps
from launch_scripts.launcher import run
from launch_scripts.scenario import load, resolve_path

LATENCY_RATE_HZ = 100.0
LATENCY_DURATION_S = 20.0
SWEEP_RATES_HZ = (100.0, 200.0, 400.0, 600.0, 800.0, 1000.0)
SWEEP_DURATION_S = 6.0
ACCURACY_RUNS = 3
TITLE = "HIL: accuracy against the simulated plant, device round trip, bridge latency, loop rate"
ACCURACY_DURATION_S = 60.0
FIFO_PRIORITY = 80  # the accuracy_fifo rows: controller, plant / bridge, emulator


def _pct(x: np.ndarray) -> dict[str, float]:
    return {"n": int(x.size), "p50_ms": float(np.percentile(x, 50)),
            "p99_ms": float(np.percentile(x, 99)), "max_ms": float(x.max())}


def sim_latency_ms(bag: Path) -> np.ndarray:
    """Per sample: plant's attitude publish -> torque received by a subscriber [ms]."""
    from rclpy.serialization import deserialize_message

    from msg_defs.msg import AttitudeMRP, TorqueCommand

    pub: dict[int, int] = {}
    out = []
    for m in read_bag(bag, topics=["/attitude", "/torque_cmd"]):
        if m.topic == "/attitude":
            pub[deserialize_message(m.data, AttitudeMRP).seq] = m.publish_time_ns
        else:
            seq = deserialize_message(m.data, TorqueCommand).seq
            if seq in pub:
                out.append((m.log_time_ns - pub.pop(seq)) * 1e-6)
    return np.array(out)


def _run(scenario: str, tmp: Path, tag: str, **over: Any) -> Path:
    sc = load(scenario, over)
    out = tmp / tag
    run(sc, out, quiet=True)
    return out


def e_end(bag: Path) -> float:
    """|e| at the end of a run: median |e| over its last 0.25 s of controller states."""
    from rclpy.serialization import deserialize_message

    from msg_defs.msg import ControllerState

    t, e = [], []
    for m in read_bag(bag, topics=["/controller/state"]):
        s = deserialize_message(m.data, ControllerState)
        t.append(s.header.stamp.sec + s.header.stamp.nanosec * 1e-9)
        e.append(float(np.linalg.norm((s.e.x, s.e.y, s.e.z))))
    ta, ea = np.array(t), np.array(e)
    return float(np.median(ea[ta >= ta[-1] - 0.25]))


def _hil_rtt_scenario(tmp: Path, sched_priority: int = 0) -> str:
    """hil_udp as shipped, plus the emulator's per-sample round-trip log; with
    ``sched_priority``, controller, bridge and emulator at that SCHED_FIFO priority."""
    data = yaml.safe_load(resolve_path("hil_udp").read_text(encoding="utf-8"))
    data["hil"].setdefault("emulator", {})["rtt_log"] = "on"
    if sched_priority:
        data["hil"]["sched_priority"] = sched_priority
        data["hil"]["emulator"]["sched_priority"] = sched_priority
        data.setdefault("controller", {})["sched_priority"] = sched_priority
    path = tmp / f"hil_udp_rtt{sched_priority}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return str(path)


def _sim_scenario(tmp: Path, sched_priority: int = 0) -> str:
    """paper as shipped; with ``sched_priority``, controller and plant at SCHED_FIFO."""
    if not sched_priority:
        return "paper"
    data = yaml.safe_load(resolve_path("paper").read_text(encoding="utf-8"))
    for node in ("controller", "plant"):
        data.setdefault(node, {})["sched_priority"] = sched_priority
    path = tmp / f"paper_fifo{sched_priority}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return str(path)


def _stall_summary(stalls: np.ndarray, t0_ns: int, t1_ns: int) -> dict[str, float]:
    """Host stalls within [t0, t1] (wall ns)."""
    if len(stalls) == 0:
        return {"count": 0, "total_ms": 0.0, "max_ms": 0.0}
    inside = (stalls[:, 1] > t0_ns) & (stalls[:, 0] < t1_ns)
    ms = (stalls[inside, 1] - stalls[inside, 0]) * 1e-6
    return {"count": int(inside.sum()), "total_ms": float(ms.sum()),
            "max_ms": float(ms.max()) if ms.size else 0.0,
            "fraction": float(ms.sum() * 1e6 / max(t1_ns - t0_ns, 1))}


def device_rtt(run_dir: Path, stalls: np.ndarray) -> dict[str, Any]:
    """Every answered sample's device round trip [ms], all and outside host stalls."""
    log = json.loads((run_dir / "hw_emulator_rtt.json").read_text())
    a = np.array(log["sent_mono_ns_rtt_ns"], dtype=np.int64).reshape(-1, 2)
    sent = a[:, 0] + int(log["wall_minus_mono_ns"])
    rtt_ms = a[:, 1] * 1e-6
    stalled = overlaps(stalls, sent, sent + a[:, 1])
    own = rtt_ms[~stalled]
    return {"all": _pct(rtt_ms), "outside_stalls": _pct(own) if own.size else {"n": 0},
            "host_stalled": int(stalled.sum()),
            "over_2ms": int((rtt_ms > 2.0).sum()), "over_2ms_own": int((own > 2.0).sum()),
            "over_period": int((rtt_ms > 10.0).sum()),
            "over_period_own": int((own > 10.0).sum()),
            "window_ns": (int(sent[0]), int(sent[-1])) if sent.size else (0, 0)}


def accuracy(tmp: Path, runs: int, duration_s: float, sched_priority: int = 0
             ) -> dict[str, Any]:
    """Interleaved realtime runs of the sim plant and of HIL over UDP, each with stall
    probes beside it; |e(duration)| of each, the device round trip of the HIL runs."""
    hil_scenario = _hil_rtt_scenario(tmp, sched_priority)
    sim_scenario = _sim_scenario(tmp, sched_priority)
    rows: list[dict[str, Any]] = []
    for i in range(runs):
        for kind in ("sim", "hil"):
            probes = start_probes(duration_s + 120.0)
            t0 = time.time_ns()
            tag = f"acc{sched_priority}-{kind}{i}"
            try:
                if kind == "sim":
                    out = _run(sim_scenario, tmp, tag, mode="realtime",
                               duration_s=duration_s)
                else:
                    out = _run(hil_scenario, tmp, tag, duration_s=duration_s)
            finally:
                stalls, fifo = stop_probes(probes)
            row: dict[str, Any] = {"kind": kind, "run": i, "e_end": e_end(out / "bag"),
                                   "probe_sched_fifo": fifo,
                                   "host_stalls": _stall_summary(stalls, t0, time.time_ns())}
            if kind == "hil":
                rtt = device_rtt(out, stalls)
                row["device_rtt"] = rtt
                row["host_stalls"] = _stall_summary(stalls, *rtt.pop("window_ns"))
                b = json.loads((out / "hil_bridge_latency.json").read_text())
                row["bridge"] = {k: b.get(k) for k in ("published", "unanswered", "late",
                                                       "outages", "p50_ms", "p99_ms")}
            print(f"  {kind} run {i}: |e({duration_s:g})| {row['e_end']:.5f}; stalls "
                  f"{row['host_stalls']}" + (f"; rtt {row['device_rtt']['all']}, own "
                                             f"{row['device_rtt']['outside_stalls']}"
                                             if kind == "hil" else ""), flush=True)
            rows.append(row)
    e_sim = float(np.median([r["e_end"] for r in rows if r["kind"] == "sim"]))
    e_hil = float(np.median([r["e_end"] for r in rows if r["kind"] == "hil"]))
    hil_rows = [r for r in rows if r["kind"] == "hil"]
    return {"runs": runs, "duration_s": duration_s, "sched_priority": sched_priority,
            "rows": rows,
            "e_sim_median": e_sim, "e_hil_median": e_hil, "ratio": e_hil / e_sim,
            "within_20_percent": abs(e_hil - e_sim) <= 0.2 * e_sim,
            "hil_at_most_1_2_sim": e_hil <= 1.2 * e_sim,
            "device_rtt_p99_own_ms_median": float(np.median(
                [r["device_rtt"]["outside_stalls"].get("p99_ms", np.nan) for r in hil_rows])),
            "device_rtt_p99_all_ms_median": float(np.median(
                [r["device_rtt"]["all"]["p99_ms"] for r in hil_rows])),
            "stall_threshold_ms": STALL_THRESHOLD_MS}


def run_bench(quick: bool = False) -> dict[str, Any]:
    """All measurements; ~11 minutes (quick: ~2)."""
    domain, handle = reserve_domain()
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    results: dict[str, Any] = {}
    try:
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d)
            results["accuracy"] = accuracy(tmp, 1 if quick else ACCURACY_RUNS,
                                           20.0 if quick else ACCURACY_DURATION_S)
            if os.geteuid() == 0 and not quick:  # SCHED_FIFO needs root here
                results["accuracy_fifo"] = accuracy(tmp, 1, ACCURACY_DURATION_S,
                                                    sched_priority=FIFO_PRIORITY)
            sim = _run("paper", tmp, "sim", mode="realtime", duration_s=LATENCY_DURATION_S,
                       rate_hz=LATENCY_RATE_HZ)
            results["sim_plant_100hz"] = _pct(sim_latency_ms(sim / "bag"))
            hil = _run("hil_udp", tmp, "hil", duration_s=LATENCY_DURATION_S,
                       rate_hz=LATENCY_RATE_HZ)
            b = json.loads((hil / "hil_bridge_latency.json").read_text())
            results["bridge_100hz"] = {k: b[k] for k in ("n", "p50_ms", "p99_ms", "max_ms")}
            results["bridge_100hz_bag_equivalent"] = _pct(sim_latency_ms(hil / "bag"))
            emu = json.loads((hil / "hw_emulator_stats.json").read_text())
            results["device_rtt_100hz"] = emu["rtt_ms"]
            sweep = []
            for rate in SWEEP_RATES_HZ:
                r = _run("hil_udp", tmp, f"sweep{rate:g}", duration_s=SWEEP_DURATION_S,
                         rate_hz=rate, record=False)
                b = json.loads((r / "hil_bridge_latency.json").read_text())
                e = json.loads((r / "hw_emulator_stats.json").read_text())
                ok = b["gaps"] == 0 and b["unanswered"] <= 2 and b["outages"] == 0
                late_frac = b["late"] / max(b["published"], 1)
                sweep.append({"rate_hz": rate, "published": b["published"],
                              "unanswered": b["unanswered"], "late": b["late"],
                              "gaps": b["gaps"], "outages": b["outages"],
                              "p50_ms": b.get("p50_ms"), "p99_ms": b.get("p99_ms"),
                              "late_fraction": late_frac,
                              "emulator_overruns": e["overruns"], "sustained": ok,
                              "within_period": ok and late_frac <= 0.05})
                print(f"  {rate:g} Hz: {sweep[-1]}", flush=True)
                if not ok:
                    break
            results["sweep"] = sweep
            passed = [s["rate_hz"] for s in sweep if s["sustained"]]
            results["max_sustained_rate_hz"] = max(passed) if passed else None
            timely = [s["rate_hz"] for s in sweep if s["within_period"]]
            results["max_rate_answered_within_period_hz"] = max(timely) if timely else None
            results["sweep_duration_s"] = SWEEP_DURATION_S
    finally:
        handle.close()
    return results


def _accuracy_markdown(a: dict[str, Any]) -> list[str]:
    fifo = a.get("sched_priority", 0)
    lines = [
        f"## Accuracy and device round trip (realtime, {a['duration_s']:g} s, "
        f"{a['runs']} run{'s' if a['runs'] > 1 else ''} each, interleaved"
        + (f"; SCHED_FIFO {fifo}: controller and plant / bridge and emulator" if fifo
           else "; shipped scenarios") + ")", "",
        f"`attitude-stack run hil_udp --mode realtime --duration {a['duration_s']:g}` against "
        f"`attitude-stack run paper --mode realtime --duration {a['duration_s']:g}`; |e| at the "
        "end = median |e| over the last 0.25 s. A stall probe per CPU (SCHED_FIFO 99, "
        f"gaps > {a['stall_threshold_ms']:g} ms = host stall: no process here could run) beside "
        "every run; a round trip that a stall overlaps is the host's, the others the stack's "
        "own.", "",
        f"Median |e({a['duration_s']:g})|: sim plant **{a['e_sim_median']:.5f}**, HIL over UDP "
        f"**{a['e_hil_median']:.5f}** (ratio {a['ratio']:.2f}; within ±20 %: "
        f"{'yes' if a['within_20_percent'] else 'no'}; HIL at most 1.2 × sim: "
        f"{'yes' if a.get('hil_at_most_1_2_sim', a['ratio'] <= 1.2) else 'no'}). "
        "Each run's |e| is in the table: a run whose host stalled much (or whose machine "
        "was loaded by other work) shows it. Device round trip p99 outside "
        f"host stalls (median over the HIL runs): **{a['device_rtt_p99_own_ms_median']:.2f} ms**"
        f" (all round trips: {a['device_rtt_p99_all_ms_median']:.2f} ms; target <= 2 ms "
        "outside stalls).", "",
        "| run | |e(end)| | device RTT p50 / p99 / max [ms] | p99 outside stalls [ms] | "
        "> 2 ms (own) | > 1 period (own) | host stalls in the run |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in a["rows"]:
        h = r["host_stalls"]
        stall = (f"{h['count']}, {h['total_ms'] / 1e3:.1f} s "
                 f"({100 * h.get('fraction', 0.0):.1f} %), longest {h['max_ms']:.0f} ms")
        if r["kind"] == "sim":
            lines.append(f"| sim plant {r['run'] + 1} | {r['e_end']:.5f} | | | | | {stall} |")
            continue
        d = r["device_rtt"]
        al, own = d["all"], d["outside_stalls"]
        lines.append(
            f"| HIL udp {r['run'] + 1} | {r['e_end']:.5f} | {al['p50_ms']:.2f} / "
            f"{al['p99_ms']:.2f} / {al['max_ms']:.1f} | {own.get('p99_ms', float('nan')):.2f} "
            f"| {d['over_2ms']} ({d['over_2ms_own']}) | {d['over_period']} "
            f"({d['over_period_own']}) | {stall} |")
    return [*lines, ""]


def to_markdown(r: dict[str, Any]) -> str:
    s, b, q = r["sim_plant_100hz"], r["bridge_100hz"], r["bridge_100hz_bag_equivalent"]
    lines = [
        *_accuracy_markdown(r["accuracy"]),
        *(_accuracy_markdown(r["accuracy_fifo"]) if "accuracy_fifo" in r else []),
        "## Bridge latency and rate sweep", "",
        f"Loop latency at {LATENCY_RATE_HZ:g} Hz, {LATENCY_DURATION_S:g} s realtime runs of "
        "the paper scenario (all nodes in their own processes, loopback UDP to hw_emulator).",
        "",
        "| measurement | samples | p50 [ms] | p99 [ms] | max [ms] |",
        "| --- | ---: | ---: | ---: | ---: |",
        f"| simulated plant: attitude published -> torque received | {s['n']} | "
        f"{s['p50_ms']:.3f} | {s['p99_ms']:.3f} | {s['max_ms']:.3f} |",
        f"| hil_bridge: device frame in -> torque frame out | {b['n']} | {b['p50_ms']:.3f} | "
        f"{b['p99_ms']:.3f} | {b['max_ms']:.3f} |",
        f"| hil run, same measure as the sim row (bag) | {q['n']} | {q['p50_ms']:.3f} | "
        f"{q['p99_ms']:.3f} | {q['max_ms']:.3f} |",
        "",
        f"Added by the bridge (p50): {b['p50_ms'] - s['p50_ms']:+.3f} ms; (p99): "
        f"{b['p99_ms'] - s['p99_ms']:+.3f} ms. Device-side round trip (emulator, attitude "
        f"sent -> torque accepted): p50 {r['device_rtt_100hz'].get('p50', float('nan')):.3f}"
        f" ms, p99 {r['device_rtt_100hz'].get('p99', float('nan')):.3f} ms.",
        "",
        f"Rate sweep ({r['sweep_duration_s']:g} s per rate, recorder off): highest rate "
        f"sustained without missed frames (no device frame lost, every sample answered): "
        f"**{r['max_sustained_rate_hz']} Hz**; highest rate where also >= 95 % of the "
        f"answers leave before the next device sample arrives: "
        f"**{r['max_rate_answered_within_period_hz']} Hz**. (late = answered after the "
        "next sample had arrived; emulator overruns = device ticks > 1 period late.)",
        "",
        "| rate [Hz] | published | unanswered | late | gaps | silences | p50 [ms] | p99 [ms] "
        "| emulator overruns | sustained |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for w in r["sweep"]:
        p50 = f"{w['p50_ms']:.3f}" if w["p50_ms"] is not None else "-"
        p99 = f"{w['p99_ms']:.3f}" if w["p99_ms"] is not None else "-"
        lines.append(f"| {w['rate_hz']:g} | {w['published']} | {w['unanswered']} | "
                     f"{w['late']} | {w['gaps']} | {w['outages']} | {p50} | {p99} | "
                     f"{w['emulator_overruns']} | {'yes' if w['sustained'] else 'no'} |")
    lines += ["", "2 shared cores: other work on the machine shows in p99 and max."]
    return "\n".join(lines)


def rerender(write: Any) -> None:
    """Rewrite bench/results/hil_bench.md from the stored JSON (after a format change)."""
    path = Path(__file__).parent / "results" / "hil_bench.json"
    res = json.loads(path.read_text())
    info = res.pop("machine")
    for key in ("accuracy", "accuracy_fifo"):
        if key in res:
            a = res[key]
            a["hil_at_most_1_2_sim"] = a["e_hil_median"] <= 1.2 * a["e_sim_median"]
    write("hil_bench", TITLE, to_markdown(res), res, info)


def write_results(write: Any, info: dict[str, Any]) -> None:
    """Run and write bench/results/hil_bench.{md,json} with run_all's writer."""
    t0 = time.perf_counter()
    res = run_bench()
    md = to_markdown(res)
    print(md, flush=True)
    write("hil_bench", TITLE, md, res, info)
    print(f"[hil bench: {time.perf_counter() - t0:.0f} s]", flush=True)


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one 20 s accuracy pair")
    quick = parser.parse_args().quick
    if quick:  # a smoke run: printed, results not written
        t0 = time.perf_counter()
        print(to_markdown(run_bench(quick=True)))
        print(f"[{time.perf_counter() - t0:.0f} s]")
    else:
        from bench.common import machine, write_result

        write_results(write_result, machine())
