"""Cost of the sim-time timeline and the log-time chunk bound of lockstep bags (issue #14, 3).

The same lockstep run of the paper scenario (every node its own process, recorder on),
recorded two ways, alternating, ``REPEATS`` times each:

- ``before``: the recorder as it was: log time = reception time (``log_time:=reception``),
  chunks closed only by the wall flush (0.25 s) and the 1 MiB size (``chunk_span_s:=0``);
- ``after``: the defaults: log time = sim time (header stamps), chunks span at most 0.25 s
  of log time.

Per run: the MCAP size, the recorder's CPU time (user + sys, psutil, sampled until it exits),
the log-time span of the flight (what Foxglove's timeline shows), chunk count and largest
chunk, and what a plain streaming reader (mcap's ``NonSeekingReader`` in file order, no
salvage) gets of the file cut at 30/60/90 % of its bytes against what the complete chunks
before the cut hold.

Run: ``python -m bench.log_chunk_bench [--duration S]``; writes
bench/results/log_chunk.{md,json}.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

from bench.common import Figure, stack_env, write_result

DURATION_S = 30.0   # sim time of each run [s]
REPEATS = 2
CUTS = (0.3, 0.6, 0.9)
VARIANTS = {"before": {"log_time": "reception", "chunk_span_s": 0.0},
            "after": {"log_time": "auto", "chunk_span_s": 0.25}}


def scenario(folder: Path, recorder: dict[str, Any]) -> Path:
    """The shipped paper scenario with a recorder section."""
    import yaml

    from launch_scripts.scenario import SCENARIO_DIR

    raw = yaml.safe_load((SCENARIO_DIR / "paper.yaml").read_text(encoding="utf-8"))
    raw["recorder"] = dict(recorder)
    path = folder / f"paper_{recorder['log_time']}_{recorder['chunk_span_s']:g}.yaml"
    path.write_text(yaml.safe_dump(raw), encoding="utf-8")
    return path


def run_once(scenario_file: Path, out: Path, duration_s: float) -> dict[str, Any]:
    """One launcher run; the recorder's CPU time [s] (its last sample before it exits)."""
    proc = subprocess.Popen([sys.executable, "-m", "launch_scripts.launcher", "run",
                             str(scenario_file), "--duration-s", str(duration_s), "--out",
                             str(out), "--quiet", "--no-report"], env=stack_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    launcher = psutil.Process(proc.pid)
    cpu = 0.0
    t0 = time.monotonic()
    while proc.poll() is None:
        with contextlib.suppress(psutil.NoSuchProcess):
            for p in launcher.children(recursive=True):
                with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied):
                    if any(c.endswith("recorder_node") for c in p.cmdline()):
                        ct = p.cpu_times()
                        cpu = max(cpu, ct.user + ct.system)
        time.sleep(0.05)
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"launcher failed: {err}")
    return {"recorder_cpu_s": cpu, "wall_s": time.monotonic() - t0}


def chunks_of(mcap: Path) -> list[tuple[int, int, int, int, int]]:
    """(start offset, end offset, messages, first, last log time [ns]) per chunk."""
    from mcap.reader import make_reader

    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    for c in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        n = _chunk_messages(mcap, c.chunk_start_offset, c.chunk_length)
        out.append((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length, n,
                    c.message_start_time, c.message_end_time))
    return out


def _chunk_messages(mcap: Path, start: int, length: int) -> int:
    from mcap.exceptions import EndOfFile
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    with open(mcap, "rb") as f:
        f.seek(start)
        data = f.read(length)
    n = 0
    with contextlib.suppress(EndOfFile):
        for r in StreamReader(io.BytesIO(data), skip_magic=True).records:
            n += isinstance(r, Message)
    return n


