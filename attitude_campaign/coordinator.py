"""The campaign's coordinator: plan the batches, schedule them on Dask (or fly a small
campaign here), collect the results into the manifest. The worker side, what a task runs,
is ``attitude_campaign.worker``.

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
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from attitude_campaign import manifest as mf
from attitude_campaign.campaign import Campaign, CampaignError, from_mapping
from attitude_campaign.worker import ENGINES, RunnerError, failed_record, run_task
from attitude_common.shutdown import stop_signals

POLL_S = 0.05  # how often the coordinator looks for a Ctrl-C while no result is ready [s]
RESOLVED = "campaign.yaml"
#: keys of campaign.yaml that are about the run, not the campaign
RUN_INFO_KEYS = ("engine", "versions", "created_utc")



class RunnerUsageError(RunnerError):
    """The cluster options contradict each other (a command-line error: exit 2)."""

    exit_code = 2   # attitude_common.cli.Exit.USAGE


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
        from tqdm import tqdm

        with cluster_client(workers, scheduler, security, dashboard) as (client, n_workers), \
                tqdm(total=len(todo), unit="trial", disable=not progress, file=sys.stderr,
                     dynamic_ncols=True, smoothing=0.1) as bar:
            queue = plan_batches(todo, engine, batch_size, n_workers)
            task = functools.partial(run_task, text)
            interrupted = _collect(client, queue, max_in_flight or 2 * n_workers + 2, task,
                                   (engine, str(folder.resolve())), camp.seed, writer,
                                   counts, bar)
    return RunSummary(folder, len(keys), writer.n_written, counts, writer.n_duplicates,
                      time.perf_counter() - t0, interrupted, n_workers)


def plan_batches(todo: Sequence[mf.Key], engine: str, batch_size: int | None,
                 n_workers: int) -> deque[tuple[str, list[int]]]:
    """The batches (controller, indices) the keys ``todo`` are flown in: ``batch_size``
    trials each when given (or with an engine other than ``core``: ``default_batch_size``),
    else ``core_batches``."""
    if batch_size or engine != "core":
        size = batch_size or default_batch_size(len(todo), n_workers, engine)
        return deque(batches(todo, size))
    return deque(core_batches(todo, n_workers))


def _collect(client: Any, queue: deque[tuple[str, list[int]]], limit: int,  # noqa: PLR0913  the collect loop's inputs
             task: Callable[..., Any], task_args: tuple[str, str], seed: int,
             writer: mf.ManifestWriter, counts: dict[str, int], bar: Any) -> bool:
    """Submit the batches of ``queue`` (``task(controller, indices, *task_args)``), at most
    ``limit`` in flight, and append each batch's records to the manifest as it completes;
    a batch that raised (e.g. KilledWorker) is recorded as failed. Returns True when
    interrupted (Ctrl-C or SIGTERM: the futures are cancelled)."""
    from distributed import as_completed

    inflight: dict[Any, tuple[str, list[int]]] = {}
    ac = as_completed()

    def submit() -> None:
        while queue and len(inflight) < limit:
            controller, idx = queue.popleft()
            fut = client.submit(task, controller, idx, *task_args, pure=False,
                                key=f"trials-{controller}-{idx[0]}-{len(idx)}-"
                                    f"{os.urandom(4).hex()}")
            inflight[fut] = (controller, idx)
            ac.add(fut)

    # Ctrl-C (SIGINT/SIGTERM) only sets ``stop`` (the stack's shutdown scheme): a
    # KeyboardInterrupt raised inside Dask's client calls could be swallowed there, and the
    # run then went on to the end (seen: exit 0 after a Ctrl-C)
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
                    packed = [mf.pack(failed_record(i, controller, seed, {},
                                                    f"{type(exc).__name__}: {exc}", 0.0, ""))
                              for i in idx]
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
        if not stop.is_set():
            return False
        for fut in list(inflight):
            fut.cancel()
        inflight.clear()
        return True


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
