"""Run a campaign on Dask: batches of trials as tasks, results streamed to the manifest.

The coordinator (this process) never holds the campaign's trials or results: it submits
batches of trial *indices* (each worker makes its own ``TrialSpec``s from the campaign and
the index, so trial i is the same wherever it runs), keeps at most ``max_in_flight``
batches submitted, and writes each batch's records to ``manifest.jsonl`` as it arrives
(``as_completed``). Its memory is the set of finished keys plus a few batches. Core-engine
batches: ``core_batches`` (each controller's trials in index order, a few equal batches per
worker, at most ``MAX_BATCH`` trials) unless ``batch_size`` is given.

* Embedded cluster (default): a ``LocalCluster`` of single-threaded worker processes, one
  per core (``workers``), listening on 127.0.0.1 only, no dashboard; started and stopped
  here. A core-engine campaign of at most ``IN_PROCESS_STEPS`` trial-steps with neither
  ``workers`` nor ``scheduler`` given is flown in this process instead (the compiled loop
  flies it in about the time a cluster takes to start).
* ``scheduler``: the address of an existing cluster (``tcp://`` or ``tls://`` with a
  ``distributed.Security``). Its workers must have this package installed.
* A worker that dies: Dask reschedules its batches elsewhere; a batch that killed workers
  ``allowed-failures`` times (``KilledWorker``) is recorded as failed. The manifest writes
  each (index, controller) once (``ManifestWriter``).
* Ctrl-C: the futures are cancelled, the cluster is stopped, the manifest holds every
  complete line; ``resume`` runs only what is missing.
* Progress: the core engine's kernel compile (or cache load) time, first; then a tqdm bar
  of trials (rate and ETA) with done / failed / diverged counts.

A trial that raises is recorded as ``failed`` with its error (the batch is re-flown one trial
at a time to find which); the engines stop and mark diverging trials themselves.
"""

from __future__ import annotations

import functools
import math
import os
import socket
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from attitude_campaign import manifest as mf
from attitude_campaign.campaign import Campaign, CampaignError, from_mapping
from attitude_common.shutdown import stop_signals

ENGINES = ("core", "stack", "scalar")
POLL_S = 0.05  # how often the coordinator looks for a Ctrl-C while no result is ready [s]
RESOLVED = "campaign.yaml"
#: keys of campaign.yaml that are about the run, not the campaign
RUN_INFO_KEYS = ("engine", "versions", "created_utc")

#: an engine: a batch of trial specs and a controller name -> one result per spec, in order
Engine = Callable[[Sequence[Any], str], list[Any]]


class RunnerError(RuntimeError):
    """The campaign could not be run (cluster, folder); the message says what."""


class RunnerUsageError(RunnerError):
    """The cluster options contradict each other (a command-line error: exit 2)."""

    exit_code = 2   # attitude_common.cli.Exit.USAGE


# -- worker side ---------------------------------------------------------------------------

@functools.lru_cache(maxsize=8)
def _campaign_from_text(text: str) -> Campaign:
    """The campaign a task names (parsed once per worker process)."""
    return from_mapping(yaml.safe_load(text), source="campaign.yaml", check=False)


def worker_name() -> str:
    """The Dask worker's name, or host:pid outside a worker (a process that never imported
    distributed is no worker: importing it costs 0.2 s, a small campaign's whole run)."""
    if "distributed" not in sys.modules:
        return f"{socket.gethostname()}:{os.getpid()}"
    try:
        from distributed import get_worker

        w = get_worker()
        return str(w.name if w.name is not None else w.address)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def core_engine(options: Mapping[str, Any] | None = None) -> Engine:
    """The compiled core engine (``batch.run_batch``: every controller, a plain law's trials
    on the scalar loop) with the controller's options."""
    from attitude_campaign.batch import run_batch

    def run(specs: Sequence[Any], controller: str) -> list[Any]:
        return list(run_batch(list(specs), controller, options=options))

    return run


