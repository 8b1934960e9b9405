"""attitude-stack: run the whole stack, every node in its own OS process.

``run(scenario)`` goes through a run's phases, one method of ``_Run`` each: **resolve**
(the live view's ports, the run's DDS domain, the run folder with the resolved
``config.yaml``, per-node parameter files and logs), **start** the recorder, the reference,
the controller and the plant as separate processes, **wait for the graph** until every
publisher and subscriber of the stack is matched, give the **start signal**, **supervise**
(progress, liveness, another stack on the domain) until the plant finishes, **drain** (the
recorder catches up), **stop** the others in order (recorder last, so the log is complete)
and **report** (``RunResult``). Any node that fails makes the run stop the others and fail,
naming that node with the tail of its log. Ctrl-C stops cleanly too. ``main`` is
``attitude-stack`` (console script and ``python -m launch_scripts.launcher``).

The launch layer in pieces (each module's docstring says more):

* ``config``: pure settings (discovery, the expected graph, the live view, the errors);
* ``processes``: the node table, the environment, the run folder, ``spawn`` and ``Stack``;
* ``graph``: rclpy, the launcher's node (``GraphWatch``) and the remote protocol's ends;
* ``remote``: the run's network (``RunNetwork``: its domain, discovery and nodes on other
  hosts) and ``attitude-stack node``;
* ``cli``: the command line; ``inspect_stack``: scenarios/topics/echo/params;
* ``scenario``: the scenario schema.

The names other packages and tools import from here (``LaunchError``, ``ViewOptions``,
``expected_graph``, ``write_run_folder``, ``build_parser``, ``OPTIONAL_VALUES``) are
re-exported from their modules.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

from attitude_common import interfaces as itf
from attitude_common.checkpoint import (
    CheckpointError,
    checkpoint_path,
    read_checkpoint,
    read_record,
)
from attitude_common.cli import NODE_CAUSES, Exit, optional_values
from attitude_common.domains import DomainBusyError
from attitude_common.shutdown import StopEvent, stop_signals
from launch_scripts import remote as rmt
from launch_scripts.cli import OPTIONAL_VALUES, build_parser
from launch_scripts.config import (
    LaunchError,
    ScenarioError,
    ViewOptions,
    expected_graph,
    other_stack,
    own_writers,
    plant_name,
    run_nodes,
)
from launch_scripts.graph import GraphWatch
from launch_scripts.processes import (
    Stack,
    child_env,
    write_run_folder,
)
from launch_scripts.scenario import Scenario, load
from launch_scripts.supervision import Restart, RestartBudget, cause_of
from sim_plant.loop import LoopExecutive
from sim_plant.plant_kernel import X_T_NS

LOOP_STATE = LoopExecutive.STATE

__all__ = ["OPTIONAL_VALUES", "LaunchError", "RunResult", "ViewOptions", "build_parser",
           "expected_graph", "link_counts", "main", "rejection_summary", "restart_summary",
           "run", "write_run_folder"]


@dataclass
class RunResult:
    run_dir: Path
    exit_codes: dict[str, int]
    wall_s: float
    samples: int
    n_rejected: int = 0  #: the controller's rejected attitude samples (last status)
    #: the HIL link's counters (last /hil/link_health report, ``link_counts``); None: sim
    link: dict[str, int] | None = None
    #: exit codes of the live view's processes (never the run's outcome)
    view_codes: dict[str, int] = field(default_factory=dict)
    interrupted: bool = False   #: stopped by a signal (Ctrl-C) before the run was done
    #: the live view, still serving after the run (``run(hold_view=True)``); None: stopped
    held_view: Stack | None = None
    #: the nodes restarted during the run, in order (``supervision``; restarts.json)
    restarts: list[Restart] = field(default_factory=list)


class Progress:
    """Sim time, wall time and |e| on one refreshed line (TTY) or a line every 10 s."""

    def __init__(self, sc: Scenario, stream: TextIO = sys.stderr):
        self.sc = sc
        self.stream = stream
        self.tty = stream.isatty()
        self.t0 = time.monotonic()
        self.next_line = 0.0

    def show(self, state: Any, final: bool = False, link: Any = None) -> None:
        """One progress line from the last ControllerState ``state`` (and, HIL, the last
        LinkHealth ``link``: its rejected frames are shown beside the controller's)."""
        now = time.monotonic() - self.t0
        if not final and not self.tty and now < self.next_line:
            return
        self.next_line = now + 10.0
        if state is None:
            text = f"wall {now:6.1f} s  waiting for the first sample"
        else:
            t = state.header.stamp.sec + state.header.stamp.nanosec * 1e-9
            e = (state.e.x ** 2 + state.e.y ** 2 + state.e.z ** 2) ** 0.5
            shown_t = t if self.sc.mode == "lockstep" else now
            text = (f"sim {shown_t:7.2f} / {self.sc.duration_s:g} s  wall {now:6.1f} s  "
                    f"|e| {e:9.3e}  rejected {state.n_rejected_attitude}")
            if link is not None:
                text += f" + link {link_counts(link)['rejected']}"
        if self.tty:
            self.stream.write("\r" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def link_counts(msg: Any) -> dict[str, int]:
    """The counters of one LinkHealth report and ``rejected``, the frames the bridge dropped
    (bad tag, replayed sequence number, bad CRC, malformed; ``report.LINK_REJECTIONS``)."""
    from attitude_log.report import LINK_COUNTERS, LINK_REJECTIONS

    out = {name: int(getattr(msg, name)) for name in LINK_COUNTERS}
    out["rejected"] = sum(out[name] for name in LINK_REJECTIONS)
    return out


def rejection_summary(n_rejected: int, link: dict[str, int] | None, hil: bool = False) -> str:
    """The final summary's line of rejected inputs: the controller's attitude samples and,
    for a HIL run (``link`` from ``link_counts``), the link's dropped frames by cause."""
    text = f"rejected: controller {n_rejected} attitude samples"
    if link is None and hil:
        text += "; link: no /hil/link_health report received"
    elif link is not None:
        text += (f"; link {link['rejected']} frames (auth {link['auth_failures']}, replay "
                 f"{link['replays']}, crc {link['crc_failures']}, malformed "
                 f"{link['malformed']}; {link['gaps']} sequence gaps)")
    return text


def process_stopped(pid: int) -> bool:
    """Whether process ``pid`` is stopped (``T``: SIGSTOP, SIGTSTP; ``t``: traced)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] in ("T", "t")


def _record(path: Path, record: Any) -> Any:
    """``read_record``, None for a checkpoint not (yet) readable (a node that died before
    its first sample)."""
    try:
        return read_record(path, record)
    except CheckpointError:
        return None


def _checkpoint_seq(run_dir: Path, node: str) -> tuple[int, int] | None:
    """(generation, sample) of ``node``'s newest checkpoint: the sample is the controller's
    last answered seq, the plant's sample about to go out (its loop's k); None: none."""
    try:
        got = read_checkpoint(checkpoint_path(run_dir, node))
    except CheckpointError:
        return None
    if got is None:
        return None
    if node == "controller":
        from attitude_ctrl.node_checkpoint import NodeCheckpoint

        return got.generation, int(NodeCheckpoint(*got.state).seq)
    from sim_plant.node_checkpoint import PlantCheckpoint

    return got.generation, int(dict(zip(LOOP_STATE, PlantCheckpoint(*got.state).loop,
                                        strict=False))["k"])


def restart_summary(restarts: list[Restart]) -> str:
    """The closing line of a run's restarts: per node, how many and why."""
    by_node: dict[str, list[str]] = {}
    for r in restarts:
        by_node.setdefault(r.node, []).append(r.cause)
    return "restarted: " + "; ".join(
        f"{node} {len(causes)} times ({', '.join(sorted(set(causes)))})"
        for node, causes in by_node.items())


def run(sc: Scenario, out: Path | None = None, match_timeout_s: float = 60.0,
        quiet: bool = False, view: ViewOptions | None = None,
        hosts: rmt.RunNetwork | None = None, start_trigger: bool = False,
        hold_view: bool = False) -> RunResult:
    """Run one scenario end to end; raise LaunchError naming a node that failed.

    ``view``: the live view's processes, started first and stopped first; their ports are
    checked before anything starts, and how they end never changes the run's outcome.
    ``hosts``: discovery settings and nodes on other hosts (launch_scripts.remote); None:
    every node here, discovery from the scenario or the environment.
    ``start_trigger``: once the stack is up, hold the start until a message on
    ``/stack/trigger`` (``TRIGGER``; one sent before counts too); the plant's
    ``start_timeout_s`` (60 s by default) bounds the wait.
    ``hold_view``: a run that ended well leaves the live view's processes serving (they
    hold the whole run's history); ``RunResult.held_view.stop_view()`` stops them."""
    view = view or ViewOptions()
    r = _Run(sc, quiet, start_trigger)
    r.resolve(out, view, hosts)
    with stop_signals() as stop:
        r.stop = stop
        try:
            r.start(view)
            r.wait_for_graph(match_timeout_s)
            r.start_signal()
            r.supervise()
            r.drain()
        except LaunchError as exc:
            r.error, r.error_code = str(exc), exc.code
        finally:
            r.shut_down(hold_view)
    return r.report()


class _Run:
    """One run of ``run``, phase by phase; what a phase leaves for the next is kept here.

    Every phase but ``resolve`` and ``report`` runs under the run's signal handling
    (``stop``: Ctrl-C or SIGTERM ends the waiting loops, and the run then stops cleanly);
    a failure is a LaunchError, turned into ``error`` and ``error_code`` until ``report``
    raises it, after every process has stopped."""

    stop: StopEvent   #: the run's signal handling (``run``'s ``stop_signals``)

    def __init__(self, sc: Scenario, quiet: bool, start_trigger: bool) -> None:
        self.sc, self.quiet, self.start_trigger = sc, quiet, start_trigger
        self.graph = expected_graph(sc)
        self.mine = set(run_nodes(sc))   # (and the controller's standbys, as they start)
        self.error: str | None = None
        self.error_code = int(Exit.FAILED)
        self.held = False
        self.codes: dict[str, int] = {}
        self.view_codes: dict[str, int] = {}
        # supervision (docs/supervision.md): the budgets, the restarts so far, a restart
        # waiting for its delay, a restarted node waiting for its new writers on the graph
        self.budgets = {n: RestartBudget(p) for n, p in sc.supervision.items()}
        self.restarts: list[Restart] = []
        self.due: dict[str, tuple[float, Restart]] = {}
        self.adopting: dict[str, tuple[float, Restart | None]] = {}  # None: a standby
        self.writers: list[tuple[str, str, bytes]] = []
        self.writer_topics: list[str] = []
        self.epoch_ns = 0
        # hangs: since when a node's process is stopped; the controller's last answered
        # seq and since when a sample has waited for it; why a node was killed as hung
        self.stopped_since: dict[str, float] = {}
        self.answered: tuple[int, float] | None = None   # (checkpoint generation, since)
        # the controller checkpoint's generation at its last restart: the hang rule counts
        # only from a newer one (the new instance's own, written as it comes up)
        self.hang_armed_after = -1
        self.hung: dict[str, str] = {}
        self.n_standbys = self.n_lost_standbys = 0   # the controller's standbys started, lost

    # -- 1 resolve: the view's ports, the domain, the run folder (nothing runs yet) ---------
    def resolve(self, out: Path | None, view: ViewOptions, hosts: rmt.RunNetwork | None
                ) -> None:
        view.check_ports()
        self.hosts = hosts or rmt.RunNetwork(self.sc)
        try:  # the run's DDS domain first: a run that cannot have it leaves no folder behind
            self.domain = self.hosts.lease_domain()
        except DomainBusyError as exc:
            raise LaunchError(str(exc), Exit.DOMAIN_IN_USE) from None
        try:
            self.run_dir = write_run_folder(self.sc, out)
        except BaseException:
            self.hosts.release_domain()
            raise
        self.hosts.bind(self.run_dir)
        if not self.quiet:
            print(f"attitude-stack: {self.hosts.domain_line()}", file=sys.stderr, flush=True)
        self.stack = Stack(self.sc, self.run_dir, self.hosts.env(child_env()))
        self.stack.held_fds = self.hosts.held_fds()
        self.watch = GraphWatch(link_health=self.sc.plant_kind == "hil",
                                recorder=self.sc.record, trigger=self.start_trigger,
                                env=self.hosts.discovery_env())
        self.progress = Progress(self.sc)
        self.t0 = time.monotonic()

    # -- 2 start: the live view, the announcement of remote nodes, the local nodes -----------
    def start(self, view: ViewOptions) -> None:
        for node, params in view.params(self.sc).items():
            self.stack.start_view(node, params)
        for line in view.urls():   # results: on stdout (docs/cli.md)
            print(line, flush=True)
        self.hosts.attach(self.watch.node)
        for node in self.stack.nodes():
            if not self.hosts.is_remote(node):
                self.stack.start(node)
        if self._wants_standby():
            self._start_standby()

    # -- 3 wait for the graph: every publisher and subscriber of the stack matched ----------
    def wait_for_graph(self, match_timeout_s: float) -> None:
        timeout_s = self.hosts.match_timeout(match_timeout_s)
        deadline = time.monotonic() + timeout_s
        while (missing := self.watch.missing(self.graph)) and not self.stop.is_set():
            names = self.watch.node_names()
            self._refuse_other_stack(names)
            self.hosts.observe(names)
            self.stack.check_alive("during start-up")
            if time.monotonic() > deadline:
                raise LaunchError(self.hosts.timeout_message(names, timeout_s, missing)
                                  or f"the stack did not come up within {timeout_s:g} s; "
                                  f"still missing: {', '.join(missing)}")
            self.watch.spin(0.1)
        self.watch.spin(0.5)  # discovery seen in the graph; let endpoint matching settle
        self._refuse_other_stack(self.watch.node_names())

    # -- 4 the start signal: the run's own writers named, the trigger, /stack/start --------
    def start_signal(self) -> None:
        watch, sc = self.watch, self.sc
        # the run's own writers, as the graph shows them now that every node is matched
        topics = sorted({t.name for t in itf.RECORDED_TOPICS} | set(self.graph)
                        | {itf.EVENTS.name})
        self.writer_topics = topics
        self.writers = own_writers(watch.publishers(topics), frozenset(self.mine))
        watch.adopt(self.run_dir.name, self.writers)
        if self.start_trigger and not watch.triggered:
            print(f"attitude-stack: the stack is up; waiting for {itf.TRIGGER.name} "
                  "(--start-trigger)", file=sys.stderr, flush=True)
        while self.start_trigger and not watch.triggered and not self.stop.is_set():
            self.stack.check_alive(f"while waiting for {itf.TRIGGER.name}")
            watch.spin(0.05)
        self.hosts.observe(watch.node_names())
        epoch_ns = 0 if sc.mode == "lockstep" else watch.node.get_clock().now().nanoseconds
        self.epoch_ns = epoch_ns   # t = 0 of the run (a restart's time is told from it)
        watch.send_start(epoch_ns)
        self.hosts.started()
        self.progress.t0 = time.monotonic()
        if not self.quiet:
            print(f"attitude-stack: {sc.name} ({sc.mode}, {sc.rate_hz:g} Hz, "
                  f"{sc.duration_s:g} s) -> {self.run_dir}", file=sys.stderr)

    # -- 5 supervise: until the plant ends (or a node fails, or another stack shows) --------
    def supervise(self) -> None:
        plant = plant_name(self.sc)
        while not self.stop.is_set():
            self._supervise_nodes()   # a failed node restarted (the plant too), or LaunchError
            if self.stack.procs[plant].poll() is not None and plant not in self.due:
                break                 # the plant (the newest one) is done
            self.watch.spin(0.1)
            names = self.watch.node_names()   # once per turn, for both checks
            self.hosts.observe(names)
            # a copy of one of the run's nodes can answer its samples as well: stop
            self._refuse_other_stack(names, "appeared during the run: ")
            if not self.quiet:
                self.progress.show(self.watch.last_state, link=self.watch.last_link)

    # -- 6 drain: the last answers reach the recorder's disk; the plant's own outcome ------
    def drain(self) -> None:
        sc, watch = self.sc, self.watch
        plant = self.stack.procs[plant_name(sc)]
        if sc.record:
            final = (round(sc.duration_s * 1e9) - round(1e9 / sc.rate_hz)
                     if sc.mode == "lockstep" and plant.returncode == 0 else None)
            if not watch.wait_recorder_caught_up(final) and not self.quiet:
                print("attitude-stack: the recorder did not catch up within 15 s; "
                      "stopping anyway (see its log)", file=sys.stderr)
        if not self.quiet:
            self.progress.show(watch.last_state, final=True, link=watch.last_link)
        if plant.returncode not in (None, 0):
            raise self.stack.exit_error(plant_name(sc))

    # -- 7 stop: the remote nodes told, the view (unless held), the nodes in order ---------
    def shut_down(self, hold_view: bool) -> None:
        self.hosts.ended(self.error)
        # the live view outlives the nodes only to be held (hold_view), never on a failure
        # or a stop
        self.held = (hold_view and self.error is None and not self.stop.is_set()
                     and self.stack.view_running())
        if not self.held:
            self.view_codes = self.stack.stop_view()
        self.codes = self.stack.stop()
        self.hosts.finish(self.watch.spin, list(self.stack.procs))
        self.watch.close()

    # -- 8 report: a node that failed at shutdown, else the result ---------------------------
    def report(self) -> RunResult:
        bad_codes = {n: c for n, c in self.codes.items() if c not in (0, None)}
        if self.error is None and bad_codes:
            exc = self.stack.exit_error(next(iter(bad_codes)), "at shutdown")
            self.error, self.error_code = str(exc), exc.code
        if self.error is not None:
            if self.held:
                self.stack.stop_view()
            raise LaunchError(self.error, self.error_code)
        if self.stop.is_set():
            print(f"attitude-stack: interrupted; stopped cleanly, log in {self.run_dir}",
                  file=sys.stderr)
        # as of the last status (status_period_s of stamp time apart)
        last = self.watch.last_state
        samples = int(last.n_steps) if last is not None else 0
        n_rejected = int(last.n_rejected_attitude) if last is not None else 0
        link = link_counts(self.watch.last_link) if self.watch.last_link is not None else None
        return RunResult(self.run_dir, self.codes, time.monotonic() - self.t0, samples,
                         n_rejected, link, self.view_codes, interrupted=self.stop.is_set(),
                         held_view=self.stack if self.held else None,
                         restarts=list(self.restarts))

    # -- supervision: restarts (docs/supervision.md) ----------------------------------------
    def _wants_standby(self) -> bool:
        """A realtime run whose local controller restarts with a standby."""
        policy = self.sc.supervision.get("controller")
        return (self.sc.mode == "realtime" and policy is not None and policy.restart
                and policy.standby and not self.hosts.is_remote("controller"))

    def _start_standby(self) -> None:
        """A warm standby for the controller process now running (ROS node
        ``controller_standby_<n>``); its writers are adopted once the graph shows them."""
        self.n_standbys += 1
        name = f"controller_standby_{self.n_standbys}"
        self.mine.add(name)
        self.stack.start_standby(name, self.stack.procs["controller"].pid)
        if self.writers:   # after the start signal: adopted as a restarted node is
            self.adopting[name] = (time.monotonic(), None)

    def _take_over(self, rc: int, now: float) -> bool:
        """The controller ended and a standby is alive: the standby takes over (it watches
        the process and is already answering), is promoted, and a new standby starts.
        False when there is no live standby."""
        alive = [n for n, p in self.stack.standbys.items() if p.poll() is None]
        if not alive:
            return False
        name = alive[0]
        rec = self._restart_record("controller", rc, now)
        rec.extra["taken_over_by"] = name
        rec.back_after_s = 0.0
        # the sample it went on from: its own record (the checkpoint moves on at its first
        # answer); it writes it within milliseconds of the end it watches
        record = checkpoint_path(self.run_dir, "controller").with_name(f"{name}.takeover.json")
        deadline = time.monotonic() + 2.0
        while not record.exists() and time.monotonic() < deadline:
            self.watch.spin(0.01)
        try:
            took = json.loads(record.read_text(encoding="utf-8"))
            rec.restored_seq = took["restored_seq"]
            rec.restored_stamp_ns = took["restored_stamp_ns"]
            rec.restored_t_s = (None if rec.restored_stamp_ns is None
                                else rec.restored_stamp_ns * 1e-9)
        except (OSError, ValueError, KeyError):
            rec.restored_seq = rec.restored_t_s = rec.restored_stamp_ns = None
        self._note_restart(rec)
        self.stack.promote(name)
        self._start_standby()
        return True

    def _note_restart(self, rec: Restart) -> str:
        """One more restart in the record: the launcher's line (returned), restarts.json
        and the event on /stack/events."""
        if rec.node == "controller" and (now := _checkpoint_seq(self.run_dir, rec.node)):
            self.hang_armed_after = now[0]
        n = sum(1 for r in self.restarts if r.node == rec.node) + 1
        self.restarts.append(rec)
        line = rec.line(n, self.sc.supervision[rec.node])
        print(f"attitude-stack: {line}", file=sys.stderr, flush=True)
        self._write_restarts()
        self.watch.send_event({"event": "restarted", "n": n, **asdict(rec)})
        return line

    def _supervise_standbys(self) -> None:
        """A standby that ended (before any takeover) is replaced, three times at most."""
        for name, proc in list(self.stack.standbys.items()):
            if proc.poll() is None:
                continue
            del self.stack.standbys[name]
            self.n_lost_standbys += 1
            print(f"attitude-stack: the controller's standby {name} ended "
                  f"({cause_of(proc.returncode)})" + ("; starting another" if
                                                    self.n_lost_standbys <= 3 else
                                                    "; no more standbys: a failure restarts"),
                  file=sys.stderr, flush=True)
            if self.n_lost_standbys <= 3:
                self._start_standby()

    def _supervise_nodes(self) -> None:
        """The liveness check of a running stack: a node that ended is restarted when its
        policy says so and its budget allows (after ``delay_s``), else the run fails naming
        it (RESTARTS_SPENT once the budget is spent). A restarted node's new writers are
        adopted as the run's once the graph shows them all."""
        plant = plant_name(self.sc)
        now = time.monotonic()
        for node, proc in self.stack.procs.items():
            rc = proc.poll()
            if rc is None or (node == plant and rc == 0) or node in self.due:
                continue
            policy = self.sc.supervision.get(node)
            if policy is None or not policy.restart or rc in NODE_CAUSES:
                # a cause a restart cannot mend (a bad parameter, a timeout on another
                # node, a link that cannot open): the run fails as before
                raise self.stack.exit_error(node, "while running")
            if not self.budgets[node].allow(now - self.t0):
                raise LaunchError(
                    f"{node} failed again ({cause_of(rc)}), and its restart budget is spent: "
                    f"supervision.{node}.max_restarts = {policy.max_restarts} within "
                    f"{policy.within_s:g} s; last lines of its log:\n{self.stack.tail(node)}",
                    Exit.RESTARTS_SPENT)
            if node == "controller" and self._take_over(rc, now):
                break   # procs changed: the next turn looks again
            self.due[node] = (now + policy.delay_s, self._restart_record(node, rc, now))
        for node, (at, rec) in list(self.due.items()):
            if now >= at:
                del self.due[node]
                self.stack.restart(node, self._note_restart(rec))
                self.adopting[node] = (time.monotonic(), rec)
        if self.adopting:
            self._adopt_restarted()
        if self.stack.standbys:
            self._supervise_standbys()
        self._find_hangs(now)

    def _find_hangs(self, now: float) -> None:
        """A node whose process is stopped (SIGSTOP, a debugger) for its policy's
        ``hang_s``, or a controller that answers nothing for ``hang_s`` while the plant's
        newest checkpointed sample waits for it (a law stuck in a loop), is hung: it is
        killed, and restarted by the rule of a node that died (``cause``: hung)."""
        stopped = False
        for node, proc in self.stack.procs.items():
            policy = self.sc.supervision.get(node)
            if policy is None or not policy.restart or policy.hang_s <= 0 or \
                    node in self.adopting or node in self.due or proc.poll() is not None:
                self.stopped_since.pop(node, None)
                continue
            if process_stopped(proc.pid):
                stopped = True
                since = self.stopped_since.setdefault(node, now)
                if now - since >= policy.hang_s:
                    self._kill_hung(node, proc, f"hung: its process stopped for "
                                                f"{now - since:.1f} s")
            else:
                self.stopped_since.pop(node, None)
        if not stopped:
            self._controller_progress(now)

    def _controller_progress(self, now: float) -> None:
        policy = self.sc.supervision.get("controller")
        proc = self.stack.procs.get("controller")
        # (the controller's inputs come back with their nodes: a plant sends nothing yet to
        # answer, a reference nothing yet to pair a sample with)
        restarting = {"controller", "reference", plant_name(self.sc)} & \
            (set(self.adopting) | set(self.due))
        if policy is None or proc is None or not policy.restart or policy.hang_s <= 0 or \
                restarting:
            self.answered = None
            return
        mine = _checkpoint_seq(self.run_dir, "controller")   # (generation, answered seq)
        plant = _checkpoint_seq(self.run_dir, "plant")       # ... and its newest sample
        if mine is None or plant is None:
            return   # no answer yet, or a plant that keeps no checkpoint: no rule
        # progress: a new generation (an answer, or a restarted instance saying it is up)
        generation, answered = mine
        waiting = plant[1]
        if generation <= self.hang_armed_after:
            return   # a restarted instance that has not said it is up (mark_ready) yet
        if self.answered is None or self.answered[0] != generation:
            self.answered = (generation, now)
            return
        # lockstep: the sample after the last answer went out; realtime: two did
        pending = waiting > answered + (0 if self.sc.mode == "lockstep" else 1)
        if pending and now - self.answered[1] >= policy.hang_s:
            self._kill_hung("controller", proc, f"hung: answered nothing for "
                                                f"{now - self.answered[1]:.1f} s while "
                                                f"sample {answered + 1} waited")
            self.answered = None

    def _kill_hung(self, node: str, proc: Any, why: str) -> None:
        self.hung[node] = why
        if not self.quiet:
            print(f"attitude-stack: {node} {why}; killing it", file=sys.stderr, flush=True)
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        self.stopped_since.pop(node, None)

    def _restart_record(self, node: str, rc: int, now: float) -> Restart:
        state = self.watch.last_state
        sim_t = ((state.header.stamp.sec * 1_000_000_000 + state.header.stamp.nanosec
                  - self.epoch_ns) * 1e-9 if state is not None else None)
        rec = Restart(node, self.hung.pop(node, "") or cause_of(rc), rc, now - self.t0, sim_t)
        path = checkpoint_path(self.run_dir, node)
        if node == "controller":
            from attitude_ctrl.node_checkpoint import NodeCheckpoint

            if (ck := _record(path, NodeCheckpoint)) is not None:
                rec.restored_seq, rec.restored_t_s = ck.seq, ck.stamp_ns * 1e-9
                rec.restored_stamp_ns = int(ck.stamp_ns)
        elif node == "plant":
            from sim_plant.node_checkpoint import PlantCheckpoint

            if (pk := _record(path, PlantCheckpoint)) is not None:
                loop = dict(zip(LOOP_STATE, pk.loop, strict=False))
                rec.restored_seq = int(loop["k"])
                if self.sc.mode == "lockstep":   # (realtime: its time is the steady clock's)
                    rec.restored_stamp_ns = int(pk.plant[0][X_T_NS])
                    rec.restored_t_s = rec.restored_stamp_ns * 1e-9
        return rec

    def _adopt_restarted(self) -> None:
        """Each restarted node whose new writers the graph shows on every topic it publishes
        joins the run's writers (``/stack/run_writers`` again: the recorder adds them, and a
        restored controller answers only once it is named)."""
        pubs = self.watch.publishers(self.writer_topics)
        known = {g for _t, _n, g in self.writers}
        for node, (t_start, rec) in list(self.adopting.items()):
            standby = node in self.stack.standbys
            topics = {t for t, (p, _s) in self.graph.items()
                      if (node if not standby else "controller") in p}
            fresh = [(t, n, g) for t, lst in pubs.items() for n, g in lst
                     if n == node and g not in known]
            if not topics <= {t for t, _n, _g in fresh}:
                continue
            self.writers += fresh
            self.watch.adopt(self.run_dir.name, self.writers)
            del self.adopting[node]
            if rec is None:   # a standby: ready to take over
                continue
            rec.back_after_s = time.monotonic() - t_start
            self.watch.send_event({"event": "back", "node": node,
                                   "back_after_s": rec.back_after_s})
            if not self.quiet:
                print(f"attitude-stack: {node} is back ({rec.back_after_s:.1f} s after its "
                      f"restart); its new writers are the run's", file=sys.stderr, flush=True)
            self._write_restarts()

    def _write_restarts(self) -> None:
        """restarts.json in the run folder, rewritten at each change (a launcher killed
        mid-run leaves what happened until then)."""
        path = self.run_dir / "restarts.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps([asdict(r) for r in self.restarts], indent=2) + "\n",
                       encoding="utf-8")
        tmp.replace(path)

    def _recently_restarted(self, node: str, window_s: float = 30.0) -> int:
        """Restarts of ``node`` within ``window_s`` [s]: a SIGKILLed instance stays on the
        graph until its DDS participant's lease runs out (20 s for Fast DDS), beside the
        new one, under the same name."""
        now = time.monotonic() - self.t0
        return sum(1 for r in self.restarts if r.node == node and now - r.wall_s < window_s)

    def _refuse_other_stack(self, node_names: list[str], when: str = "") -> None:
        """LaunchError when the graph (``node_names``) shows one of the run's node names
        twice: another stack (or a copy of one of its nodes) on this domain, from another
        host or started by hand. Checked until the start and every turn of the run
        (discovery of a node that was there before can take longer than a short run's
        start-up); ``when`` prefixes the reason."""
        dups = [n for n in other_stack(node_names, frozenset(self.mine))
                if node_names.count(n) > 1 + self._recently_restarted(n)]
        if dups:
            raise LaunchError(
                f"another stack is on ROS_DOMAIN_ID {self.domain}: {when}the graph shows "
                f"{', '.join(repr(n) for n in dups)} more than once, so the two runs would "
                f"take each other's messages. Stop the other one, or give this run another "
                f"--domain-id (or none: a run then takes a free domain of its own)",
                Exit.DOMAIN_IN_USE)


