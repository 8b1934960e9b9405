"""Benchmark of ``attitude-log info`` and ``report`` on a one-hour 100 Hz log (~2 M messages).

The log is synthetic but shaped like a recorded run: the six stack topics at 100 Hz for
3600 s, written with ``BagWriter`` from one serialized message per topic whose stamps (and a
few values) are patched per sample. It lives in a temporary folder (``--log-dir``, default
under /tmp), never in the repository. Each tool runs in its own process
(``python -m attitude_log.cli``) so wall time and peak RSS are its own.
Results: ``bench/results/log_bench.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import Figure, write_result

TARGETS = {"info": {"wall_s": 2.0}, "report": {"wall_s": 60.0, "peak_rss_mib": 1024.0}}


def make_log(folder: Path, duration_s: float = 3600.0, rate_hz: float = 100.0) -> int:
    """Write the synthetic log into ``folder/run`` (config.yaml + bag/); message count."""
    import numpy as np
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from attitude_common import interfaces as itf
    from attitude_log.writer import BagWriter
    from msg_defs.msg import (
        AttitudeMRP,
        AttitudeReference,
        ControllerState,
        PlantTruth,
        TorqueCommand,
    )

    run = folder / "run"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text("plant:\n  J_B: [20, 1.2, 0.9, 1.2, 17, 1.4, 0.9, 1.4, "
                                     "15]\n", encoding="utf-8")
    templates = [(itf.CLOCK, bytearray(serialize_message(Clock())))]
    for spec, cls in ((itf.ATTITUDE, AttitudeMRP), (itf.REFERENCE, AttitudeReference),
                      (itf.TORQUE, TorqueCommand), (itf.CONTROLLER_STATE, ControllerState),
                      (itf.PLANT_TRUTH, PlantTruth)):
        msg = cls()
        msg.header.frame_id = "body"
        templates.append((spec, bytearray(serialize_message(msg))))
    n = int(duration_s * rate_hz)
    period_ns = int(1e9 / rate_hz)
    t0 = 1_700_000_000_000_000_000
    count = 0
    with BagWriter(run / "bag") as writer:
        for k in range(n):
            t = k * period_ns
            sec, nsec = divmod(t, 1_000_000_000)
            e = float(np.exp(-k / (rate_hz * 60.0)))
            for spec, data in templates:
                struct.pack_into("<iI", data, 4, sec, nsec)
                if spec is itf.CONTROLLER_STATE:
                    struct.pack_into("<d", data, 36, e)          # e.x
                writer.write(spec.name, spec.type, bytes(data), t0 + t, t0 + t)
                count += 1
    return count


def run_tool(args: list[str]) -> dict[str, float]:
    """Wall time [s] and peak RSS [MiB] of one ``attitude-log`` process."""
    cmd = [sys.executable, "-m", "attitude_log.cli", *args]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed: {proc.stderr.strip()}")
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"wall_s": wall, "peak_rss_mib": max(rss, before) / 1024.0}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3600.0, help="log length [s]")
    parser.add_argument("--log-dir", type=Path, help="where to put the log (default: a "
                        "temporary folder, removed afterwards)")
    parser.add_argument("--keep", action="store_true", help="keep the generated log")
    args = parser.parse_args(argv)
    folder = args.log_dir or Path(tempfile.mkdtemp(prefix="attitude_log_bench_"))
    try:
        t = time.perf_counter()
        n = make_log(folder, args.duration)
        gen_s = time.perf_counter() - t
        run = folder / "run"
        size = (run / "bag" / "bag_0.mcap").stat().st_size
        # peak RSS of children is a high-water mark over all children: measure report after
        # info so each number is an upper bound of its own process
        info = run_tool(["info", str(run)])
        rep = run_tool(["report", str(run), "--out", str(folder / "report")])
        result = {"messages": n, "duration_s": args.duration, "mcap_mib": size / 2**20,
                  "generate_s": gen_s, "info": info, "report": rep, "targets": TARGETS,
                  "cpu_count": os.cpu_count()}
    finally:
        if not args.keep and args.log_dir is None:
            shutil.rmtree(folder, ignore_errors=True)
    ok = (info["wall_s"] < TARGETS["info"]["wall_s"]
          and rep["wall_s"] < TARGETS["report"]["wall_s"]
          and rep["peak_rss_mib"] < TARGETS["report"]["peak_rss_mib"])
    md = (f"{n} messages, MCAP {size / 2**20:.1f} MiB (zstd), generated in {gen_s:.1f} s; "
          f"{os.cpu_count()} cores.\n\n"
          "| command | wall [s] | peak RSS [MiB] | target |\n|---|---|---|---|\n"
          f"| info | {info['wall_s']:.2f} | {info['peak_rss_mib']:.0f} | < 2 s |\n"
          f"| report (PNGs + summary + .rrd) | {rep['wall_s']:.2f} | "
          f"{rep['peak_rss_mib']:.0f} | < 60 s, < 1024 MiB |\n\n"
          f"Targets met: {'yes' if ok else 'NO'}.\n")
    write_result("log_bench", f"attitude-log on a {args.duration:g} s, 100 Hz log", md, result,
                 figures=[Figure("attitude-log info", info["wall_s"], "s", "< 2 s"),
                          Figure("attitude-log report", rep["wall_s"], "s", "< 60 s"),
                          Figure("report peak RSS", rep["peak_rss_mib"], "MiB", "< 1024 MiB")])
    print(md)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