def streamed(mcap: Path, fraction: float) -> int:
    """Messages a plain streaming reader gets from the file cut at ``fraction`` of its
    bytes (file order, stopping at the cut)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    data = mcap.read_bytes()
    n = 0
    with contextlib.suppress(McapError, EOFError, ValueError, struct.error):  # the cut
        for _ in NonSeekingReader(io.BytesIO(data[:int(len(data) * fraction)])).iter_messages(
                log_time_order=False):
            n += 1
    return n


def measure(run_dir: Path) -> dict[str, Any]:
    """Size, timeline span and cut-off behaviour of a run's bag."""
    from attitude_log.columns import log_info

    mcap = run_dir / "bag" / "bag_0.mcap"
    info = log_info(run_dir)
    chunks = chunks_of(mcap)
    size = mcap.stat().st_size
    cuts = {}
    for frac in CUTS:
        cut = int(size * frac)
        written = sum(n for s, _e, n, _a, _b in chunks if s < cut)
        cuts[f"{frac:g}"] = {"streamed": streamed(mcap, frac), "written_before_cut": written}
    return {"mcap_bytes": size, "messages": info.message_count, "timeline": info.timeline,
            "timeline_span_s": info.duration_s,
            "sim_span_s": ((info.sim_end_ns or 0) - (info.sim_start_ns or 0)) * 1e-9,
            "chunks": len(chunks), "max_chunk_messages": max(c[2] for c in chunks),
            "max_chunk_span_s": max(c[4] - c[3] for c in chunks) * 1e-9, "cuts": cuts}


def run_bench(duration_s: float = DURATION_S, repeats: int = REPEATS) -> dict[str, Any]:
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="log_chunk_bench_") as tmp:
        folder = Path(tmp)
        files = {k: scenario(folder, v) for k, v in VARIANTS.items()}
        for i in range(repeats):
            for name, file in files.items():
                out = folder / f"{name}{i}"
                row = {"variant": name, "repeat": i, **run_once(file, out, duration_s),
                       **measure(out)}
                print(f"  {name} #{i}: {row['mcap_bytes']:,} B, recorder "
                      f"{row['recorder_cpu_s']:.2f} s CPU, {row['chunks']} chunks",
                      flush=True)
                rows.append(row)
    summary = {}
    for name in VARIANTS:
        mine = [r for r in rows if r["variant"] == name]
        summary[name] = {"mcap_bytes": sum(r["mcap_bytes"] for r in mine) / len(mine),
                         "recorder_cpu_s": sum(r["recorder_cpu_s"] for r in mine) / len(mine)}
    b, a = summary["before"], summary["after"]
    return {"duration_s": duration_s, "repeats": repeats, "variants": VARIANTS, "rows": rows,
            "mean": summary, "size_ratio": a["mcap_bytes"] / b["mcap_bytes"],
            "cpu_ratio": a["recorder_cpu_s"] / b["recorder_cpu_s"]}


def to_markdown(res: dict[str, Any]) -> str:
    lines = [f"Paper scenario, lockstep, {res['duration_s']:g} s of sim time at 100 Hz, "
             f"{res['repeats']} runs per variant, alternating. `before`: log time = reception, "
             "chunks by the wall flush and 1 MiB only; `after`: log time = sim time (header "
             "stamps), chunks span <= 0.25 s of log time. Streaming reader: mcap "
             "`NonSeekingReader`, file order, on the file cut at a share of its bytes; "
             "'written' = messages of the chunks that start before the cut.", "",
             "| variant | MCAP bytes | recorder CPU s | wall s | timeline span s (flight "
             f"{res['duration_s']:g} s) | chunks | largest chunk (msgs, log-time s) | "
             "streamed / written at 30 %, 60 %, 90 % |",
             "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        cuts = ", ".join(f"{c['streamed']:,}/{c['written_before_cut']:,}"
                         for c in r["cuts"].values())
        lines.append(f"| {r['variant']} | {r['mcap_bytes']:,} | {r['recorder_cpu_s']:.2f} | "
                     f"{r['wall_s']:.1f} | {r['timeline_span_s']:.3f} | {r['chunks']} | "
                     f"{r['max_chunk_messages']:,}, {r['max_chunk_span_s']:.3f} | {cuts} |")
    lines += ["", f"Mean: file size x{res['size_ratio']:.3f}, recorder CPU "
              f"x{res['cpu_ratio']:.3f} (after / before)."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=DURATION_S, help="sim time per run [s]")
    ap.add_argument("--repeats", type=int, default=REPEATS, help="runs per variant")
    args = ap.parse_args(argv)
    res = run_bench(args.duration, args.repeats)
    md = to_markdown(res)
    print(md)
    write_result("log_chunk", "Lockstep log timeline and chunks", md, res,
                 figures=[Figure("MCAP size, chunk span on / off", res.get("size_ratio"), "×"),
                          Figure("recorder CPU, chunk span on / off", res.get("cpu_ratio"),
                                 "×")],
                 command="python -m bench.log_chunk_bench")
    return 0


if __name__ == "__main__":
    sys.exit(main())
