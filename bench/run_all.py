"""Run every benchmark and write bench/results/*.{md,json} (step and codec costs, fidelity,
host floor, HIL, running stack, logs, campaigns, live view (whole runs and paired windows),
multi-host, lockstep log chunks).

Usage (from the repository root): ``python -m bench.run_all`` (what ``make bench`` runs);
every benchmark runs as a module (``bench.common`` holds what they share). ``--quick``
skips the 400 s continuous-time reference.
Takes ~3 minutes on one core; run nothing heavy alongside it (timings).
"""

from __future__ import annotations

import argparse
import sys
import time

from bench import (
    campaign_bench,
    campaign_kernel,
    campaign_step_cost,
    codec_cost,
    fidelity,
    hil_bench,
    host_floor,
    log_bench,
    log_chunk_bench,
    loop_parts,
    multihost_bench,
    stack_bench,
    step_cost,
    view_bench,
    view_paired,
)
from bench.common import machine, write_result


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks; returns 1 if a step-cost target was missed."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="skip the 400 s continuous reference")
    args = ap.parse_args(argv)
    info = machine()

    t0 = time.perf_counter()
    costs = step_cost.run()
    md = step_cost.to_markdown(costs)
    print(md, flush=True)
    write_result("step_cost", "Step costs", md,
                 {"results": costs, "targets_us": step_cost.TARGETS_US}, info)
    print(f"[step costs: {time.perf_counter() - t0:.0f} s]", flush=True)

    t0 = time.perf_counter()
    codecs = codec_cost.run()
    md = codec_cost.to_markdown(codecs)
    print(md, flush=True)
    write_result("codec_cost", "CDR codec costs", md, {"results": codecs}, info)
    print(f"[codec costs: {time.perf_counter() - t0:.0f} s]", flush=True)

    t0 = time.perf_counter()
    fid = fidelity.fidelity_table()
    long = fidelity.long_run_table(with_continuous=not args.quick)
    md = fidelity.to_markdown(fid, long)
    print(md, flush=True)
    write_result("fidelity", "Sampled-data fidelity vs continuous time", md,
           {"fidelity": fid, "long_run": long}, info)
    print(f"[fidelity: {time.perf_counter() - t0:.0f} s]", flush=True)

    t0 = time.perf_counter()
    floor = host_floor.run_bench(count=1000 if args.quick else 3000)
    md = "\n".join(host_floor.to_markdown(floor))
    print(md, flush=True)
    write_result("host_floor", "Host floor: paced two-process round trips, no stack", md,
                 floor, info)
    print(f"[host floor: {time.perf_counter() - t0:.0f} s]", flush=True)

    hil_bench.write_results(write_result, info)

    t0 = time.perf_counter()
    stack_bench.main(["--quick"] if args.quick else [])
    print(f"[running stack: {time.perf_counter() - t0:.0f} s]", flush=True)

    t0 = time.perf_counter()
    log_ok = log_bench.main(["--duration", "600"] if args.quick else []) == 0
    print(f"[log tool: {time.perf_counter() - t0:.0f} s]", flush=True)
    if not log_ok:
        print("attitude-log info/report target missed (bench/results/log_bench.md)",
              file=sys.stderr)

    quick = ["--quick"] if args.quick else []
    for name, bench_main, bench_args in (
            ("campaign core engine", campaign_step_cost.main, quick),
            ("compiled engine vs Basilisk", campaign_kernel.main, quick),
            ("compiled trial loop's parts", loop_parts.main, quick),
            ("campaigns", campaign_bench.main, ["--trials", "100"] if args.quick else []),
            ("live view", view_bench.main, quick),
            ("live view, paired windows", view_paired.main, quick),
            ("multi-host", multihost_bench.main, quick),
            ("lockstep log timeline and chunks", log_chunk_bench.main,
             ["--duration", "10", "--repeats", "1"] if args.quick else [])):
        t0 = time.perf_counter()
        if bench_main(bench_args) != 0:
            print(f"{name}: a target was missed (see bench/results/)", file=sys.stderr)
        print(f"[{name}: {time.perf_counter() - t0:.0f} s]", flush=True)

    missed = [n for n, t in step_cost.TARGETS_US.items() if costs[n]["median_us"] > t]
    if missed:
        print(f"step-cost target missed: {missed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
