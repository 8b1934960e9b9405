"""attitude-campaign: Monte Carlo campaigns of dispersed trials, on Dask.

``run CAMPAIGN`` makes a results folder (campaign.yaml, manifest.jsonl, manifest.csv,
report/), ``resume DIR`` flies what its manifest is missing, ``rerun DIR INDEX`` flies one
trial again in this process (``--engine stack``: as a real run of the nodes, with its full
MCAP log) and checks its metrics against the manifest's, ``report DIR`` (re)writes the report.
Exit codes (docs/cli.md): 0 done, 1 a failure, 2 a bad campaign or argument, 9 a rerun
that differs, 10 a campaign whose trials failed (the manifest says which), 130 interrupted
(the manifest is valid; ``resume`` continues). The results folder is stdout's last line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from attitude_campaign.campaign import CampaignError
from attitude_common.cli import Exit, as_flags, conventions

PROG = "attitude-campaign"


def _security(args: argparse.Namespace) -> Any:
    given = [args.tls_ca, args.tls_cert, args.tls_key]
    if not any(given):
        return None
    if not all(given):
        raise CampaignError("--tls-ca, --tls-cert, --tls-key: give all three (CA, this "
                            "client's certificate and its key)")
    for name, path in (("--tls-ca", args.tls_ca), ("--tls-cert", args.tls_cert),
                       ("--tls-key", args.tls_key)):
        if not Path(path).is_file():
            raise CampaignError(f"{name}: no file {path}")
    from distributed.security import Security

    return Security(tls_ca_file=str(args.tls_ca), tls_client_cert=str(args.tls_cert),
                    tls_client_key=str(args.tls_key), require_encryption=True)


def _cluster_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, help="embedded cluster: worker processes "
                   "(single-threaded; default one per core)")
    p.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:PORT or "
                   "tls://HOST:PORT (then with --tls-ca/--tls-cert/--tls-key; default: an "
                   "embedded cluster on this host)")
    p.add_argument("--tls-ca", type=Path, help="TLS: CA certificate (PEM; default: no TLS)")
    p.add_argument("--tls-cert", type=Path, help="TLS: this client's certificate (PEM; "
                   "default: no TLS)")
    p.add_argument("--tls-key", type=Path, help="TLS: this client's private key (PEM; "
                   "default: no TLS)")
    p.add_argument("--batch-size", type=int, help="trials per task (default, core engine: "
                   "each controller's trials ordered by rate and duration, cut into one "
                   "task of equal samples per worker, at most 1000 trials; 1 with the "
                   "stack and scalar engines)")
    p.add_argument("--dashboard", metavar="HOST:PORT", help="embedded cluster: serve Dask's "
                   "dashboard there (off by default; keep it on 127.0.0.1)")
    p.add_argument("--no-report", action="store_true", help="skip report/")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _finish(summary: Any, args: argparse.Namespace) -> int:
    s = summary
    c = s.counts
    print(f"{PROG}: {s.written} of {s.planned} (trial, controller) written in "
          f"{s.wall_s:.1f} s on {s.workers} workers: ok {c['ok']}, diverged "
          f"{c['diverged']}, failed {c['failed']}"
          + (f"; {s.duplicates} repeated results dropped" if s.duplicates else ""),
          file=sys.stderr)
    if s.interrupted:
        print(f"{PROG}: interrupted; the manifest is complete up to here. Continue with:\n"
              f"  {PROG} resume {s.folder}", file=sys.stderr)
        print(s.folder)
        return Exit.INTERRUPTED
    if not args.no_report:
        from attitude_campaign.report import write_report

        print(f"{PROG}: report {write_report(s.folder)}", file=sys.stderr)
    print(s.folder)
    if c["failed"]:
        print(f"{PROG}: {c['failed']} (trial, controller) failed; their manifest lines say "
              f"why", file=sys.stderr)
        return Exit.TRIALS_FAILED
    return Exit.OK


def _cmd_run(args: argparse.Namespace) -> int:
    from attitude_campaign import campaign
    from attitude_campaign import coordinator as runner

    camp = campaign.load(args.campaign)
    ctrls = [c.strip() for c in args.controllers.split(",")] if args.controllers else None
    camp = camp.with_selection(args.trials, ctrls)
    if args.trials is not None or ctrls is not None:
        campaign.check_first_trials(camp)
    summary = runner.run_campaign(
        camp, args.out, engine=args.engine, workers=args.workers, scheduler=args.scheduler,
        security=_security(args), batch_size=args.batch_size, progress=not args.quiet,
        dashboard=args.dashboard)
    return _finish(summary, args)


def _cmd_resume(args: argparse.Namespace) -> int:
    from attitude_campaign import coordinator as runner

    summary = runner.resume_campaign(
        args.folder, workers=args.workers, scheduler=args.scheduler,
        security=_security(args), batch_size=args.batch_size, progress=not args.quiet,
        dashboard=args.dashboard)
    return _finish(summary, args)


def _cmd_rerun(args: argparse.Namespace) -> int:
    from attitude_campaign import coordinator, worker
    from attitude_campaign import manifest as mf

    camp, info = coordinator.read_resolved(args.folder)
    controller = args.controller or next(iter(camp.controllers))
    if controller not in camp.controllers:
        raise CampaignError(f"--controller: {controller!r} is not among the campaign's "
                            f"({', '.join(camp.controllers)})")
    if not 0 <= args.index < camp.trials:
        raise CampaignError(f"INDEX: {args.index} is outside 0..{camp.trials - 1}")
    engine = args.engine or str(info.get("engine", "core"))
    folder = args.folder
    if engine == "stack":
        from attitude_campaign.stack_engine import check_controllers

        check_controllers({controller: camp.controllers[controller]})
        folder = args.folder / "rerun"
        folder.mkdir(exist_ok=True)
    (rec,) = worker.run_trials(camp, controller, [args.index], engine, str(folder))
    old = next((r for r in mf.read(args.folder)
                if r["index"] == args.index and r["controller"] == controller), None)
    new = json.loads(mf.line_of(rec))
    print(json.dumps({k: new[k] for k in ("index", "controller", "status", "error",
                                          "metrics")}, indent=2))
    if engine == "stack":
        print(f"{PROG}: full log {folder / 'logs' / f'{args.index:06d}-{controller}'}",
              file=sys.stderr)
    else:
        print(f"{PROG}: every sample in {write_series(camp, controller, args.index, args.folder)}",
              file=sys.stderr)
    if old is None:
        print(f"{PROG}: the manifest has no line for trial {args.index} {controller} yet",
              file=sys.stderr)
        return 0
    # the campaign's own engine: the same numbers exactly; another engine: to 1e-9
    tol = 0.0 if engine == str(info.get("engine", "core")) else RERUN_RTOL
    diff = metrics_difference(old["metrics"], new["metrics"])
    same = old["status"] == new["status"] and diff <= tol
    how = "exactly" if diff == 0.0 else f"to {diff:.2g} (relative)"
    print(f"{PROG}: rerun of trial {args.index} {controller} with the {engine} engine "
          + (f"reproduces the manifest's metrics {how}" if same else
             f"DIFFERS FROM the manifest ({old['status']} -> {new['status']}, largest "
             f"relative difference {diff:.3g}, allowed {tol:g})"), file=sys.stderr)
    return Exit.OK if same else Exit.MISMATCH


def write_series(camp: Any, controller: str, index: int, folder: Path) -> Path:
    """The trial's every sample (scalar loop, ``record=True``) as CSV under DIR/rerun/."""
    import numpy as np

    from attitude_campaign import trial

    spec = trial.make_trial(camp.base, camp.parsed, camp.seed, index)
    res = trial.run_scalar(spec, controller, options=_options(camp, controller), record=True)
    out = folder / "rerun" / f"{index:06d}-{controller}.csv"
    out.parent.mkdir(exist_ok=True)
    if res.series is None:
        raise CampaignError(f"trial {index}: {res.error}")
    cols = [("t_s", res.series["t_s"][:, None])]
    names = {"e": 3, "tau_B": 3, "theta_hat": 6, "sigma_BN": 3, "omega_BN_B": 3}
    cols += [(f"{k}[{i}]", res.series[k][:, i:i + 1]) for k, n in names.items()
             for i in range(n)]
    with open(out, "w", encoding="utf-8") as f:
        np.savetxt(f, np.hstack([c for _, c in cols]), delimiter=",", fmt="%.17g",
                   header=",".join(h for h, _ in cols), comments="")
    return out


