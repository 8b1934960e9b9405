"""The campaign's worker side: fly a batch of trials of a campaign, one manifest record each.

A Dask task (``run_task``) names the campaign by its resolved YAML text and a batch by its
trial *indices*: the worker makes its own ``TrialSpec``s from them (``trial.make_trial``), so
trial i is the same wherever it runs, flies them with the campaign's engine (``core``: the
compiled loop, ``batch.run_batch``; ``scalar``: the scalar loop; ``stack``: real lockstep
runs) and sends back packed manifest records (``manifest.pack``). The coordinator side
(plan, schedule, collect) is ``attitude_campaign.coordinator``. Nothing here imports rclpy
or Dask (a worker's name is asked of Dask only inside a Dask worker).
"""

from __future__ import annotations

import functools
import os
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from attitude_campaign import manifest as mf
from attitude_campaign.campaign import Campaign, from_mapping

__all__ = ["ENGINES", "Engine", "RunnerError", "core_engine", "failed_record", "make_engine",
           "record_of", "run_task", "run_trials", "scalar_engine", "worker_name"]

ENGINES = ("core", "stack", "scalar")

#: an engine: a batch of trial specs and a controller name -> one result per spec, in order
Engine = Callable[[Sequence[Any], str], list[Any]]


class RunnerError(RuntimeError):
    """The campaign could not be run (an engine, the cluster, the folder); the message says
    what."""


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
