"""hw-emulator: the simulated plant behind the device side of the HIL link.

A standalone program (no rclpy) that stands in for hardware. It speaks the device side of
``docs/hil_protocol.md``: a HELLO frame announcing its mode, then one ATTITUDE frame per
sample; TORQUE frames from the bridge are checked exactly as the bridge checks the device's
(CRC, HMAC tag, strictly increasing seq).

* realtime (default): every 1/rate_hz of wall time (monotonic clock) it integrates
  ``RigidBodyPlant`` up to now and sends the sample. A torque applies from its arrival on
  (the period's integration is split at the arrival time) and is replaced by zero once it
  is older than ``--torque-timeout-s``, as the simulated plant does.
* ``--lockstep``: virtual time, exactly one period per answered sample, integrated with that
  sample's answer (as ``plant_node``'s lockstep plant); the sample is sent again every
  ``--resend-s`` while unanswered. The run then records the same numbers as the simulated
  plant's lockstep run.
* ``--mrp-set short``: report the short MRP set (|σ| <= 1; the shadow set -σ/|σ|² is
  reported whenever the continuous set's norm exceeds 1), as attitude sensors do; default
  ``continuous`` (the set that started at sigma0 and never jumps).

Faults on the emulated wire: ``--latency-ms``, ``--jitter-ms`` (uniform extra delay in
[0, jitter]), ``--loss``, ``--duplicate`` (both directions), ``--corrupt`` (device ->
bridge: one random bit flipped), and one outage (``--outage-at-s`` after the loop first
closed, lasting ``--outage-s``: nothing crosses the wire either way).

Usage: ``python -m attitude_hil.emulator --key-file K --transport udp --bind
127.0.0.1:47001 --peer 127.0.0.1:47000 --rate-hz 100``. Exit 2 on a bad argument.
"""

from __future__ import annotations

import argparse
import collections
import heapq
import json
import os
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from attitude_common.cli import Exit, conventions
from attitude_common.shutdown import StopEvent, stop_signals
from attitude_hil.link import Link, LinkError, PtyLink, SerialLink, UdpLink
from attitude_hil.protocol import (
    HELLO_STEP,
    Attitude,
    Frame,
    Hello,
    KeyFileError,
    MsgType,
    ProtocolError,
    SeqWindow,
    encode,
    load_key,
    pack_attitude,
    pack_hello,
    unpack_torque,
)
from sim_plant.loop import LoopExecutive, LoopParams
from sim_plant.node_params import plant_params_of
from sim_plant.plant import RigidBodyPlant

EXIT_BAD_ARGUMENT = Exit.USAGE
EXIT_LINK = Exit.LINK_FAILED
@dataclass
class Faults:
    """Wire faults; probabilities in [0, 1], times in seconds."""

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    corrupt: float = 0.0
    outage_at_s: float = -1.0  # after the first accepted torque; < 0: no outage
    outage_s: float = 0.0
    seed: int = 0
    rng: random.Random = field(init=False)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)

    def copies(self, now_ns: int) -> list[int]:
        """Release times [ns] of the copies of one frame sent now (empty: lost)."""
        if self.rng.random() < self.loss:
            return []
        n = 2 if self.rng.random() < self.duplicate else 1
        return [now_ns + round((self.latency_s + self.rng.uniform(0.0, self.jitter_s)) * 1e9)
                for _ in range(n)]

    def maybe_corrupt(self, data: bytes) -> bytes:
        if self.rng.random() >= self.corrupt:
            return data
        b = bytearray(data)
        i = self.rng.randrange(len(b))
        b[i] ^= 1 << self.rng.randrange(8)
        return bytes(b)