def _options(camp: Any, controller: str) -> Any:
    from attitude_campaign.campaign import engine_options

    return engine_options(controller, camp.controllers.get(controller))


#: how close another engine's rerun must come to the manifest's metrics (relative)
RERUN_RTOL = 1e-9


def metrics_difference(a: Any, b: Any) -> float:
    """The largest relative difference |x - y| / max(|x|, |y|, 1e-300) between two metric
    trees (inf if their shapes, keys or missing values differ)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return float("inf")
        return max((metrics_difference(a[k], b[k]) for k in a), default=0.0)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return float("inf")
        return max((metrics_difference(x, y) for x, y in zip(a, b, strict=True)), default=0.0)
    if isinstance(a, bool | str) or isinstance(b, bool | str) or a is None or b is None:
        return 0.0 if a == b else float("inf")
    if a == b:
        return 0.0
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def _cmd_report(args: argparse.Namespace) -> int:
    from attitude_campaign import manifest as mf
    from attitude_campaign.report import write_report

    mf.write_csv(args.folder)
    print(write_report(args.folder))
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    import yaml

    from attitude_campaign.campaign import CAMPAIGN_DIR

    for path in sorted(CAMPAIGN_DIR.glob("*.yaml")):
        raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        print(f"{path.stem}  {raw.get('trials', '?')} trials of {raw.get('scenario', '?')}: "
              f"{raw.get('description', '')}")
    print(f"(files in {CAMPAIGN_DIR})", file=sys.stderr)
    return Exit.OK


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser("list", help="list the shipped campaigns",
                   description="The shipped campaigns: name, trials, base scenario, "
                   "description.").set_defaults(func=_cmd_list)
    r = sub.add_parser("run", help="run a campaign into a new results folder")
    r.add_argument("campaign", help="campaign file or shipped campaign name "
                   "(e.g. paper_dispersed)")
    r.add_argument("--out", type=Path, help="results folder (default "
                   "campaigns/<UTC time>-<name>)")
    r.add_argument("--trials", type=int, help="number of trials (default: the file's)")
    r.add_argument("--controllers", metavar="NAME[,NAME...]",
                   help="comma-separated subset of the file's controllers (default: all)")
    r.add_argument("--engine", choices=("core", "stack", "scalar"), default="core",
                   help="core: every trial one compiled call of the kernels (default); "
                   "stack: each trial a real lockstep run of the nodes in its own DDS "
                   "domain, with its log; "
                   "scalar: the scalar reference loop, one trial after the other")
    _cluster_args(r)
    r.set_defaults(func=_cmd_run)
    s = sub.add_parser("resume", help="fly what a campaign folder's manifest is missing")
    s.add_argument("folder", type=Path, metavar="DIR", help="the campaign's results folder")
    _cluster_args(s)
    s.set_defaults(func=_cmd_resume)
    e = sub.add_parser("rerun", help="fly one trial again here and compare with the manifest")
    e.add_argument("folder", type=Path, metavar="DIR", help="the campaign's results folder")
    e.add_argument("index", type=int, metavar="INDEX",
                   help="the trial's index, 0..trials-1 (the manifest's 'index')")
    e.add_argument("--controller", help="default: the campaign's first")
    e.add_argument("--engine", choices=("core", "stack", "scalar"),
                   help="default: the campaign's; stack writes the trial's full MCAP log "
                   "under DIR/rerun/logs/")
    e.set_defaults(func=_cmd_rerun)
    t = sub.add_parser("report", help="(re)write manifest.csv and report/ of a folder")
    t.add_argument("folder", type=Path, metavar="DIR", help="the campaign's results folder")
    t.set_defaults(func=_cmd_report)
    return conventions(p)


#: the library's parameter names in errors -> this command's flags (attitude_common.cli.as_flags)
FLAGS = {"engine": "--engine", "workers": "--workers", "scheduler": "--scheduler",
         "security": "--tls-ca/--tls-cert/--tls-key"}


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from attitude_campaign.worker import RunnerError

    try:
        return int(args.func(args))
    except (CampaignError, ValueError) as exc:   # the file or the command line: usage
        print(f"{PROG}: {as_flags(exc, FLAGS)}", file=sys.stderr)
        return Exit.USAGE
    except RunnerError as exc:   # RunnerUsageError: contradictory cluster options
        print(f"{PROG}: {as_flags(exc, FLAGS)}", file=sys.stderr)
        return int(getattr(exc, "exit_code", Exit.FAILED))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return Exit.INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
