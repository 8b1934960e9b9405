"""The HIL bridge's side of a link session, without ROS: the port the bridge node adapts.

``DeviceSession`` holds what the link protocol (``attitude_hil.protocol``) decides on the
bridge's side, as ``sim_plant.loop.LoopExecutive`` holds the loop rules: every check of a
received frame (its kind, a lockstep sample's time on the period grid, the sequence window)
with its counters, the device's HELLO against this bridge's time mode and period, the
link's liveness (``link_clock.LinkWatch``) and round-trip time, and, in lockstep, which
sample is waited on, its copies, and the answer to send again when the device repeats a
sample whose answer it lost. It sends and publishes nothing and reads no clock: the node
(``attitude_hil.bridge``) does the link's I/O, the ROS side and the logging, and holds its
lock around the session (its reader thread and main thread share it in realtime).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from attitude_hil.link_clock import LinkWatch, round_trip_ns
from attitude_hil.protocol import (
    Frame,
    Hello,
    MsgType,
    ProtocolError,
    SeqWindow,
    unpack_attitude,
    unpack_hello,
)

__all__ = ["DeviceSession", "Received", "Resend"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Received:
    """A frame that passed every check: a HELLO (``hello``; ``first`` the first one), or an
    attitude sample (``frame``, ``q`` [-], ``resumed``: the first frame after an outage)."""

    frame: Frame
    hello: Hello | None = None
    first: bool = False
    q: Vec3 = (0.0, 0.0, 0.0)
    resumed: bool = False


@dataclass(frozen=True)
class Resend:
    """Lockstep: the device repeated the last answered sample (its answer was lost): send
    ``payload``, which answers the copy ``seq``."""

    seq: int
    payload: bytes


class DeviceSession:
    """One link session on the bridge's side (module docstring).

    Parameters
    ----------
    lockstep : bool
        The bridge's time mode is lockstep (the device must announce STEP).
    period_ns : int
        The sample period [ns] (lockstep: the device's step must be the same).
    stale_timeout_ns : int
        How long the device may be silent before the link is stale [ns].
    time_mode, rate_hz :
        The bridge's ``time_mode`` and ``rate_hz`` parameters, for the mode error's text.
    """

    def __init__(self, lockstep: bool, period_ns: int, stale_timeout_ns: int, time_mode: str,
                 rate_hz: float) -> None:
        self.lockstep, self.period_ns = lockstep, period_ns
        self.time_mode, self.rate_hz = time_mode, rate_hz
        self.window = SeqWindow()
        self.counts = dict(frames_in=0, frames_out=0, crc=0, auth=0, replay=0, malformed=0)
        self.rtt_ms = math.nan
        self.hello: Hello | None = None
        self.mode_error: str | None = None
        self.watch = LinkWatch(stale_timeout_ns)  # on the monotonic clock
        # lockstep: sample k_next waits to be published / answered
        self.k_next = 0
        self.k_copy_seq = 0  # newest frame seq that carried sample k_next
        self.pending_q: Vec3 | None = None  # sample k_next's q
        self.last_answer: tuple[int, bytes] | None = None  # (k, TORQUE payload) last answered
        self.n_resent_in = 0  # device samples received again (copies)
        self.n_resent_out = 0  # answers sent again for a copy of an answered sample
        self.n_unexpected = 0  # samples neither the next, current nor last one

    # -- every frame ---------------------------------------------------------------------
    def receive(self, item: Frame | ProtocolError, rx_mono_ns: int) -> Received | ProtocolError:
        """Check one received item (a frame, or the link's own ProtocolError): the
        ProtocolError of a rejected one, counted under its kind; else what it carries."""
        if isinstance(item, ProtocolError):
            self.counts[item.kind] += 1
            return item
        try:
            if item.type == MsgType.HELLO:
                hello = unpack_hello(item.payload)
                self.window.check(item.seq)
                return Received(item, hello=hello, first=self._on_hello(hello))
            if item.type != MsgType.ATTITUDE:
                raise ProtocolError("malformed", f"unexpected {item.type.name} frame")
            att = unpack_attitude(item.payload)
            if self.lockstep and item.time_ns % self.period_ns:
                raise ProtocolError("malformed", f"lockstep sample time {item.time_ns} ns is "
                                                 f"not a multiple of {self.period_ns} ns")
            self.window.check(item.seq)
        except ProtocolError as exc:
            self.counts[exc.kind] += 1
            return exc
        self.counts["frames_in"] += 1
        resumed = self.watch.frame(rx_mono_ns)
        rtt = round_trip_ns(att.ack_seq, att.ack_time_ns, att.ack_delay_ns, rx_mono_ns)
        if rtt is not None:
            self.rtt_ms = rtt * 1e-6
        return Received(item, q=att.q, resumed=resumed)

    def _on_hello(self, hello: Hello) -> bool:
        """The device's announced mode and period against this bridge's; True for the first
        HELLO."""
        first = self.hello is None
        self.hello = hello
        if hello.step != self.lockstep:
            self.mode_error = (f"time_mode: {self.time_mode}, but the device announced "
                               f"{'lockstep (HELLO flag STEP)' if hello.step else 'realtime'}"
                               f"; configure both ends alike")
        elif self.lockstep and hello.period_ns != self.period_ns:
            self.mode_error = (f"rate_hz: {self.rate_hz:g} Hz is a period of "
                               f"{self.period_ns} ns, the device steps {hello.period_ns} ns")
        return first

    def sent(self) -> None:
        """A frame went out to the device (counted)."""
        self.counts["frames_out"] += 1

    # -- lockstep --------------------------------------------------------------------------
    def lockstep_sample(self, frame: Frame, q: Vec3) -> Resend | int | None:
        """Sample k = time_ns / period: the next one (held until published: returns k), a
        copy of the one being answered (k again), or a copy of the last answered one
        (``Resend``: its answer was lost); None for any other sample (counted unexpected)."""
        k = frame.time_ns // self.period_ns
        if k == self.k_next:
            if self.k_copy_seq:
                self.n_resent_in += 1
            self.k_copy_seq = frame.seq
            self.pending_q = q
            return k
        if self.last_answer is not None and k == self.last_answer[0]:
            self.n_resent_in += 1
            self.n_resent_out += 1
            payload = bytearray(self.last_answer[1])
            payload[0:4] = frame.seq.to_bytes(4, "little")  # answers this copy
            return Resend(frame.seq, bytes(payload))
        self.n_unexpected += 1
        return None

    def ready(self) -> bool:
        """Lockstep: the device announced STEP and the waited sample has arrived."""
        return self.pending_q is not None and self.hello is not None

    def answered(self, payload: bytes) -> None:
        """Lockstep: the answer to sample k_next went out (``payload``, kept to be sent again
        if the device repeats the sample); the next sample is waited on."""
        self.last_answer = (self.k_next, payload)
        self.k_next += 1
        self.k_copy_seq = 0
        self.pending_q = None
