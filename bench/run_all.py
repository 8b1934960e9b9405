"""Run every benchmark and write bench/results/*.{md,json} (step and codec costs, host floor,
HIL, running stack, logs, campaigns and the compiled loop, live view (whole runs and paired
windows), multi-host, lockstep log chunks), then list what ran: each benchmark, how long it
took, the result files it wrote and whether its targets were met.

Usage (from the repository root): ``python -m bench.run_all`` (what ``make bench`` runs);
every benchmark runs as a module (``bench.common`` holds what they share and writes every
result file, ``write_result``). ``--quick`` runs each in its short form.
Takes ~30 minutes on 2 cores; run nothing heavy alongside it (timings).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bench import (
    campaign_bench,
    campaign_kernel,
    checkpoint_cost,
    codec_cost,
    hil_bench,
    host_floor,
    log_bench,
    log_chunk_bench,
    loop_parts,
    multihost_bench,
    soak,
    stack_bench,
    step_cost,
    view_bench,
    view_paired,
)
from bench.common import RESULTS, Figure, machine, write_result


@dataclass
class Ran:
    """One benchmark of the run: name, wall time [s], whether its targets were met (None:
    it has none), the result files it wrote and its error, if it raised."""

    name: str
    seconds: float = 0.0
    met: bool | None = None
    files: list[str] = field(default_factory=list)
    error: str | None = None


def _step(name: str, fn: Callable[[], bool | None], ran: list[Ran]) -> None:
    """Run one benchmark ``fn`` (True/False: its targets met or not; None: no targets),
    timing it and noting the result files it wrote; a benchmark that raises is noted and
    the others still run."""
    before = {p.name: p.stat().st_mtime_ns for p in RESULTS.glob("*.json")}
    r = Ran(name)
    t0 = time.perf_counter()
    try:
        r.met = fn()
    except Exception as exc:
        r.error = f"{type(exc).__name__}: {exc}"
    r.seconds = time.perf_counter() - t0
    r.files = sorted(p.stem for p in RESULTS.glob("*.json")
                     if before.get(p.name) != p.stat().st_mtime_ns)
    ran.append(r)
    print(f"[{name}: {r.seconds:.0f} s]", flush=True)


def _step_costs(info: dict[str, Any]) -> bool:
    costs = step_cost.run()
    md = step_cost.to_markdown(costs)
    print(md, flush=True)
    write_result("step_cost", "Step costs", md,
                 {"results": costs, "targets_us": step_cost.TARGETS_US}, info,
                 figures=[Figure(n, c["median_us"], "µs median",
                                 f"<= {step_cost.TARGETS_US[n]:g} µs"
                                 if n in step_cost.TARGETS_US else "")
                          for n, c in costs.items()], command="python -m bench.step_cost")
    return all(costs[n]["median_us"] <= t for n, t in step_cost.TARGETS_US.items())


def _codec_costs(info: dict[str, Any]) -> None:
    codecs = codec_cost.run()
    md = codec_cost.to_markdown(codecs)
    print(md, flush=True)
    write_result("codec_cost", "CDR codec costs", md, {"results": codecs}, info,
                 figures=[Figure(n, c["median_us"], "µs median") for n, c in codecs.items()],
                 command="python -m bench.codec_cost")


def _host_floor(info: dict[str, Any], quick: bool) -> None:
    floor = host_floor.run_bench(count=1000 if quick else 3000)
    md = "\n".join(host_floor.to_markdown(floor))
    print(md, flush=True)
    write_result("host_floor", "Host floor: paced two-process round trips, no stack", md,
                 floor, info, figures=[
                     Figure("bare UDP echo p99 outside stalls", floor["udp"]["own_p99_ms"],
                            "ms"),
                     Figure("bare rclpy ping-pong p99 outside stalls",
                            floor["dds"]["own_p99_ms"], "ms")],
                 command="python -m bench.host_floor")


def _main_of(bench_main: Callable[[list[str]], int], args: list[str]) -> Callable[[], bool]:
    return lambda: bench_main(args) == 0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks; returns 1 if a benchmark failed or a step-cost target was missed
    (the other targets' verdicts are listed: some are known not to be met here)."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="each benchmark's short form")
    args = ap.parse_args(argv)
    info = machine()
    quick = ["--quick"] if args.quick else []
    ran: list[Ran] = []
    _step("step costs", lambda: _step_costs(info), ran)
    _step("codec costs", lambda: _codec_costs(info), ran)
    _step("host floor", lambda: _host_floor(info, args.quick), ran)
    _step("hil", lambda: hil_bench.write_results(write_result, info), ran)
    for name, bench_main, bench_args in (
            ("controller checkpoint", checkpoint_cost.main, quick),
            ("running stack", stack_bench.main, quick),
            ("log tool", log_bench.main, ["--duration", "600"] if args.quick else []),
            ("compiled engine vs Basilisk", campaign_kernel.main, quick),
            ("compiled trial loop's parts", loop_parts.main, quick),
            ("campaigns", campaign_bench.main, ["--trials", "100"] if args.quick else []),
            ("live view", view_bench.main, quick),
            ("live view, paired windows", view_paired.main, quick),
            ("multi-host", multihost_bench.main, quick),
            ("soak (10 min; the 2 h figure: python -m bench.soak)", soak.main,
             ["--duration-s", "120", "--every-s", "10", "--settle-s", "30"] if args.quick
             else ["--quick"]),
            ("lockstep log timeline and chunks", log_chunk_bench.main,
             ["--duration", "10", "--repeats", "1"] if args.quick else [])):
        _step(name, _main_of(bench_main, bench_args), ran)
    print("\nmake bench ran:\n\n| benchmark | wall [s] | targets | result files |\n"
          "| --- | ---: | --- | --- |")
    for r in ran:
        verdict = (f"FAILED ({r.error})" if r.error else "—" if r.met is None
                   else "met" if r.met else "NOT met")
        print(f"| {r.name} | {r.seconds:.0f} | {verdict} | "
              f"{', '.join(f'{f}.md' for f in r.files) or '—'} |")
    print(f"\nresults in {RESULTS}")
    return 1 if any(r.error for r in ran) or ran[0].met is False else 0


if __name__ == "__main__":
    sys.exit(main())