@dataclass
class Stats:
    """Counters written to --stats-json at exit."""

    frames_out: int = 0
    frames_in: int = 0
    lost_out: int = 0
    lost_in: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    answered: int = 0           # attitude samples answered by a torque frame
    answered_late: int = 0      # answered after the next sample was already sent
    overruns: int = 0           # ticks more than one period late
    hellos: int = 0             # HELLO frames sent
    resends: int = 0            # lockstep: a sample sent again (unanswered for resend_s)
    stale_answers: int = 0      # lockstep: answers to a sample already answered
    stale_torque_ticks: int = 0
    send_errors: int = 0
    rtt_ns: list[int] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        rtt = np.array(self.rtt_ns, dtype=float) * 1e-6
        d = {k: v for k, v in self.__dict__.items() if k != "rtt_ns"}
        d["rtt_ms"] = ({"n": int(rtt.size), "p50": float(np.percentile(rtt, 50)),
                        "p99": float(np.percentile(rtt, 99)), "max": float(rtt.max())}
                       if rtt.size else {"n": 0})
        return d


class Emulator:
    """The device: plant, link, faults, and its side of the protocol.

    Two modes (announced to the bridge in HELLO frames, docs/hil_protocol.md):

    * realtime (default): a sample every ``1/rate_hz`` of wall time (monotonic clock). A
      torque is applied from the moment it is accepted: the integration is split at each
      arrival (and where a torque becomes older than ``torque_timeout_s``, from when zero
      torque applies), so no torque is ever back-dated. These are the loop executive's
      rules (``sim_plant.loop``), the same as the realtime simulated plant's.
    * lockstep (``lockstep=True``): virtual time. Sample k carries time_ns = k * period_ns;
      the device waits for the TORQUE frame answering sample k, integrates exactly one
      period with it (as ``plant_node``'s lockstep plant does) and sends sample k+1 at once.
      Unanswered, the sample is sent again (a new frame, new seq, same time_ns and q) every
      ``resend_s`` of wall time, so a bridge that is not up yet, silent before its start
      signal, or a lost frame in either direction never stalls the loop for good.
    """

    def __init__(self, link: Link, key: bytes, plant: RigidBodyPlant, rate_hz: float,  # noqa: PLR0913  the device's settings, as its CLI gives them
                 torque_timeout_s: float, faults: Faults, duration_s: float = 0.0,
                 lockstep: bool = False, resend_s: float = 0.1,
                 hello_period_s: float = 1.0) -> None:
        self.link = link
        self.key = key
        self.plant = plant
        self.period_ns = round(1e9 / rate_hz)
        self.torque_timeout_ns = round(torque_timeout_s * 1e9)
        self.faults = faults
        self.duration_ns = round(duration_s * 1e9)
        self.lockstep = lockstep
        self.resend_ns = round(resend_s * 1e9)
        self.hello_period_ns = round(hello_period_s * 1e9)
        self.stats = Stats()
        self.window = SeqWindow()
        self.seq = 0
        # the loop rules: realtime on wall time from the first sample (torques from their
        # arrival, zero after the timeout); lockstep one period per answer from t = 0
        self.loop = LoopExecutive(
            LoopParams(period_ns=self.period_ns,
                       torque_timeout_ns=None if lockstep else self.torque_timeout_ns),
            plant.step, start_ns=0 if lockstep else None)
        self.k_seqs: set[int] = set()  # lockstep: frame seqs that carried sample k
        self.ack: tuple[int, int, int] = (0, 0, 0)  # (seq, bridge time_ns, our rx time)
        self.sent_at: dict[int, int] = {}
        # realtime: the frame seqs of the newest attitude samples a torque may answer (those
        # the torque timeout still covers, at least 2); one answering anything else (not a
        # sample of this device, or one long gone) is rejected as "unmatched", never applied
        self.answerable: collections.deque[int] = collections.deque(
            maxlen=max(2, -(-self.torque_timeout_ns // self.period_ns) + 1))
        self.first_answer_ns: int | None = None
        self.out_q: list[tuple[int, int, bytes]] = []
        self.in_q: list[tuple[int, int, Frame]] = []
        self.n_q = 0
        self.stop = False
        # (sent [monotonic ns], round trip [ns]) of every answered sample, when asked for
        self.rtt_log: list[tuple[int, int]] | None = None

    @property
    def k(self) -> int:
        """Lockstep: index of the sample waiting for its answer."""
        return self.loop.k

    def in_outage(self, now_ns: int) -> bool:
        f = self.faults
        if f.outage_at_s < 0 or self.first_answer_ns is None:
            return False
        t = (now_ns - self.first_answer_ns) * 1e-9 - f.outage_at_s
        return 0.0 <= t < f.outage_s

    # -- sending -----------------------------------------------------------------------
    def _queue(self, frame: bytes, now_ns: int, corruptible: bool = True) -> None:
        """Put one frame on the emulated wire (loss, duplication, delay, corruption)."""
        self.stats.frames_out += 1
        releases = [] if self.in_outage(now_ns) else self.faults.copies(now_ns)
        if not releases:
            self.stats.lost_out += 1
        for r in releases:
            self.n_q += 1
            data = self.faults.maybe_corrupt(frame) if corruptible else frame
            heapq.heappush(self.out_q, (r, self.n_q, data))

    def send_hello(self, now_ns: int) -> None:
        """HELLO: this session's mode (STEP bit in lockstep) and the sample period."""
        hello = Hello(HELLO_STEP if self.lockstep else 0, self.period_ns)
        self._queue(encode(self.key, MsgType.HELLO, self.seq, now_ns, pack_hello(hello)),
                    now_ns)
        self.seq += 1
        self.stats.hellos += 1

    def send_attitude(self, time_ns: int, now_ns: int) -> None:
        """An ATTITUDE frame of the plant's current measurement, sampled at ``time_ns``
        (wall time in realtime, k * period in lockstep)."""
        ack_seq, ack_time, ack_rx = self.ack
        q = self.plant.measurement()
        payload = pack_attitude(Attitude((float(q[0]), float(q[1]), float(q[2])),
                                         ack_seq, ack_time,
                                         max(0, now_ns - ack_rx) if ack_seq else 0))
        frame = encode(self.key, MsgType.ATTITUDE, self.seq, time_ns, payload)
        self.sent_at[self.seq] = now_ns
        self.sent_at.pop(self.seq - 1000, None)
        self.answerable.append(self.seq)
        if self.lockstep:
            self.k_seqs.add(self.seq)
        self.seq += 1
        self._queue(frame, now_ns)

    # -- realtime ----------------------------------------------------------------------
    def sample(self, now_ns: int, _dt_ns: int = 0) -> None:
        """Realtime: integrate up to now, then send the attitude frame of this sample."""
        self.loop.advance(now_ns)
        self.stats.stale_torque_ticks = self.loop.n_expired
        self.send_attitude(now_ns, now_ns)

    # -- receiving -----------------------------------------------------------------------
    def on_frame(self, item: Frame | ProtocolError, now_ns: int) -> None:
        if isinstance(item, ProtocolError):
            self.stats.rejected[item.kind] = self.stats.rejected.get(item.kind, 0) + 1
            return
        if self.in_outage(now_ns):
            self.stats.lost_in += 1
            return
        releases = self.faults.copies(now_ns)
        if not releases:
            self.stats.lost_in += 1
        for r in releases:
            self.n_q += 1
            heapq.heappush(self.in_q, (r, self.n_q, item))

    def accept(self, frame: Frame, now_ns: int) -> None:
        """A frame that crossed the wire: apply the sequence window, then act on it."""
        try:
            if frame.type != MsgType.TORQUE:
                raise ProtocolError("malformed", f"unexpected {frame.type.name} frame")
            torque = unpack_torque(frame.payload)
            self.window.check(frame.seq)
        except ProtocolError as exc:
            self.stats.rejected[exc.kind] = self.stats.rejected.get(exc.kind, 0) + 1
            return
        self.stats.frames_in += 1
        self.ack = (frame.seq, frame.time_ns, now_ns)
        sent = self.sent_at.pop(torque.answers_seq, None)
        if sent is not None:
            self.stats.answered += 1
            self.stats.rtt_ns.append(now_ns - sent)
            if self.rtt_log is not None:
                self.rtt_log.append((sent, now_ns - sent))
            if not self.lockstep and torque.answers_seq < self.seq - 1:
                self.stats.answered_late += 1
            if self.first_answer_ns is None:
                self.first_answer_ns = now_ns
        if self.lockstep:
            if torque.answers_seq not in self.k_seqs:
                self.stats.stale_answers += 1  # an answer to an earlier sample: done with
                return
            # exactly as plant_node's lockstep plant: one period with the answer held
            self.loop.sample(torque.tau)
            self.k_seqs = set()
            self.send_attitude(self.loop.t_known_ns, now_ns)
            return
        if torque.answers_seq not in self.answerable:
            self.stats.rejected["unmatched"] = self.stats.rejected.get("unmatched", 0) + 1
            return
        self.loop.command(now_ns, torque.tau)  # the old torque up to now, this one from now

    # -- running -------------------------------------------------------------------------
    def _pump(self, now: int, wake: int) -> None:
        """Release due frames both ways, then wait for link input until ``wake`` [ns]."""
        while self.out_q and self.out_q[0][0] <= now:
            self.link.send(heapq.heappop(self.out_q)[2])
        while self.in_q and self.in_q[0][0] <= now:
            self.accept(heapq.heappop(self.in_q)[2], now)
        if self.out_q:
            wake = min(wake, self.out_q[0][0])
        if self.in_q:
            wake = min(wake, self.in_q[0][0])
        for item in self.link.recv((wake - time.monotonic_ns()) * 1e-9):
            self.on_frame(item, time.monotonic_ns())

    def run(self) -> None:
        """Until stopped or ``duration_s`` of wall time has passed."""
        (self.run_lockstep if self.lockstep else self.run_realtime)()
        self.stats.send_errors = getattr(self.link, "send_errors", 0)

    def run_realtime(self) -> None:
        t0 = time.monotonic_ns()
        next_tick = t0
        next_hello = t0
        while not self.stop:
            now = time.monotonic_ns()
            if self.duration_ns and now - t0 >= self.duration_ns:
                break
            if now >= next_hello:
                # about once a second for the whole session: a bridge that opens the link
                # late (pyserial flushes what came before) still learns the mode
                self.send_hello(now)
                next_hello = now + self.hello_period_ns
            if now >= next_tick:
                self.sample(now)
                next_tick += self.period_ns
                if now - next_tick > self.period_ns:
                    self.stats.overruns += 1
                    next_tick = now + self.period_ns
            self._pump(now, min(next_tick, next_hello))

    def run_lockstep(self) -> None:
        t0 = time.monotonic_ns()
        self.send_hello(t0)
        self.send_attitude(0, t0)
        k_sent, resend_at = 0, t0 + self.resend_ns
        while not self.stop:
            now = time.monotonic_ns()
            if self.duration_ns and now - t0 >= self.duration_ns:
                break
            if self.k != k_sent:  # answered: the next sample went out in accept()
                k_sent, resend_at = self.k, now + self.resend_ns
            elif now >= resend_at:
                if self.stats.frames_in == 0:
                    self.send_hello(now)
                self.send_attitude(self.loop.t_known_ns, now)
                self.stats.resends += 1
                resend_at = now + self.resend_ns
            self._pump(now, resend_at)


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hw-emulator", description=__doc__.splitlines()[0])
    p.add_argument("--key-file", required=True, help="pre-shared key file (hex, mode 600)")
    p.add_argument("--transport", choices=("udp", "pty", "serial"), default="udp",
                   help="the link: UDP datagrams, a pseudo-terminal this process creates, or "
                   "a serial device")
    p.add_argument("--bind", type=_host_port, default=("127.0.0.1", 47001),
                   help="udp: local HOST:PORT (default 127.0.0.1:47001)")
    p.add_argument("--peer", type=_host_port, default=("127.0.0.1", 47000),
                   help="udp: the bridge's HOST:PORT (default 127.0.0.1:47000)")
    p.add_argument("--pty-link", help="pty: path of the symlink to the pty's slave side "
                   "(required with --transport pty; default: none)")
    p.add_argument("--serial-device", help="serial: device path (required with --transport "
                   "serial; default: none)")
    p.add_argument("--baudrate", type=int, default=115200, help="serial: baud rate [bit/s]")
    p.add_argument("--rate-hz", type=float, default=100.0, help="sample rate [Hz]")
    p.add_argument("--duration-s", type=float, default=0.0, help="wall time [s]; 0: forever")
    p.add_argument("--plant-yaml", help="plant_node-style plant parameters (YAML mapping; "
                   "default: plant_node's defaults)")
    p.add_argument("--torque-timeout-s", type=float, default=0.1,
                   help="realtime: a torque older than this is replaced by zero [s]")
    p.add_argument("--lockstep", action="store_true",
                   help="virtual time: one period per answered sample (HELLO flag STEP)")
    p.add_argument("--resend-s", type=float, default=0.1,
                   help="lockstep: send an unanswered sample again after this wall time [s]")
    p.add_argument("--mrp-set", choices=("continuous", "short"), default="continuous",
                   help="reported MRP set: continuous, or short (|sigma| <= 1, as sensors)")
    p.add_argument("--latency-ms", type=float, default=0.0, help="one-way latency [ms]")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="extra uniform delay [ms]")
    p.add_argument("--loss", type=float, default=0.0, help="frame loss probability [-]")
    p.add_argument("--duplicate", type=float, default=0.0, help="duplication probability [-]")
    p.add_argument("--corrupt", type=float, default=0.0, help="bit-flip probability [-]")
    p.add_argument("--outage-at-s", type=float, default=-1.0,
                   help="outage start after the loop closed [s]; < 0: none")
    p.add_argument("--outage-s", type=float, default=0.0, help="outage length [s]")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault generator")
    p.add_argument("--sched-priority", type=int, default=0,
                   help="SCHED_FIFO priority 1-99 of this process (needs root or "
                        "CAP_SYS_NICE); 0: the default scheduler")
    p.add_argument("--stats-json", help="write counters and RTT percentiles here at exit "
                   "(default: not written)")
    p.add_argument("--rtt-log", help="write every answered sample's send time and round trip "
                   "here at exit (JSON; benchmarks: wall time = monotonic + wall_minus_mono_ns; "
                   "default: not written)")
    return conventions(p)


def check_args(p: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """Range checks; parser.error exits 2 naming the argument."""
    for name in ("loss", "duplicate", "corrupt"):
        if not 0.0 <= getattr(a, name) <= 1.0:
            p.error(f"--{name}: must be within [0, 1], got {getattr(a, name)}")
    for name in ("latency_ms", "jitter_ms", "outage_s", "duration_s"):
        if not getattr(a, name) >= 0.0:
            p.error(f"--{name.replace('_', '-')}: must be >= 0, got {getattr(a, name)}")
    if not 1.0 <= a.rate_hz <= 10000.0:
        p.error(f"--rate-hz: must be within [1, 10000] Hz, got {a.rate_hz}")
    if not a.torque_timeout_s > 0:
        p.error(f"--torque-timeout-s: must be > 0, got {a.torque_timeout_s}")
    if not 0 <= a.sched_priority <= 99:
        p.error(f"--sched-priority: must be within [0, 99], got {a.sched_priority}")
    if not 1e-3 <= a.resend_s <= 60.0:
        p.error(f"--resend-s: must be within [0.001, 60] s, got {a.resend_s}")
    if a.transport == "pty" and not a.pty_link:
        p.error("--pty-link: required with --transport pty")
    if a.transport == "serial" and not a.serial_device:
        p.error("--serial-device: required with --transport serial")


def main(argv: list[str] | None = None) -> int:
    """CLI: run the emulator until its duration ends or SIGINT/SIGTERM; exit 0, 2 for a bad
    argument, 3 for a link that cannot open."""
    # the stack's shutdown scheme, installed first (and the caller's handlers back after):
    # a signal during set-up ends it cleanly, one during the run stops the loop at its turn
    emus: list[Emulator] = []

    def stop_all() -> None:
        for e in emus:
            e.stop = True

    with stop_signals(stop_all) as stop:
        return _main(argv, stop, emus)


def _main(argv: list[str] | None, stop: StopEvent, emus: list[Emulator]) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    check_args(parser, a)
    try:
        key = load_key(a.key_file)
    except KeyFileError as exc:
        print(f"hw-emulator: --key-file: {exc}", file=sys.stderr)
        return EXIT_BAD_ARGUMENT
    try:
        raw = yaml.safe_load(Path(a.plant_yaml).read_text(encoding="utf-8")) if a.plant_yaml \
            else {}
        values = dict(raw or {})
        if a.mrp_set == "short":
            values["shadow_switch_norm"] = 1.0  # switch whenever |sigma| > 1: the short set
        plant = RigidBodyPlant(plant_params_of(values))
    except (OSError, ValueError, TypeError, yaml.YAMLError) as exc:
        print(f"hw-emulator: --plant-yaml: {exc}", file=sys.stderr)
        return EXIT_BAD_ARGUMENT
    try:
        link: Link
        if a.transport == "udp":
            link = UdpLink(key, a.bind, a.peer)
        elif a.transport == "pty":
            link = PtyLink(key, a.pty_link)
        else:
            link = SerialLink(key, a.serial_device, a.baudrate)
    except LinkError as exc:
        print(f"hw-emulator: {exc}", file=sys.stderr)
        return EXIT_LINK
    if a.sched_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.sched_priority))
        except PermissionError:
            print(f"hw-emulator: --sched-priority: {a.sched_priority} needs root or "
                  f"CAP_SYS_NICE (SCHED_FIFO was refused); use 0", file=sys.stderr)
            link.close()
            return EXIT_BAD_ARGUMENT
    faults = Faults(a.latency_ms * 1e-3, a.jitter_ms * 1e-3, a.loss, a.duplicate, a.corrupt,
                    a.outage_at_s, a.outage_s, a.seed)
    emu = Emulator(link, key, plant, a.rate_hz, a.torque_timeout_s, faults, a.duration_s,
                   lockstep=a.lockstep, resend_s=a.resend_s)
    if a.rtt_log:
        emu.rtt_log = []

    emus.append(emu)
    emu.stop = stop.is_set()
    print(f"hw-emulator: {a.transport} at {a.rate_hz:g} Hz, "
          f"{'lockstep' if a.lockstep else 'realtime'}, {a.mrp_set} MRP set, "
          f"faults latency {a.latency_ms:g} ms "
          f"jitter {a.jitter_ms:g} ms loss {a.loss:g} dup {a.duplicate:g} corrupt "
          f"{a.corrupt:g} outage {a.outage_s:g} s at {a.outage_at_s:g} s", file=sys.stderr,
          flush=True)
    try:
        emu.run()
    finally:
        link.close()
        stats = emu.stats.as_dict()
        print(f"hw-emulator: stopped; {json.dumps(stats)}", file=sys.stderr, flush=True)
        if a.stats_json:
            Path(a.stats_json).write_text(json.dumps(stats, indent=2) + "\n", encoding="utf-8")
        if a.rtt_log and emu.rtt_log is not None:
            offset = time.time_ns() - time.monotonic_ns()
            Path(a.rtt_log).write_text(json.dumps({"wall_minus_mono_ns": offset,
                                                   "sent_mono_ns_rtt_ns": emu.rtt_log}),
                                       encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
