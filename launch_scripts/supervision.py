"""Supervision: which node the launcher restarts when it fails mid-run, how often, and what a
restart left in the record. Pure settings and bookkeeping (no rclpy, no processes):
``launcher`` does the restarting (docs/supervision.md).

A scenario's ``supervision:`` section sets the policy per node::

    supervision:
      controller: {restart: true, max_restarts: 5, within_s: 60, delay_s: 0}

A node restarts only when it can come back *with its state*: the controller from its
checkpoint (``attitude_ctrl.node_checkpoint``), the simulated plant from its own
(``sim_plant.node_checkpoint``), the reference from the run's own clock and start signal
(it keeps no state of its own). The HIL bridge, the emulator and the recorder do not restart
yet: a failure of one of them still ends the run, and ``restart: true`` for them is refused
before anything starts.
"""

from __future__ import annotations

import collections
import signal
from dataclasses import asdict, dataclass, field
from typing import Any

from launch_scripts.config import ScenarioError

__all__ = ["RESTARTABLE", "Restart", "RestartBudget", "RestartPolicy", "cause_of",
           "supervision_section"]

#: the nodes that come back with their state, and how (docs/supervision.md)
RESTARTABLE: dict[str, str] = {
    "controller": "from its checkpoint (RUN/state/controller.ckpt)",
    "plant": "from its checkpoint (RUN/state/plant.ckpt)",
    "reference": "from its checkpoint (lockstep: which references went out) or the run's "
                 "start signal (realtime)",
}
#: the nodes a policy may name
SUPERVISED = ("controller", "reference", "plant", "hil_bridge", "hw_emulator", "recorder")

KEYS = {
    "restart": "restart the node when it exits or dies mid-run (true/false)",
    "max_restarts": "restarts allowed within within_s; one more failure ends the run",
    "within_s": "the window of max_restarts [s of wall time]",
    "delay_s": "wall time between a failure and the restart [s]",
    "hang_s": "a node stopped (SIGSTOP) this long, or a controller that answers nothing "
              "this long while a sample waits, is hung: killed and restarted [s]; 0: off",
    "standby": "the controller, realtime: a warm standby process takes over the moment it "
               "ends, instead of a restart (true/false)",
}


@dataclass(frozen=True)
class RestartPolicy:
    """One node's supervision (``KEYS``)."""

    restart: bool = False
    max_restarts: int = 5
    within_s: float = 60.0
    delay_s: float = 0.0
    hang_s: float = 3.0
    standby: bool = False


def default_policy(node: str) -> RestartPolicy:
    """On for the nodes that come back with their state, in every mode (a restart costs
    nothing in lockstep: the plant waits for the answer); off for the others."""
    return RestartPolicy(restart=node in RESTARTABLE, standby=node == "controller")


def supervision_section(raw: Any) -> dict[str, RestartPolicy]:
    """The checked ``supervision:`` mapping, every supervised node's policy (defaults for
    the rest); ScenarioError naming the key otherwise."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError("supervision: expected a mapping of node -> policy "
                            f"({', '.join(SUPERVISED)})")
    out = {node: default_policy(node) for node in SUPERVISED}
    for node, given in raw.items():
        if node not in SUPERVISED:
            raise ScenarioError(f"supervision.{node}: not a supervised node (known: "
                                f"{', '.join(SUPERVISED)})")
        if not isinstance(given, dict):
            raise ScenarioError(f"supervision.{node}: expected a mapping ({', '.join(KEYS)})")
        values = asdict(out[node])
        for key, value in given.items():
            where = f"supervision.{node}.{key}"
            if key not in KEYS:
                raise ScenarioError(f"{where}: unknown setting (known: {', '.join(KEYS)})")
            if key in ("restart", "standby"):
                if not isinstance(value, bool):
                    raise ScenarioError(f"{where}: expected true/false, got {value!r}")
            elif key == "max_restarts":
                if isinstance(value, bool) or not isinstance(value, int) or \
                        not 0 <= value <= 1000:
                    raise ScenarioError(f"{where}: expected an integer in [0, 1000], got "
                                        f"{value!r}")
            elif isinstance(value, bool) or not isinstance(value, int | float) or \
                    not (0.0 <= value <= 86_400.0) or (key == "within_s" and value <= 0):
                raise ScenarioError(f"{where}: expected a number of seconds in "
                                    f"{'(0' if key == 'within_s' else '[0'}, 86400], got "
                                    f"{value!r}")
            values[key] = value
        policy = RestartPolicy(**values)
        if policy.standby and node != "controller":
            raise ScenarioError(f"supervision.{node}.standby: only the controller has a "
                                f"standby")
        if policy.restart and node not in RESTARTABLE:
            raise ScenarioError(
                f"supervision.{node}.restart: the {node} cannot be restarted yet: it would "
                f"start over from its initial state, not go on with the run (restartable: "
                f"{', '.join(f'{n} {how}' for n, how in RESTARTABLE.items())})")
        out[node] = policy
    return out


class RestartBudget:
    """``max_restarts`` within a sliding window of ``within_s`` [s]: ``allow(now_s)`` says
    whether one more restart fits (and counts it)."""

    def __init__(self, policy: RestartPolicy) -> None:
        self.policy = policy
        self.times: collections.deque[float] = collections.deque()

    def allow(self, now_s: float) -> bool:
        while self.times and now_s - self.times[0] > self.policy.within_s:
            self.times.popleft()
        if len(self.times) >= self.policy.max_restarts:
            return False
        self.times.append(now_s)
        return True


def cause_of(returncode: int) -> str:
    """A process's end in words: "killed by SIGKILL", "exit code 1"."""
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit code {returncode}"


@dataclass
class Restart:
    """One restart, as the launcher's output, ``restarts.json`` and the report show it."""

    node: str
    cause: str                        #: ``cause_of`` the instance that ended
    exit_code: int
    wall_s: float                     #: wall time of the run when the end was seen [s]
    #: the last status's stamp then [s from the run's t = 0] (None: no status yet)
    sim_t_s: float | None
    restored_seq: int | None = None   #: the controller: the checkpoint's answered sample
    restored_t_s: float | None = None  #: ... and its stamp [s]
    restored_stamp_ns: int | None = None  #: ... exactly [ns] (a float of epoch s is not)
    back_after_s: float | None = None  #: wall time until the new instance was adopted [s]
    extra: dict[str, Any] = field(default_factory=dict)

    def line(self, n: int, policy: RestartPolicy) -> str:
        """The launcher's line for this restart (the ``n``-th of its node)."""
        when = f"t {self.sim_t_s:.3f} s, " if self.sim_t_s is not None else ""
        at = f" (t = {self.restored_t_s:.3f} s)" if self.restored_t_s is not None else ""
        restored = (f"; restored from seq {self.restored_seq}{at}"
                    if self.restored_seq is not None else "; no checkpoint yet: from its "
                    "initial state" if self.node in ("controller", "plant") else "")
        by = self.extra.get("taken_over_by")
        how = f"its standby {by} took over" if by else "restart"
        return (f"{self.node} {self.cause} ({when}wall {self.wall_s:.1f} s); {how} ({n} of "
                f"at most {policy.max_restarts} within {policy.within_s:g} s){restored}")