def scalar_engine(options: Mapping[str, Any] | None = None) -> Engine:
    """The scalar reference loop (``trial.run_scalar``), one trial after the other."""
    from attitude_campaign import trial

    def run(specs: Sequence[Any], controller: str) -> list[Any]:
        return [trial.run_scalar(s, controller, options=options) for s in specs]

    return run


def make_engine(name: str, options: Mapping[str, Any] | None, folder: Path | None,
                controller: str = "paper") -> Engine:
    """Engine ``name`` (core | scalar | stack) with the campaign file's options of
    ``controller`` (``campaign.engine_options``); the stack engine logs under ``folder``."""
    from attitude_campaign.campaign import engine_options

    options = engine_options(controller, options)
    if name == "core":
        return core_engine(options)
    if name == "scalar":
        return scalar_engine(options)
    if name == "stack":
        from attitude_campaign.stack_engine import stack_engine

        if folder is None:
            raise RunnerError("engine stack: needs the campaign folder for its logs")
        return stack_engine(folder / "logs", options)
    raise RunnerError(f"engine: {name!r} is not one of {', '.join(ENGINES)}")


def record_of(result: Any, spec: Any, seed: int, wall_s: float, worker: str) -> dict[str, Any]:
    """The manifest record of one trial's result."""
    return {"index": int(spec.index), "controller": str(result.controller), "seed": seed,
            "status": result.status, "error": result.error,
            "dispersions": dict(spec.dispersed), "metrics": dict(result.metrics),
            "wall_s": wall_s, "worker": worker, "e_norm_1hz": list(result.e_norm_1hz)}


def failed_record(index: int, controller: str, seed: int, dispersed: Mapping[str, Any],
                  error: str, wall_s: float, worker: str) -> dict[str, Any]:
    return {"index": index, "controller": controller, "seed": seed, "status": "failed",
            "error": error, "dispersions": dict(dispersed), "metrics": {}, "wall_s": wall_s,
            "worker": worker, "e_norm_1hz": []}


def run_trials(camp: Campaign, controller: str, indices: Sequence[int], engine: str = "core",
               folder: str | None = None) -> list[dict[str, Any]]:
    """Fly trials ``indices`` of ``camp`` with ``controller``; one manifest record each.

    The batch goes through the engine at once; if that raises, each trial is flown alone
    so that only the trials that raise are ``failed`` (with their error).
    """
    from attitude_campaign.trial import make_trial

    who = worker_name()
    fn = make_engine(engine, camp.controllers.get(controller) or None,
                     Path(folder) if folder else None, controller)
    specs = []
    records: dict[int, dict[str, Any]] = {}
    for i in indices:
        try:
            specs.append(make_trial(camp.base, camp.parsed, camp.seed, i))
        except Exception as exc:  # a trial that raises is recorded
            records[i] = failed_record(i, controller, camp.seed, {},
                                       f"{type(exc).__name__}: {exc}", 0.0, who)
    t0 = time.perf_counter()
    try:
        results = fn(specs, controller) if specs else []
        if len(results) != len(specs):
            raise RuntimeError(f"engine returned {len(results)} results for {len(specs)}")
        each = (time.perf_counter() - t0) / max(len(specs), 1)
        for spec, res in zip(specs, results, strict=True):
            records[spec.index] = record_of(res, spec, camp.seed, each, who)
    except Exception:  # find the trials that raise, one at a time
        for spec in specs:
            t1 = time.perf_counter()
            try:
                (res,) = fn([spec], controller)
                records[spec.index] = record_of(res, spec, camp.seed,
                                                time.perf_counter() - t1, who)
            except Exception as exc:
                records[spec.index] = failed_record(
                    spec.index, controller, camp.seed, spec.dispersed,
                    f"{type(exc).__name__}: {exc}", time.perf_counter() - t1, who)
    return [records[i] for i in indices]


