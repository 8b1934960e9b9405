"""DDS domains held per run on this host: two runs never share a ROS_DOMAIN_ID by accident.

Every ``ROS_DOMAIN_ID`` has two lock files (``flock``) in one folder shared by every user
of the stack on this machine (runs, campaigns, tests, benchmarks):

- ``<id>.lock``, the *reservation*: held by whoever hands the domain out (a test fixture,
  a campaign's stack engine, a benchmark, or a run that took the domain itself);
- ``<id>.run.lock``, the *run*: held by the one ``attitude-stack run`` flying on it, with
  its pid and run folder written inside for the error that names it.

A run with no domain given takes the first domain whose two locks are both free and holds
both (``lease_run_domain(None)``). A run given a domain (``--domain-id``, the scenario's
``discovery.domain_id`` or ``ROS_DOMAIN_ID``) takes that domain's run lock, and refuses to
start, naming the domain and the run that holds it, when another run on this host has it;
the reservation may be someone else's (the test or engine that chose the domain for it).
A lock lives as long as its open file: a run that dies frees its domain. A run's nodes
inherit its locks (``DomainLease.fds``): a launcher killed mid-run frees the domain only
once its last node has ended, so that no new run meets them on it.

Locks cover this host only. Processes on other hosts, and anything started by hand on a
domain, are not stopped by them: the plant's answer rule (``attitude_common.answers``) and
the recorder's writer check guard a run against those.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import MutableMapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

__all__ = [
    "AUTO_DOMAIN_IDS",
    "RUN_DISCOVERY_FILE",
    "DomainBusyError",
    "DomainLease",
    "JoinArgumentError",
    "Reservation",
    "RunDiscovery",
    "RunDiscoveryError",
    "add_join_arguments",
    "join_from_args",
    "join_run",
    "lease_run_domain",
    "lock_dir",
    "read_run_discovery",
    "reserve_domain",
    "write_run_discovery",
]

# Fast DDS maps a domain to UDP ports; ids up to 232 are valid. 0 is the users' default:
# a run that chooses its own domain never takes 0 (nor a domain anyone else holds).
AUTO_DOMAIN_IDS = range(1, 230)


#: the file of a run folder that says how to join the run's graph (written at its start)
RUN_DISCOVERY_FILE = "discovery.yaml"
#: the variables it holds, the ROS 2 Jazzy discovery settings
DISCOVERY_VARIABLES = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")


class DomainBusyError(RuntimeError):
    """The domain asked for is flown by another run on this host, or none is free."""


class RunDiscoveryError(ValueError):
    """A run folder whose discovery.yaml is missing or unreadable; the message names it."""


#: the environment variable that moves the lock folder (e.g. to a folder shared by
#: containers on one host, whose /tmp differ); every user of a host must agree on it
LOCK_DIR_VARIABLE = "ATTITUDE_STACK_DOMAIN_LOCKS"


def lock_dir() -> Path:
    """The folder of the lock files: ``$ATTITUDE_STACK_DOMAIN_LOCKS``, else
    ``$TMPDIR/attitude_stack_domains``; created."""
    path = Path(os.environ.get(LOCK_DIR_VARIABLE)
                or Path(tempfile.gettempdir()) / "attitude_stack_domains")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _lock_all(paths: list[Path]) -> list[IO[str]] | None:
    """Every file of ``paths`` locked (in order), or None, holding none, when one is held."""
    handles: list[IO[str]] = []
    for path in paths:
        handle = _try_lock(path)
        if handle is None:
            for h in handles:
                h.close()
            return None
        handles.append(handle)
    return handles


def _legacy(domain_id: int) -> list[Path]:
    """The lock of ``domain_id`` in the folder that versions before this scheme used for
    their tests and benchmarks (``$TMPDIR/attitude_stack_test_domains``), when that folder
    exists: a run of this version and the tests of an older checkout on the same host then
    avoid each other's domains. Not with a lock folder of one's own (LOCK_DIR_VARIABLE)."""
    folder = Path(tempfile.gettempdir()) / "attitude_stack_test_domains"
    if os.environ.get(LOCK_DIR_VARIABLE) or not folder.is_dir():
        return []
    return [folder / f"{domain_id}.lock"]


def _try_lock(path: Path) -> IO[str] | None:
    """The open, exclusively locked file at ``path``, or None when someone holds it."""
    handle = open(path, "a+", encoding="utf-8")  # noqa: SIM115 - held while in use
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    return handle


def _holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8").strip()
    except OSError:
        text = ""
    return f" ({text})" if text else ""


@dataclass
class DomainLease:
    """A domain held for one run: ``domain_id``; ``auto`` when the run chose it. Release
    with ``release()`` or by leaving a ``with`` block (or by the process ending)."""

    domain_id: int
    auto: bool
    _handles: list[IO[str]] = field(default_factory=list, repr=False)

    def describe(self, run_dir: Path | str) -> None:
        """Write who holds the run lock (pid, run folder) into it, for a refused run."""
        if self._handles:
            run_lock = self._handles[-1]
            run_lock.seek(0)
            run_lock.truncate()
            run_lock.write(f"pid {os.getpid()}, run {run_dir}")
            run_lock.flush()

    @property
    def fds(self) -> tuple[int, ...]:
        """The lock files' descriptors: a process that inherits them holds the domain too
        (``flock`` locks live with the open file), so a run's nodes keep it while they run,
        even after their launcher died."""
        return tuple(h.fileno() for h in self._handles)

    def release(self) -> None:
        for h in self._handles:
            h.close()
        self._handles.clear()

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()


def lease_run_domain(domain_id: int | None) -> DomainLease:
    """The domain a run flies on, held until released.

    Parameters
    ----------
    domain_id : int or None
        The domain asked for; None: the first free one of ``AUTO_DOMAIN_IDS``, starting at a
        place that depends on the pid (runs started together spread out).

    Returns
    -------
    DomainLease
        The held domain.

    Raises
    ------
    DomainBusyError
        ``domain_id`` is flown by another run on this host (the message names it and the
        run), or no domain is free.
    """
    folder = lock_dir()
    if domain_id is not None:
        run_lock = _try_lock(folder / f"{domain_id}.run.lock")
        if run_lock is None:
            raise DomainBusyError(
                f"ROS_DOMAIN_ID {domain_id} is in use by another run on this host"
                f"{_holder(folder / f'{domain_id}.run.lock')}; two runs on one domain take "
                f"each other's messages. Give another --domain-id, or none: a run then "
                f"takes a free domain of its own")
        reservation = _try_lock(folder / f"{domain_id}.lock")  # so no run picks it
        held = [h for h in (reservation, run_lock) if h is not None]
        return DomainLease(domain_id, False, held)
    start = os.getpid() % len(AUTO_DOMAIN_IDS)
    for i in range(len(AUTO_DOMAIN_IDS)):
        candidate = AUTO_DOMAIN_IDS[(start + i) % len(AUTO_DOMAIN_IDS)]
        handles = _lock_all([*_legacy(candidate), folder / f"{candidate}.lock",
                             folder / f"{candidate}.run.lock"])
        if handles is not None:  # the run lock last: DomainLease.describe writes into it
            return DomainLease(candidate, True, handles)
    raise DomainBusyError(f"no ROS_DOMAIN_ID in {AUTO_DOMAIN_IDS.start}.."
                          f"{AUTO_DOMAIN_IDS.stop - 1} is free on this host; give one with "
                          f"--domain-id")


class Reservation:
    """The locks of one reserved domain; ``close()`` frees it (so does the process's end)."""

    def __init__(self, handles: list[IO[str]]) -> None:
        self._handles = handles

    def close(self) -> None:
        for h in self._handles:
            h.close()
        self._handles = []


def reserve_domain() -> tuple[int, Reservation]:
    """A domain nobody on this host holds, reserved (not flown): for whoever hands it to
    processes of its own (tests, the campaign's stack engine, benchmarks). The run that
    is then started on it takes the run lock beside this reservation.

    Returns
    -------
    tuple of (int, Reservation)
        The domain and what holds it (close it to free the domain).

    Raises
    ------
    DomainBusyError
        Every domain is taken.
    """
    folder = lock_dir()
    start = os.getpid() % len(AUTO_DOMAIN_IDS)
    for i in range(len(AUTO_DOMAIN_IDS)):
        candidate = AUTO_DOMAIN_IDS[(start + i) % len(AUTO_DOMAIN_IDS)]
        run_lock = _try_lock(folder / f"{candidate}.run.lock")
        if run_lock is None:
            continue  # a run flies on it (with the reservation of whoever handed it out)
        run_lock.close()
        handles = _lock_all([*_legacy(candidate), folder / f"{candidate}.lock"])
        if handles is not None:
            return candidate, Reservation(handles)
    raise DomainBusyError("every ROS_DOMAIN_ID is in use on this host")


def write_run_discovery(run_dir: Path, env: dict[str, str], source: str, run_id: str) -> Path:
    """Write ``run_dir/discovery.yaml``: the run's id, its domain and the environment
    variables (``DISCOVERY_VARIABLES``) that put a process on the run's graph.

    Parameters
    ----------
    run_dir : Path
        The run folder (exists).
    env : dict of str to str
        The discovery variables of the run's processes.
    source : str
        Where each setting came from (for a person reading the file).
    run_id : str
        The run's id (the folder's name).

    Returns
    -------
    Path
        The file written.
    """
    import yaml

    doc = {"run_id": run_id, "domain_id": int(env["ROS_DOMAIN_ID"]),
           "env": {k: env.get(k, "") for k in DISCOVERY_VARIABLES}, "source": source}
    path = Path(run_dir) / RUN_DISCOVERY_FILE
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


@dataclass(frozen=True)
class RunDiscovery:
    """How to join a run's graph: ``run_id``, ``domain_id`` and ``env`` (the discovery
    variables of its processes), as the run folder's discovery.yaml says."""

    run_id: str
    domain_id: int
    env: dict[str, str]
    source: str = ""


def read_run_discovery(run_dir: Path | str) -> RunDiscovery:
    """The discovery settings of a run folder (``write_run_discovery``'s document);
    RunDiscoveryError naming the file when it is missing or unreadable."""
    import yaml

    path = Path(run_dir) / RUN_DISCOVERY_FILE
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise RunDiscoveryError(f"{path}: cannot read the run's discovery settings ({exc}); "
                                f"is {run_dir} a run folder of attitude-stack run?") from None
    env = doc.get("env") if isinstance(doc, dict) else None
    if not isinstance(env, dict) or not str(env.get("ROS_DOMAIN_ID", "")).isdigit():
        raise RunDiscoveryError(f"{path}: no ROS_DOMAIN_ID under env")
    return RunDiscovery(run_id=str(doc.get("run_id", Path(run_dir).name)),
                        domain_id=int(env["ROS_DOMAIN_ID"]),
                        env={str(k): str(v) for k, v in env.items()
                             if k in DISCOVERY_VARIABLES},
                        source=str(doc.get("source", "")))


def join_run(run_dir: Path | str, environ: MutableMapping[str, str] | None = None
             ) -> RunDiscovery:
    """Put ``environ`` (default: this process's environment) on the graph of the run in
    ``run_dir``: its discovery variables set, an empty ROS_STATIC_PEERS removed. Call it
    before rclpy is initialized. Returns the run's discovery settings."""
    run = read_run_discovery(run_dir)
    target = os.environ if environ is None else environ
    for key, value in run.env.items():
        if value:
            target[key] = value
        else:
            target.pop(key, None)
    return run


# -- joining a run's graph from a tool's command line -------------------------------------
DOMAIN_MAX = 232  # Fast DDS's default port mapping fits domain ids 0..232
RANGES = ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT")


class JoinArgumentError(ValueError):
    """A bad --run, --domain-id or --discovery-range; the message names the flag."""


def add_join_arguments(parser: Any, what: str = "the stack", run: bool = True) -> None:
    """``--run DIR``, ``--domain-id N`` and ``--discovery-range R`` on a tool that joins a
    running stack's graph (``attitude-view``, ``attitude-log play``): ``join_from_args``
    applies them. ``run`` False: the tool defines ``--run`` itself (saying more of it)."""
    if run:
        parser.add_argument("--run", type=Path, metavar="DIR",
                            help=f"join {what} of this run folder: its {RUN_DISCOVERY_FILE} "
                                 f"gives the domain and discovery settings (default: the "
                                 f"environment's ROS_DOMAIN_ID, else 0)")
    parser.add_argument("--domain-id", type=int, metavar="N",
                        help=f"ROS_DOMAIN_ID (0-{DOMAIN_MAX}); over --run and the environment "
                             f"(default: --run's, else the environment's, else 0)")
    parser.add_argument("--discovery-range", type=str.upper, choices=RANGES,
                        help="ROS_AUTOMATIC_DISCOVERY_RANGE; over --run and the environment "
                             "(default LOCALHOST)")


def join_from_args(args: Any, environ: MutableMapping[str, str] | None = None
                   ) -> RunDiscovery | None:
    """Put ``environ`` (default: this process's) on the graph ``add_join_arguments``'s
    flags name, before rclpy starts: the run folder's settings, then --domain-id and
    --discovery-range over them. Returns the run's settings (None without --run);
    JoinArgumentError naming the flag for a bad value."""
    target = os.environ if environ is None else environ
    run = None
    if getattr(args, "run", None) is not None:
        try:
            run = join_run(args.run, target)
        except RunDiscoveryError as exc:
            raise JoinArgumentError(f"--run: {exc}") from None
    domain = getattr(args, "domain_id", None)
    if domain is not None:
        if not 0 <= domain <= DOMAIN_MAX:
            raise JoinArgumentError(f"--domain-id: {domain} is not in 0..{DOMAIN_MAX}")
        target["ROS_DOMAIN_ID"] = str(domain)
    if getattr(args, "discovery_range", None) is not None:
        target["ROS_AUTOMATIC_DISCOVERY_RANGE"] = args.discovery_range
    target.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return run
