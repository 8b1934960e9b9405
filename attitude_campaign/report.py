"""A campaign's report: envelopes, histograms, the main driver, summary.json, worst trials.

Reads the folder's ``manifest.jsonl`` (``manifest.read``) and writes into ``report/``:

* ``envelopes.png``: |e|(t) 5 / 50 / 95 % over the trials, per controller (log axis), from
  each trial's |e| at 1 Hz (a diverged trial counts up to where it was stopped);
* ``hist_settling.png``: time until |e| stays below 0.01 (trials that never settle are
  counted in the legend), ``hist_final_error.png``: |e| at the end (log bins);
* ``driver.png``: per controller, the final error against the dispersed value that drives it
  most (largest |Spearman rank correlation| over every dispersed component);
* ``summary.json``: per controller the counts by status, percentiles (0, 5, 50, 95, 100)
  and mean of every numeric metric, the driver, and the worst trials;
* ``worst.md``: the worst trials, each with the command that reruns it with its full log.
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from attitude_campaign import manifest as mf

PERCENTILES = (0, 5, 50, 95, 100)
SETTLE_KEY = "time_e_below_0.01_s"
FINAL_KEY = "e_norm_final"
N_WORST = 10


def _flat_numbers(prefix: str, value: Any, out: dict[str, float]) -> None:
    """The numeric leaves of ``value`` (manifest.flatten's names) into ``out`` as floats."""
    flat: dict[str, Any] = {}
    mf.flatten(prefix, value, flat)
    out.update({k: float(v) for k, v in flat.items() if isinstance(v, bool | int | float)})


def percentiles(values: Iterable[float | None]) -> dict[str, Any]:
    """Percentiles, mean and count of the finite values (None / non-finite: ``missing``)."""
    arr = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    ok = arr[np.isfinite(arr)]
    out: dict[str, Any] = {"n": int(ok.size), "missing": int(arr.size - ok.size)}
    if ok.size:
        out.update({f"p{p}": float(np.percentile(ok, p)) for p in PERCENTILES})
        out["mean"] = float(ok.mean())
    return out


def _ranks(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x, kind="mergesort")
    r = np.empty(len(x))
    r[order] = np.arange(len(x))
    # ties: average rank
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=r)
    return (sums / counts)[inv]


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation of finite pairs; 0 when either side is constant."""
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return 0.0
    rx, ry = _ranks(x[ok]), _ranks(y[ok])
    sx, sy = rx.std(), ry.std()
    if sx == 0.0 or sy == 0.0:
        return 0.0
    return float(np.mean((rx - rx.mean()) * (ry - ry.mean())) / (sx * sy))


def driver(records: list[dict[str, Any]], metric: str = FINAL_KEY) -> dict[str, Any] | None:
    """The dispersed component with the largest |Spearman correlation| with ``metric``."""
    y = np.array([r["metrics"].get(metric) if r["metrics"].get(metric) is not None else np.nan
                  for r in records], dtype=float)
    comps: dict[str, list[float]] = {}
    for j, r in enumerate(records):
        flat: dict[str, float] = {}
        _flat_numbers("", r["dispersions"], flat)
        for k, v in flat.items():
            comps.setdefault(k, [np.nan] * len(records))[j] = v
    best: dict[str, Any] | None = None
    for k, xs in comps.items():
        rho = spearman(np.asarray(xs, dtype=float), y)
        if best is None or abs(rho) > abs(best["spearman"]):
            best = {"dispersion": k, "metric": metric, "spearman": rho}
    return best


def rerun_command(folder: Path, index: int, controller: str) -> str:
    """The command that flies one trial again; with the stack (full MCAP log) when the stack
    can fly that controller."""
    from attitude_campaign.stack_engine import flies

    cmd = ["attitude-campaign", "rerun", str(folder), str(index), "--controller", controller]
    if flies(controller):
        cmd += ["--engine", "stack"]
    return shlex.join(cmd)


def _badness(r: dict[str, Any]) -> tuple[int, float]:
    rank = {"failed": 2, "diverged": 1}.get(r["status"], 0)
    v = r["metrics"].get(FINAL_KEY)
    return rank, float(v) if v is not None else np.inf


def worst(records: list[dict[str, Any]], folder: Path, n: int = N_WORST) -> list[dict[str, Any]]:
    """The ``n`` worst trials (failed, then diverged, then by final error), with commands."""
    out = []
    for r in sorted(records, key=_badness, reverse=True)[:n]:
        out.append({"index": r["index"], "controller": r["controller"],
                    "status": r["status"], FINAL_KEY: r["metrics"].get(FINAL_KEY),
                    "error": r["error"],
                    "rerun": rerun_command(folder, r["index"], r["controller"])})
    return out


def summarize(folder: Path) -> tuple[dict[str, Any], dict[str, list[dict[str, Any]]]]:
    """summary.json's content and the records by controller."""
    by_ctrl: dict[str, list[dict[str, Any]]] = {}
    for r in mf.read(folder):
        by_ctrl.setdefault(r["controller"], []).append(r)
    # every engine judges e by the truth (metrics.truth_error), as a run's report does
    out: dict[str, Any] = {"folder": str(folder), "e_source": "truth", "controllers": {}}
    for c, recs in by_ctrl.items():
        counts = {s: sum(1 for r in recs if r["status"] == s) for s in mf.STATUSES}
        flats = []
        for r in recs:
            flat: dict[str, float] = {}
            _flat_numbers("", r["metrics"], flat)
            flats.append(flat)
        names = sorted({k for f in flats for k in f})
        metric_vals = {k: [f.get(k) for f in flats] for k in names}
        ok = [r for r in recs if r["status"] != "failed"]
        out["controllers"][c] = {
            "trials": len(recs), "counts": counts,
            "metrics": {k: percentiles(v) for k, v in sorted(metric_vals.items())},
            "driver": driver(ok), "worst": worst(recs, folder)}
    return out, by_ctrl


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_envelopes(by_ctrl: Mapping[str, list[dict[str, Any]]], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    for c, recs in by_ctrl.items():
        traces = [r["e_norm_1hz"] for r in recs if r["e_norm_1hz"]]
        if not traces:
            continue
        n = max(len(t) for t in traces)
        m = np.full((len(traces), n), np.nan)
        for i, t in enumerate(traces):
            m[i, :len(t)] = [np.nan if v is None else v for v in t]
        t_s = np.arange(n, dtype=float)
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                p5, p50, p95 = np.nanpercentile(m, [5, 50, 95], axis=0)
        (line,) = ax.semilogy(t_s, p50, label=f"{c} median ({len(traces)} trials)")
        ax.fill_between(t_s, p5, p95, color=line.get_color(), alpha=0.25,
                        label=f"{c} 5-95 %")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|e| [-]")
    ax.set_title("Attitude error |e|(t): 5 / 50 / 95 % of the trials")
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_hist(by_ctrl: Mapping[str, list[dict[str, Any]]], key: str, path: Path, title: str,
              xlabel: str, log: bool) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    vals = {c: np.array([r["metrics"].get(key) for r in recs
                         if r["metrics"].get(key) is not None], dtype=float)
            for c, recs in by_ctrl.items()}
    allv = np.concatenate([v for v in vals.values() if v.size] or [np.zeros(0)])
    allv = allv[np.isfinite(allv) & ((allv > 0) if log else True)]
    if allv.size:
        lo, hi = float(allv.min()), float(allv.max())
        if log:
            bins = np.logspace(np.log10(lo), np.log10(hi * 1.0001) if hi > lo
                               else np.log10(lo) + 1, 40)
            ax.set_xscale("log")
        else:
            bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 40)
        for c, v in vals.items():
            never = len(by_ctrl[c]) - v.size
            ax.hist(v[np.isfinite(v)], bins=bins, alpha=0.5,
                    label=f"{c} ({never} without a value)" if never else c)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("trials")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no trial has a value", transform=ax.transAxes, ha="center")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_driver(by_ctrl: Mapping[str, list[dict[str, Any]]], drivers: Mapping[str, Any],
                path: Path) -> None:
    plt = _plt()
    n = max(len(by_ctrl), 1)
    fig, axes = plt.subplots(n, 1, figsize=(8, 3.2 * n), dpi=110, squeeze=False)
    for ax, (c, recs) in zip(axes[:, 0], by_ctrl.items(), strict=False):
        d = drivers.get(c)
        if not d:
            ax.set_title(f"{c}: no dispersion")
            continue
        xs, ys = [], []
        for r in recs:
            flat: dict[str, float] = {}
            _flat_numbers("", r["dispersions"], flat)
            y = r["metrics"].get(FINAL_KEY)
            if d["dispersion"] in flat and y is not None and y > 0:
                xs.append(flat[d["dispersion"]])
                ys.append(y)
        ax.semilogy(xs, ys, ".", markersize=3)
        ax.set_xlabel(d["dispersion"])
        ax.set_ylabel(f"{FINAL_KEY} [-]")
        ax.set_title(f"{c}: final error against its main driver (Spearman "
                     f"{d['spearman']:+.2f})", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_report(folder: Path | str) -> Path:
    """Write ``folder``/report/ from its manifest; returns the report folder."""
    folder = Path(folder)
    out = folder / "report"
    out.mkdir(exist_ok=True)
    summary, by_ctrl = summarize(folder)
    plot_envelopes(by_ctrl, out / "envelopes.png")
    plot_hist(by_ctrl, SETTLE_KEY, out / "hist_settling.png",
              "Settling time (|e| stays below 0.01)", "time [s]", log=False)
    plot_hist(by_ctrl, FINAL_KEY, out / "hist_final_error.png", "Final attitude error",
              "|e| at the end [-]", log=True)
    plot_driver(by_ctrl, {c: v["driver"] for c, v in summary["controllers"].items()},
                out / "driver.png")
    with open(out / "summary.json", "w", encoding="utf-8") as f:
        json.dump(mf.plain(summary), f, indent=2)
        f.write("\n")
    lines = ["# Worst trials", "", "Each command flies the trial again and checks it against "
             "the manifest; with the stack its full MCAP log goes to the folder's rerun/logs/, "
             "otherwise every sample of the scalar loop to rerun/<index>-<controller>.csv.", ""]
    for c, v in summary["controllers"].items():
        lines += [f"## {c}", "", "| index | status | e_norm_final | rerun |",
                  "| --- | --- | --- | --- |"]
        for w in v["worst"]:
            fe = "-" if w[FINAL_KEY] is None else f"{w[FINAL_KEY]:.3g}"
            lines.append(f"| {w['index']} | {w['status']} | {fe} | `{w['rerun']}` |")
        lines.append("")
    (out / "worst.md").write_text("\n".join(lines), encoding="utf-8")
    return out
