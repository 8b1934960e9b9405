"""The sampled-loop executive: the loop rules between a controller and a plant, once.

Plain Python/numpy, no rclpy, no clocks, no transport. Whoever moves the bytes (the plant
node over DDS in lockstep or realtime, the device emulator over the HIL link, the in-process
closed loop, a campaign's trials) tells the executive *when* a torque command came and *up
to when* the plant must be integrated; the executive decides which torque acts over which
sub-interval and calls the plant core's ``step(tau_B, dt_s)`` for each piece. The rules:

1. **Hold.** A command acts from the instant it takes effect until the next one replaces
   it (zero-order hold). A sample without a command (``None``: a dropped measurement, a
   lost answer) keeps the command in force.
2. **Transport delay.** With ``delay_samples = N`` a command takes effect N commands later
   (in a sampled loop: the command answering sample k acts over [t_{k+N}, t_{k+N+1}]);
   zero torque before the first one.
3. **From its arrival.** A command that comes at t_a inside an interval acts from t_a on;
   the time before keeps the previous torque. The integration is split at t_a, never
   back-dated. In a sampled (virtual-time) loop the command of sample k comes at t_k, so
   each period is one piece.
4. **Timeout.** With ``torque_timeout_ns`` set, a command acts over [t_a, t_a + timeout)
   only; zero torque from then until the next one (the integration is split there too).
   Each sample taken while no command is in force is counted: ``n_expired`` when the last
   one timed out, ``n_uncommanded`` before the first one ever came.
5. **Period accounting.** ``k`` counts the samples taken (sampled loop: the index of the
   current sample, stamped ``k * period_ns``); ``t_ns`` is the time the plant has been
   integrated to; ``done`` once ``duration_ns`` has been integrated.

State (all of it, reset by ``reset``): ``t_ns``, ``k``, the command in force ``tau_B`` and
the time it took effect ``rx_ns``, the newest command ``tau_cmd_B`` (the hold), the delay
line, and the counters. A batch of vectorized trials can reuse the decisions: they depend on
times and on which commands came, never on the plant state.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ZERO_TORQUE_B",
    "LoopExecutive",
    "LoopParams",
    "LoopTelemetry",
    "Segment",
    "torque_segments",
]

ZERO_TORQUE_B: tuple[float, float, float] = (0.0, 0.0, 0.0)

#: a command as the transports hand it over: 3 floats (a sequence or a (3,) ndarray), or None
#: for a sample without one
TorqueIn = Sequence[float] | Any | None

#: One piece of an integration: (start [ns], end [ns], whether the command acts; else zero)
Segment = tuple[int, int, bool]


@dataclass(frozen=True)
class LoopParams:
    """The loop's configuration (integers in ns: sample times are exact).

    Parameters
    ----------
    period_ns : int
        Sample period [ns], > 0.
    delay_samples : int
        Transport delay: a command takes effect this many commands later [samples], >= 0.
    torque_timeout_ns : int or None
        A command acts for at most this long after it took effect [ns], > 0; None: no
        timeout (virtual time: a lockstep loop has no wall clock to age a command on).
    duration_ns : int
        Integrated time after which ``done`` is True [ns]; 0: never.
    """

    period_ns: int
    delay_samples: int = 0
    torque_timeout_ns: int | None = None
    duration_ns: int = 0

    def __post_init__(self) -> None:
        for name in ("period_ns", "delay_samples", "duration_ns"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name}: must be an integer (got {v!r})")
        if self.period_ns <= 0:
            raise ValueError(f"period_ns: must be > 0 (got {self.period_ns})")
        if self.delay_samples < 0:
            raise ValueError(f"delay_samples: must be >= 0 (got {self.delay_samples})")
        if self.duration_ns < 0:
            raise ValueError(f"duration_ns: must be >= 0 (got {self.duration_ns})")
        tmo = self.torque_timeout_ns
        if tmo is not None and (isinstance(tmo, bool) or not isinstance(tmo, int) or tmo <= 0):
            raise ValueError(f"torque_timeout_ns: must be an integer > 0 or None (got {tmo!r})")

    @classmethod
    def from_seconds(cls, rate_hz: float, delay_samples: int = 0,
                     torque_timeout_s: float | None = None,
                     duration_s: float = 0.0) -> LoopParams:
        """The parameters as nodes and scenarios give them, rounded to whole nanoseconds as
        every node does (``round(1e9 / rate_hz)``), so that all loops share one grid.

        Parameters
        ----------
        rate_hz : float
            Sample rate [Hz], > 0.
        delay_samples : int
            Transport delay [samples], >= 0.
        torque_timeout_s : float or None
            How long a command acts at most [s]; None: no timeout.
        duration_s : float
            Integrated time after which the loop is done [s]; 0: never.

        Returns
        -------
        LoopParams
            The same loop in integer nanoseconds.
        """
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz: must be > 0 (got {rate_hz!r})")
        return cls(period_ns=round(1e9 / rate_hz), delay_samples=int(delay_samples),
                   torque_timeout_ns=(None if torque_timeout_s is None
                                      else round(torque_timeout_s * 1e9)),
                   duration_ns=round(duration_s * 1e9))


@dataclass(frozen=True)
class LoopTelemetry:
    """A snapshot of the executive's counters and bookkeeping.

    Attributes
    ----------
    k : int
        Samples taken since the reset [-].
    t_ns : int or None
        Time the plant is integrated to [ns]; None before the first time is known.
    n_expired : int
        Samples taken while the last command had timed out [-].
    n_uncommanded : int
        Samples taken (after the start) before any command took effect [-].
    n_held : int
        Samples whose command was missing (``None``) and held from the previous one [-].
    n_commands : int
        Commands received [-].
    """

    k: int
    t_ns: int | None
    n_expired: int
    n_uncommanded: int
    n_held: int
    n_commands: int


def torque_segments(t0_ns: int, t1_ns: int, rx_ns: int | None,
                    timeout_ns: int | None) -> list[Segment]:
    """The pieces of [t0_ns, t1_ns) under the timeout rule (pure; the rule alone).

    Parameters
    ----------
    t0_ns, t1_ns : int
        The interval to integrate [ns]; empty if ``t1_ns <= t0_ns``.
    rx_ns : int or None
        When the command in force took effect [ns] (<= ``t0_ns``); None: none ever did.
    timeout_ns : int or None
        How long a command acts [ns]; None: no timeout.

    Returns
    -------
    list of (start_ns, end_ns, acts)
        Consecutive pieces covering the interval; ``acts`` False means zero torque there.
        No command (``rx_ns`` None) is one piece with ``acts`` True: the command in force is
        then the initial zero.
    """
    if t1_ns <= t0_ns:
        return []
    if rx_ns is None or timeout_ns is None:
        return [(t0_ns, t1_ns, True)]
    end_ns = rx_ns + timeout_ns
    if end_ns <= t0_ns:
        return [(t0_ns, t1_ns, False)]
    if end_ns >= t1_ns:
        return [(t0_ns, t1_ns, True)]
    return [(t0_ns, end_ns, True), (end_ns, t1_ns, False)]


StepFn = Callable[[Any, float], object]


class LoopExecutive:
    """The loop rules (module docstring) around a plant core's ``step(tau_B, dt_s)``.

    Two ways to drive it, the same rules:

    * **sampled** (virtual time: lockstep nodes, the in-process loop, campaigns):
      ``sample(tau_cmd_B)`` once per sample k: the command answering sample k (None if
      there is none) comes at t_k and the plant is integrated over [t_k, t_{k+1}].
    * **event** (wall time: the realtime plant, the device emulator): ``command(now_ns,
      tau_B)`` when a command arrives (the plant is first integrated up to its arrival
      with the old one), ``advance(now_ns)`` at each sample instant.

    Parameters
    ----------
    params : LoopParams
        The loop's configuration.
    step : callable
        ``step(tau_B, dt_s)``: integrate the plant over ``dt_s`` [s] with ``tau_B`` [N·m]
        (a 3-sequence) held, e.g. ``RigidBodyPlant.step``.
    start_ns : int or None
        Time at which the plant starts [ns]; None: at the first ``advance``/``command``.
    """

    def __init__(self, params: LoopParams, step: StepFn, start_ns: int | None = 0) -> None:
        self.params = params
        self._step = step
        self._period_ns = params.period_ns
        self._period_s = params.period_ns * 1e-9
        self._timeout_ns = params.torque_timeout_ns
        self.reset(start_ns)

    def reset(self, start_ns: int | None = 0) -> None:
        """Forget everything: no command, an empty (zero-filled) delay line, counters zero.

        Parameters
        ----------
        start_ns : int or None
            Time the plant is at [ns]; None: taken from the first ``advance``/``command``.
        """
        self.start_ns = start_ns
        self.t_ns: int | None = start_ns  # see ``t_known_ns`` for a loop that has a time
        self.k = 0
        self.tau_B: Sequence[float] = ZERO_TORQUE_B
        self.rx_ns: int | None = None
        self.tau_cmd_B: Sequence[float] = ZERO_TORQUE_B
        n = self.params.delay_samples
        self._delay: collections.deque[Sequence[float]] | None = (
            collections.deque([ZERO_TORQUE_B] * n) if n else None)
        self.n_expired = 0
        self.n_uncommanded = 0
        self.n_held = 0
        self.n_commands = 0

    #: the executive's whole state, by name (``checkpoint`` stores it in this order)
    STATE = ("start_ns", "t_ns", "k", "tau_B", "rx_ns", "tau_cmd_B", "n_expired",
             "n_uncommanded", "n_held", "n_commands")

    def checkpoint(self) -> tuple[Any, ...]:
        """Every piece of state (``STATE``, then the delay line), as plain values."""
        return (*(tuple(v) if name in ("tau_B", "tau_cmd_B") else v
                  for name, v in ((n, getattr(self, n)) for n in self.STATE)),
                None if self._delay is None else tuple(tuple(t) for t in self._delay))

    def restore(self, ckpt: tuple[Any, ...]) -> None:
        """Go on from ``checkpoint``'s tuple (a restarted plant node)."""
        if len(ckpt) != len(self.STATE) + 1:
            raise ValueError(f"not a checkpoint of this loop ({len(ckpt)} values)")
        for name, value in zip(self.STATE, ckpt, strict=False):
            setattr(self, name, tuple(value) if name in ("tau_B", "tau_cmd_B") else value)
        delay = ckpt[-1]
        if (delay is None) != (self._delay is None):
            raise ValueError("not a checkpoint of this loop (its delay line differs)")
        if delay is not None:
            self._delay = collections.deque(tuple(t) for t in delay)

    # -- the rules ---------------------------------------------------------------------
    def _take(self, tau_B: Sequence[float] | None) -> Sequence[float]:
        """Hold and delay rules: the newest command (``None``: keep it), through the delay
        line; returns the command that takes effect now."""
        if tau_B is None:
            self.n_held += 1
            tau_B = self.tau_cmd_B
        else:
            self.n_commands += 1
            self.tau_cmd_B = tau_B
        delay = self._delay
        if delay is None:
            return tau_B
        delay.append(tau_B)
        return delay.popleft()

    def _integrate(self, to_ns: int) -> None:
        """Integrate from ``t_ns`` up to ``to_ns`` [ns] under the timeout rule."""
        t_ns = self.t_ns
        if t_ns is None:
            self.t_ns = self.start_ns = to_ns
            return
        if to_ns <= t_ns:
            return
        if self.rx_ns is None or self._timeout_ns is None:  # one piece: the common case
            self._step(self.tau_B, (to_ns - t_ns) * 1e-9)
        else:
            for a, b, acts in torque_segments(t_ns, to_ns, self.rx_ns, self._timeout_ns):
                self._step(self.tau_B if acts else ZERO_TORQUE_B, (b - a) * 1e-9)
        self.t_ns = to_ns

    def command(self, now_ns: int, tau_B: TorqueIn) -> Sequence[float]:
        """A command comes at ``now_ns``: integrate up to then with the old torque, then
        apply the hold and delay rules; what leaves the delay line acts from ``now_ns``.

        Parameters
        ----------
        now_ns : int
            Arrival time [ns] (a time before ``t_ns`` is taken as ``t_ns``: the plant is
            never integrated backwards and a command never back-dated).
        tau_B : sequence of 3 floats, or None
            The command [N·m] (finite: the transport checks it); None: none came for this
            sample, the newest command is held.

        Returns
        -------
        sequence of 3 floats
            The newest command after the hold rule [N·m] (``tau_cmd_B``), as a dropped
            sample's controller output is recorded.
        """
        self._integrate(now_ns)
        self.tau_B = self._take(tau_B)
        t_ns = self.t_ns
        self.rx_ns = now_ns if t_ns is None or now_ns > t_ns else t_ns
        return self.tau_cmd_B

    def advance(self, now_ns: int) -> bool:
        """A sample instant: integrate up to ``now_ns`` [ns] with the torque in force (zero
        after its timeout) and count the sample.

        Parameters
        ----------
        now_ns : int
            The sample time [ns]; at or before ``t_ns`` nothing is integrated or counted
            (the first call of an executive started with ``start_ns=None`` only sets the
            start).

        Returns
        -------
        bool
            True if a command is in force at ``now_ns`` (False: the sample was counted in
            ``n_expired`` or ``n_uncommanded``).
        """
        t_ns = self.t_ns
        if t_ns is None or now_ns <= t_ns:
            self._integrate(now_ns)
            return self.rx_ns is not None
        self._integrate(now_ns)
        self.k += 1
        if self.rx_ns is None:
            self.n_uncommanded += 1
            return False
        if self._timeout_ns is not None and now_ns >= self.rx_ns + self._timeout_ns:
            self.n_expired += 1
            return False
        return True

    def sample(self, tau_cmd_B: TorqueIn) -> Sequence[float]:
        """Sampled loop: the command answering sample k (None: dropped) comes at t_k; the
        plant is integrated over [t_k, t_k + period] and k advances.

        The same rules as ``command(t_k, tau_cmd_B)`` + ``advance(t_{k+1})`` (tested
        equal), without the segment bookkeeping when there is no timeout (one piece).

        Parameters
        ----------
        tau_cmd_B : sequence of 3 floats, or None
            The command answering sample k [N·m]; None: keep the newest one.

        Returns
        -------
        sequence of 3 floats
            The torque that acted over [t_k, t_{k+1}] [N·m] (the delayed command).
        """
        t_ns = self.t_ns
        if t_ns is None:
            t_ns = self.t_ns = self.start_ns = 0
        if self._timeout_ns is not None:  # a timeout may end the command inside the period
            self.command(t_ns, tau_cmd_B)
            self.advance(t_ns + self._period_ns)
            return self.tau_B
        tau_B = self.tau_B = self._take(tau_cmd_B)
        self.rx_ns = t_ns
        self._step(tau_B, self._period_s)  # == _integrate(t_ns + period_ns): one piece
        self.t_ns = t_ns + self._period_ns
        self.k += 1
        return tau_B

    # -- bookkeeping -------------------------------------------------------------------
    @property
    def stamp_ns(self) -> int:
        """Sampled loop: the stamp of the current sample k, ``k * period_ns`` after the
        start [ns]."""
        return (self.start_ns or 0) + self.k * self._period_ns

    @property
    def elapsed_ns(self) -> int:
        """Time integrated since the start [ns]."""
        return 0 if self.t_ns is None or self.start_ns is None else self.t_ns - self.start_ns

    @property
    def t_known_ns(self) -> int:
        """``t_ns`` of a loop that has a time [ns]: one made with ``start_ns`` (a sampled
        loop, t = k * period from 0) or after its first ``advance``/``command``/``reset``;
        RuntimeError before."""
        if self.t_ns is None:
            raise RuntimeError("LoopExecutive: no time yet (no start_ns, nothing advanced)")
        return self.t_ns

    @property
    def done(self) -> bool:
        """True once ``duration_ns`` (> 0) has been integrated."""
        d = self.params.duration_ns
        t_ns, start_ns = self.t_ns, self.start_ns
        return d > 0 and t_ns is not None and start_ns is not None and t_ns - start_ns >= d

    def telemetry(self) -> LoopTelemetry:
        """The counters and bookkeeping now (for status messages and run statistics).

        Returns
        -------
        LoopTelemetry
            A frozen snapshot: sample count [-], integrated time [ns], the counters [-].
        """
        return LoopTelemetry(self.k, self.t_ns, self.n_expired, self.n_uncommanded,
                             self.n_held, self.n_commands)