def hold(result: RunResult) -> None:
    """Serve the held live view until Ctrl-C (SIGINT) or SIGTERM, then stop it."""
    stack = result.held_view
    if stack is None:
        return
    print("attitude-stack: the run is over; the live view keeps serving it until Ctrl-C "
          "(--no-hold: exit at once)", file=sys.stderr, flush=True)
    try:
        with stop_signals() as stop:
            while not stop.wait(0.5) and stack.view_running():
                pass
    finally:
        result.view_codes = stack.stop_view()


def main(argv: list[str] | None = None) -> int:
    argv = optional_values(sys.argv[1:] if argv is None else argv, OPTIONAL_VALUES)
    args = build_parser().parse_args(argv)
    if args.command == "node":
        return rmt.node_main(args)
    if args.command != "run":
        return int(args.func(args))
    try:
        overrides = {"mode": args.mode, "duration_s": args.duration_s,
                     "rate_hz": args.rate_hz}
        sc = load(args.scenario, overrides)
        if args.no_report:
            sc.report = False
        view = ViewOptions(args.view, args.view_host, args.view_grpc_port,
                           args.view_web_port, args.foxglove, args.view_memory_mb,
                           args.view_source, args.view_rate_hz)
        result = run(sc, args.out, quiet=args.quiet, view=view,
                     hosts=rmt.run_network(sc, args, overrides),
                     start_trigger=args.start_trigger, hold_view=not args.no_hold)
    except ScenarioError as exc:
        print(f"attitude-stack: {exc}", file=sys.stderr)
        return Exit.USAGE
    except LaunchError as exc:
        print(f"attitude-stack: {exc}", file=sys.stderr)
        return exc.code
    if result.interrupted:
        print(result.run_dir, flush=True)
        return Exit.INTERRUPTED
    print(f"attitude-stack: run complete in {result.wall_s:.1f} s wall; "
          f"log {result.run_dir / 'bag'}", file=sys.stderr)
    hil = sc.plant_kind == "hil"
    print(f"attitude-stack: {rejection_summary(result.n_rejected, result.link, hil)} (as of "
          f"the last status{' and link report' if hil else ''})", file=sys.stderr)
    if result.restarts:
        print(f"attitude-stack: {restart_summary(result.restarts)} (restarts.json)",
              file=sys.stderr)
    try:
        if sc.report and sc.record:
            from attitude_log.report import write_report

            report_dir = write_report(result.run_dir / "bag", result.run_dir / "report")
            print(f"attitude-stack: report {report_dir}", file=sys.stderr)
        print(result.run_dir, flush=True)    # the result: the run folder, stdout's last line
        hold(result)
    except KeyboardInterrupt:   # between run()'s and hold()'s signal handling
        if result.held_view is not None:
            result.held_view.stop_view()
        return Exit.INTERRUPTED
    for node, code in result.view_codes.items():
        if code not in (0, None):
            print(f"attitude-stack: the live view's {node} ended with code {code} (see "
                  f"{result.run_dir / 'logs' / (node + '.log')}); the run is unaffected",
                  file=sys.stderr)
    return Exit.OK


if __name__ == "__main__":
    raise SystemExit(main())
