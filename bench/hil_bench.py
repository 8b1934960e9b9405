"""HIL benchmark: the latency the bridge adds, and the highest loop rate it sustains.

Whole-stack runs through the launcher (every node its own process, real DDS, loopback UDP
to hw_emulator), realtime, on an exclusive ROS domain:

* latency at 100 Hz: the bridge's own "device frame in -> torque frame out" per sample
  (monotonic clock in hil_bridge), against the simulated plant's equivalent from the bag
  of a sim run: attitude publish time (plant) -> torque receive time (a subscriber; DDS
  source timestamp and recorder log time, same host clock). The difference is what the
  bridge adds (frame check + publish from its reader thread, subscription + frame send).
* rate sweep: short runs at increasing rates; "sustained" means no device frame lost
  (gaps 0) and every published sample answered by a torque frame (at most the last 2
  samples of a run unanswered at the stop), with no silence > stale_timeout_s.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from launch_scripts.bag import read_bag
from launch_scripts.launcher import run
from launch_scripts.scenario import load

try:  # python -m bench.<module>, or pytest from the repository root
    from bench.dds_domain import acquire_domain
except ImportError:  # python bench/run_all.py (the bench directory is sys.path[0])
    from dds_domain import acquire_domain  # type: ignore[no-redef]

LATENCY_RATE_HZ = 100.0
LATENCY_DURATION_S = 20.0
SWEEP_RATES_HZ = (100.0, 200.0, 400.0, 600.0, 800.0, 1000.0)
SWEEP_DURATION_S = 6.0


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


def run_bench() -> dict[str, Any]:
    """All measurements; ~2.5 minutes."""
    domain, handle = acquire_domain()
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    results: dict[str, Any] = {}
    try:
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d)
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


def to_markdown(r: dict[str, Any]) -> str:
    s, b, q = r["sim_plant_100hz"], r["bridge_100hz"], r["bridge_100hz_bag_equivalent"]
    lines = [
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


def write_results(write: Any, info: dict[str, Any]) -> None:
    """Run and write bench/results/hil_bench.{md,json} with run_all's writer."""
    t0 = time.perf_counter()
    res = run_bench()
    md = to_markdown(res)
    print(md, flush=True)
    write("hil_bench", "HIL bridge: added latency and sustained loop rate", md, res, info)
    print(f"[hil bench: {time.perf_counter() - t0:.0f} s]", flush=True)


if __name__ == "__main__":
    t0 = time.perf_counter()
    res = run_bench()
    print(to_markdown(res))
    print(f"[{time.perf_counter() - t0:.0f} s]")