def run_task(campaign_text: str, controller: str, indices: Sequence[int], engine: str,
             folder: str | None) -> list[mf.Packed]:
    """The Dask task: a batch of indices of the campaign given as its resolved YAML; the
    records come back packed (``manifest.pack``: key, status and the manifest line)."""
    return [mf.pack(r) for r in run_trials(_campaign_from_text(campaign_text), controller,
                                           indices, engine, folder)]


# -- coordinator side ----------------------------------------------------------------------

@dataclass
class RunSummary:
    folder: Path
    planned: int  #: keys this run set out to fly
    written: int  #: manifest lines it wrote
    counts: dict[str, int]  #: by status, of the lines it wrote
    duplicates: int  #: results that came twice and were dropped
    wall_s: float
    interrupted: bool = False
    workers: int = 0


def package_versions() -> dict[str, str]:
    """Versions of what a trial's numbers depend on, for campaign.yaml."""
    from importlib import metadata

    out = {"python": sys.version.split()[0]}
    for dist in ("attitude_stack", "numpy", "scipy", "dask", "distributed", "pyyaml"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def write_resolved(camp: Campaign, folder: Path, engine: str) -> Path:
    """campaign.yaml: the resolved campaign, the engine, the package versions."""
    import datetime as dt

    data = camp.as_dict()
    data.update(engine=engine, versions=package_versions(),
                created_utc=dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
    path = folder / RESOLVED
    with open(path, "w", encoding="utf-8") as f:
        yaml.safe_dump(mf.plain(data), f, sort_keys=False)
    return path


def read_resolved(folder: Path | str) -> tuple[Campaign, dict[str, Any]]:
    """The campaign of a results folder and its run info (engine, versions)."""
    path = Path(folder) / RESOLVED
    if not path.is_file():
        raise CampaignError(f"{folder}: no {RESOLVED} (not a campaign folder)")
    raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    info = {k: raw.pop(k) for k in RUN_INFO_KEYS if k in raw}
    return from_mapping(raw, source=str(path), check=False), info


def campaign_text(camp: Campaign) -> str:
    return yaml.safe_dump(mf.plain(camp.as_dict()), sort_keys=False)


#: most trials in one core-engine task (a task pays its worker's fixed costs once)
MAX_BATCH = 1000
#: core-engine tasks per worker at least (they even out the trials' different costs)
TASKS_PER_WORKER = 4
#: dispersed keys that set a trial's sample grid (a trial's cost is its number of samples)
GRID_KEYS = ("rate_hz", "duration_s")


def default_batch_size(n_trials: int, workers: int, engine: str) -> int:
    """Trials per task: one for the stack engine (a trial is a run of processes) and the
    scalar loop; for the core engine one task per worker and controller,
    ceil(n_trials / workers), at most ``MAX_BATCH`` (a task pays its worker's fixed costs
    once)."""
    if engine in ("stack", "scalar"):
        return 1
    return max(1, min(MAX_BATCH, math.ceil(n_trials / max(workers, 1))))


def grid_of(camp: Campaign, index: int) -> tuple[float, float]:
    """Trial ``index``'s (rate_hz [Hz], duration_s [s]) as dispersed (the base's otherwise),
    drawn on the coordinator without building the trial."""
    from attitude_campaign.trial import draw
    from attitude_common.numeric import number_from_text

    got = draw(camp.parsed, camp.seed, index) if any(
        d.key in GRID_KEYS for d in camp.parsed) else {}
    rate = got.get("rate_hz", camp.base.get("rate_hz", 100.0))
    duration = got.get("duration_s", camp.base.get("duration_s", 120.0))
    return float(number_from_text(rate)), float(number_from_text(duration))


def core_batches(keys: Sequence[mf.Key], workers: int) -> Iterator[tuple[str, list[int]]]:
    """The core engine's default tasks: each controller's keys in their order, cut into
    ``max(TASKS_PER_WORKER × workers, ceil(n / MAX_BATCH))`` consecutive batches of equal
    size (at most ``MAX_BATCH``).

    Nothing is drawn to make them (ordering 100,000 trials by their dispersed rate took the
    coordinator 30-100 s before the first task): the compiled engine flies each trial alone,
    the trials of one grid share the worker's cached reference table in any order, and a
    few batches per worker even out the trials' different costs.
    """
    by_controller: dict[str, list[int]] = {}
    for i, c in keys:
        by_controller.setdefault(c, []).append(i)
    for controller, indices in by_controller.items():
        n = len(indices)
        n_batches = min(n, max(TASKS_PER_WORKER * max(workers, 1), math.ceil(n / MAX_BATCH)))
        for k in range(n_batches):
            part = indices[k * n // n_batches:(k + 1) * n // n_batches]
            if part:
                yield controller, part


def batches(keys: Sequence[mf.Key], size: int) -> Iterator[tuple[str, list[int]]]:
    """Consecutive runs of one controller's indices, ``size`` at most."""
    cur_c = ""
    cur: list[int] = []
    for i, c in keys:
        if c != cur_c or len(cur) >= size:
            if cur:
                yield cur_c, cur
            cur_c, cur = c, []
        cur.append(i)
    if cur:
        yield cur_c, cur


def check_cluster_args(workers: int | None, scheduler: str | None, security: Any) -> None:
    """RunnerError for cluster arguments that cannot work (before any folder is made)."""
    if workers is not None and workers < 1:
        raise RunnerError(f"workers: expected >= 1, got {workers}")
    if scheduler is not None:
        if workers is not None:
            raise RunnerUsageError("workers: only for the embedded cluster, not with "
                                   "--scheduler")
        if not scheduler.startswith(("tcp://", "tls://")):
            raise RunnerUsageError(f"scheduler: expected tcp://HOST:PORT or tls://HOST:PORT, "
                                   f"got {scheduler!r}")
        if scheduler.startswith("tls://") and security is None:
            raise RunnerUsageError("scheduler: a tls:// address needs the TLS files "
                                   "(security: CA, certificate and key)")
        if scheduler.startswith("tcp://") and security is not None:
            raise RunnerUsageError("security: TLS files given, but the scheduler address is "
                                   "tcp://; it must be tls://")


@contextmanager
def cluster_client(workers: int | None, scheduler: str | None,
                   security: Any = None, dashboard: str | None = None
                   ) -> Iterator[tuple[Any, int]]:
    """A Dask client and the number of workers: of ``scheduler``, or of an embedded
    LocalCluster on 127.0.0.1 (``workers`` single-threaded processes, default one per
    core; its dashboard only if asked, at ``dashboard``, e.g. ``127.0.0.1:8787``)."""
    from distributed import Client, LocalCluster

    check_cluster_args(workers, scheduler, security)
    if scheduler is not None:
        try:
            client = Client(scheduler, security=security, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise RunnerError(f"scheduler: cannot reach {scheduler} ({exc})") from None
        with client:
            n = len(client.scheduler_info()["workers"])
            if n == 0:
                client.wait_for_workers(1, timeout=60)
                n = len(client.scheduler_info()["workers"])
            yield client, n
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    # no dashboard unless asked; the scheduler's HTTP routes (health, metrics) always run:
    # on a free loopback port, not Dask's default 8787 that another cluster may hold
    quiet_http = None if dashboard else {"dashboard": False,
                                         "dashboard_address": "127.0.0.1:0"}
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=dashboard, worker_dashboard_address=None,
                      scheduler_kwargs=quiet_http,
                      silence_logs=40) as cluster, Client(cluster) as client:
        yield client, n


def run_keys(camp: Campaign, folder: Path, keys: Sequence[mf.Key], engine: str = "core",  # noqa: PLR0913  the run command's options, keyword arguments with defaults
             workers: int | None = None, scheduler: str | None = None,
             security: Any = None, batch_size: int | None = None, progress: bool = True,
             max_in_flight: int | None = None, dashboard: str | None = None) -> RunSummary:
    """Fly ``keys`` (index, controller) of ``camp`` on Dask, appending to the manifest.

    Returns when every key has a line or on Ctrl-C (``interrupted``; the cluster is
    stopped and the manifest closed before returning).
    """
    text = campaign_text(camp)
    t0 = time.perf_counter()
    if engine == "core":
        _warm_core(camp, progress)
    counts = dict.fromkeys(mf.STATUSES, 0)
    interrupted = False
    with mf.ManifestWriter(folder) as writer:
        todo = [k for k in keys if k not in writer.done]
        if (engine == "core" and workers is None and scheduler is None
                and small_campaign(camp, todo)):
            return _run_in_process(camp, folder, todo, text, writer, counts, progress, t0)
        from distributed import as_completed
        from tqdm import tqdm

        with cluster_client(workers, scheduler, security, dashboard) as (client, n_workers), \
                tqdm(total=len(todo), unit="trial", disable=not progress, file=sys.stderr,
                     dynamic_ncols=True, smoothing=0.1) as bar:
            if batch_size or engine != "core":
                size = batch_size or default_batch_size(len(todo), n_workers, engine)
                queue = deque(batches(todo, size))
            else:
                queue = deque(core_batches(todo, n_workers))
            limit = max_in_flight or 2 * n_workers + 2
            inflight: dict[Any, tuple[str, list[int]]] = {}
            ac = as_completed()

            def submit() -> None:
                while queue and len(inflight) < limit:
                    controller, idx = queue.popleft()
                    fut = client.submit(run_task, text, controller, idx, engine,
                                        str(folder.resolve()), pure=False,
                                        key=f"trials-{controller}-{idx[0]}-{len(idx)}-"
                                            f"{os.urandom(4).hex()}")
                    inflight[fut] = (controller, idx)
                    ac.add(fut)

            # Ctrl-C (SIGINT/SIGTERM) only sets ``stop`` (the stack's shutdown scheme): a
            # KeyboardInterrupt raised inside Dask's client calls could be swallowed there,
            # and the run then went on to the end (seen: exit 0 after a Ctrl-C)
            with stop_signals() as stop:
                submit()
                while not ac.is_empty() and not stop.is_set():
                    if not ac.has_ready():
                        stop.wait(POLL_S)
                        continue
                    for fut in ac.next_batch(block=False):
                        controller, idx = inflight.pop(fut)
                        try:
                            packed = fut.result()
                        except Exception as exc:  # e.g. KilledWorker
                            packed = [mf.pack(failed_record(
                                i, controller, camp.seed, {}, f"{type(exc).__name__}: {exc}",
                                0.0, "")) for i in idx]
                        fut.release()
                        for p in writer.append_packed(packed):
                            counts[p[2]] += 1
                        bar.update(len(packed))
                        del packed
                        bar.set_postfix(done=counts["ok"], diverged=counts["diverged"],
                                        failed=counts["failed"], refresh=False)
                        if stop.is_set():
                            break
                        submit()
                if stop.is_set():
                    interrupted = True
                    for fut in list(inflight):
                        fut.cancel()
                    inflight.clear()
    return RunSummary(folder, len(keys), writer.n_written, counts, writer.n_duplicates,
                      time.perf_counter() - t0, interrupted, n_workers)


def _warm_core(camp: Campaign, progress: bool) -> None:
    """Compile (or load) the core engine's kernel here first, and each hosted law's: a
    kernel that cannot compile stops the campaign before any trial (a hosted law's fails its
    trials, said here), and the workers then load the engine from the disk cache."""
    from attitude_campaign.batch import warm

    info = warm()
    if progress:
        print(f"core engine: kernel {info['source']} in {info['seconds']:.1f} s "
              f"({info['cache']})", file=sys.stderr, flush=True)
        _say_hosted_engines(camp)


def _say_hosted_engines(camp: Campaign) -> None:
    """One progress line per user's law: compiled (and how long it took) or plain (the
    built-in laws' line is the core engine's)."""
    from attitude_campaign.batch import engine_line
    from attitude_campaign.campaign import engine_options
    from attitude_ctrl import registry

    for name, given in camp.controllers.items():
        options = engine_options(name, given)
        if not registry.lookup(name, options).builtin:
            print(engine_line(name, options), file=sys.stderr, flush=True)


#: a core-engine campaign of at most this many trial-steps is flown in the coordinator
#: process when no cluster was asked for (``--workers``/``--scheduler``): about a second of
#: one core, less than a cluster takes to start (bench/results/campaign_kernel.md)
IN_PROCESS_STEPS = 1_500_000
#: above this many trials the estimate itself (a draw per trial) is not worth it
IN_PROCESS_MAX_TRIALS = 500


def small_campaign(camp: Campaign, keys: Sequence[mf.Key]) -> bool:
    """True when ``keys`` of ``camp`` add up to at most ``IN_PROCESS_STEPS`` trial-steps."""
    if len(keys) > IN_PROCESS_MAX_TRIALS:
        return False
    steps = 0
    for i, _c in keys:
        rate, duration = grid_of(camp, i)
        steps += round(rate * duration) + 1
    return steps <= IN_PROCESS_STEPS


def _run_in_process(camp: Campaign, folder: Path, todo: Sequence[mf.Key], text: str,
                    writer: Any, counts: dict[str, int], progress: bool, t0: float
                    ) -> RunSummary:
    """Fly ``todo`` here, batch after batch (a small campaign: no cluster to start)."""
    from tqdm import tqdm

    interrupted = False
    with tqdm(total=len(todo), unit="trial", disable=not progress, file=sys.stderr,
              dynamic_ncols=True, smoothing=0.1) as bar, stop_signals() as stop:
        if progress:
            bar.write("core engine: a small campaign, flown in this process (no cluster)",
                      file=sys.stderr)
        for controller, idx in batches(todo, 8):
            if stop.is_set():
                interrupted = True
                break
            for p in writer.append_packed(run_task(text, controller, idx, "core",
                                                   str(folder.resolve()))):
                counts[p[2]] += 1
            bar.update(len(idx))
            bar.set_postfix(done=counts["ok"], diverged=counts["diverged"],
                            failed=counts["failed"], refresh=False)
    return RunSummary(folder, len(todo), writer.n_written, counts, writer.n_duplicates,
                      time.perf_counter() - t0, interrupted, 1)


def new_folder(camp: Campaign, out: Path | None) -> Path:
    """The results folder: ``out`` (must be empty or new) or campaigns/<UTC time>-<name>."""
    from launch_scripts.processes import output_folder

    out = output_folder(out, "campaigns", camp.name, RunnerError, " (use resume to continue)")
    out.mkdir(parents=True, exist_ok=True)
    return out


def run_campaign(camp: Campaign, out: Path | None = None, engine: str = "core",
                 **kwargs: Any) -> RunSummary:
    """A new campaign folder (campaign.yaml), every trial of every controller, the CSV."""
    if engine not in ENGINES:
        raise RunnerError(f"engine: {engine!r} is not one of {', '.join(ENGINES)}")
    if engine == "stack":
        from attitude_campaign.stack_engine import check_controllers

        check_controllers(camp.controllers)
    check_cluster_args(kwargs.get("workers"), kwargs.get("scheduler"), kwargs.get("security"))
    folder = new_folder(camp, out)
    write_resolved(camp, folder, engine)
    keys = [(i, c) for c in camp.controllers for i in range(camp.trials)]
    summary = run_keys(camp, folder, keys, engine=engine, **kwargs)
    mf.write_csv(folder)
    return summary


def resume_campaign(folder: Path, **kwargs: Any) -> RunSummary:
    """Fly what the manifest of ``folder`` is missing, with the engine it was started with."""
    camp, info = read_resolved(folder)
    keys = mf.missing(folder, camp.trials, camp.controllers)
    summary = run_keys(camp, folder, keys, engine=str(info.get("engine", "core")), **kwargs)
    mf.write_csv(folder)
    return summary
