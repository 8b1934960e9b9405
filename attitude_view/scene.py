"""The live view's pure core: decoded samples of the stack's topics -> Rerun log calls.

No rclpy: the viewer node (live topics) and ``attitude-log view`` (a recorded log) feed the
same ``Scene`` with the NamedTuples of ``attitude_common.cdr`` (and ``LinkSample`` below),
each with ``now_s``, the caller's clock [s] that display decimation counts in (the monotonic
clock live; the paced log time in a replay). Time in the view is stamp time: the ``t``
timeline is ``(header stamp - run epoch)`` [s], the epoch being the launcher's
``/stack/start`` stamp (0 in lockstep) or, without one, the first stamp seen.

Layout (``blueprint``), after the paper's figures: a 3D view of the reference frame R and
the body frame B (a box with its axes) relative to the inertial frame N; e (components, and
log10 |e|); e_f; theta_hat with the true values as dotted markers when known (a simulated
plant: Rerun draws no dashed lines); tau with saturated samples marked; the controller's
status and rejection counters; the HIL link's health once ``/hil/link_health`` is seen.

What it costs (the viewer competes with a lockstep run for CPU: on 2 cores, any process
taking 5 % of a core cost the loop 4-6 % of its throughput, bench/results/
view_paired_freeze.md): a Rerun chunk costs 0.35-0.6 ms of CPU here whatever its size, so the
plots' rows are held per entity and sent with one ``send_columns`` every ``BATCH_PERIOD_S``
(1 s) of the caller's clock, and the two poses of the 3D view, which should follow the
flight, are logged at once (one ``rr.log``, about 0.1 ms). ``flush()`` sends what is held;
the viewer and ``attitude-log view`` call it at the end. Live, the view samples at most
``DEFAULT_DISPLAY_RATE_HZ`` (10) times a second per topic; a replay defaults to 30.

Frames: ``sigma_BN`` (MRP of B relative to N); Rerun's Transform3D rotation maps child
coordinates to parent coordinates, which for the scalar-last quaternion of
``attitude_common.mrp.mrp_to_quat(sigma_BN)`` is ``[NB]`` (``quat_to_dcm`` gives ``[BN]``,
its transpose), so the quaternion goes in as it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.mrp import THETA_ORDER, mrp_to_quat
from attitude_log.display_feed import DEFAULT_VIEW_RATE_HZ, MAX_RATE_HZ

AXES = ("x", "y", "z")
AXIS_COLORS = ((230, 60, 60), (60, 190, 60), (70, 110, 235))
THETA_COLORS = ((230, 60, 60), (60, 190, 60), (70, 110, 235), (220, 150, 30), (160, 80, 200),
                (40, 180, 190))
SATURATED_COLOR = (255, 0, 0)
BOX_HALF_SIZES_M = (0.6, 0.4, 0.25)   # drawn body, not to scale [m of the 3D view]
LINK_COUNTERS = ("crc_failures", "auth_failures", "replays", "malformed", "gaps")
STATUS_NAMES = {0: "OK", 1: "INITIALIZED", 2: "HELD", 3: "NO_REFERENCE", 4: "RESTARTED"}
DEFAULT_DISPLAY_RATE_HZ = DEFAULT_VIEW_RATE_HZ   # live [Hz]: 10 points a second per plot
MAX_DISPLAY_RATE_HZ = MAX_RATE_HZ   # the recorder's display feed has the same ceiling
REPLAY_DISPLAY_RATE_HZ = MAX_DISPLAY_RATE_HZ   # attitude-log view: no loop to compete with
# The plots' rows go to Rerun in batches, one ``send_columns`` per entity every
# BATCH_PERIOD_S of the caller's clock: a chunk costs 0.35 ms of CPU (Scalars) to 0.6 ms
# (Transform3D) on the 2-core host whatever its rows (20 us each), ``rr.log`` 0.1 ms, and
# a displayed controller state is 7 entities. The plots lag by at most this much (plus the
# viewer's drain period); the poses are logged at once.
BATCH_PERIOD_S = 1.0


class LinkSample(NamedTuple):
    """A decoded ``LinkHealth`` (counters [frames], ``rtt_ms`` [ms], NaN when unknown)."""

    stamp_ns: int
    frame_id: str
    frames_in: int
    frames_out: int
    crc_failures: int
    auth_failures: int
    replays: int
    malformed: int
    gaps: int
    rtt_ms: float
    stale: bool


class StartSample(NamedTuple):
    """A decoded ``std_msgs/Header`` of ``/stack/start``: the run's epoch [ns]."""

    stamp_ns: int
    frame_id: str


# The project's generated codecs (attitude_common.cdr), bound here for the two types the
# control path does not decode.
encode_link, decode_link = cdr.codec_of(itf.LINK_HEALTH.type).bind(LinkSample, "link")
encode_start, decode_start = cdr.codec_of(itf.START.type).bind(
    StartSample, "start", {"stamp_ns": "stamp", "frame_id": "frame_id"})

DECODERS = {
    itf.ATTITUDE.name: cdr.decode_attitude,
    itf.REFERENCE.name: cdr.decode_reference,
    itf.TORQUE.name: cdr.decode_torque,
    itf.CONTROLLER_STATE.name: cdr.decode_state,
    itf.CONTROLLER_STATUS.name: cdr.decode_state,
    itf.PLANT_TRUTH.name: cdr.decode_truth,
    itf.LINK_HEALTH.name: decode_link,
    itf.START.name: decode_start,
}
# What the view shows by default. /controller/state rather than /controller/status: the
# status copy comes every 0.5 s of stamp time, too sparse for the plots.
VIEW_TOPICS: tuple[str, ...] = (
    itf.ATTITUDE.name, itf.REFERENCE.name, itf.TORQUE.name, itf.CONTROLLER_STATE.name,
    itf.PLANT_TRUTH.name, itf.LINK_HEALTH.name)


class SceneError(ValueError):
    """A view configuration the scene cannot show (unknown topic, bad rate)."""


def check_topics(topics: Sequence[str], what: str = "topics") -> tuple[str, ...]:
    """The topics, checked: each one the view can decode (SceneError naming ``what`` and the
    topic otherwise), no duplicates, at least one."""
    out: list[str] = []
    for name in topics:
        if name not in DECODERS or name == itf.START.name:
            raise SceneError(f"{what}: unknown topic {name!r}; the view shows "
                             f"{sorted(set(DECODERS) - {itf.START.name})}")
        if name not in out:
            out.append(name)
    if not out:
        raise SceneError(f"{what}: empty; name at least one topic")
    return tuple(out)


def check_rate(display_rate_hz: float, what: str = "display_rate_hz") -> float:
    """The display rate [Hz], checked: in (0, 30] Hz."""
    rate = float(display_rate_hz)
    if not 0.0 < rate <= MAX_DISPLAY_RATE_HZ:
        raise SceneError(f"{what}: {rate:g} Hz is not in (0, {MAX_DISPLAY_RATE_HZ:g}] Hz")
    return rate


class Decimator:
    """At most one sample per key per ``period_s`` of the caller's clock [s], on a fixed
    schedule (a sample arriving late does not push the next slot back, so a 100 Hz stream
    decimated to 30 Hz gives 30 samples a second, not 25)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._due: dict[str, float] = {}

    def reset(self) -> None:
        self._due.clear()

    def take(self, key: str, now_s: float) -> bool:
        """True when ``key``'s next slot has come at ``now_s`` [s] (the first always)."""
        due = self._due.get(key)
        if due is not None and now_s < due:
            return False
        # next slot one period after this one; after a pause, one period from now
        start = now_s if due is None or now_s - due >= self.period_s else due
        self._due[key] = start + self.period_s
        return True


def _vec(v: Sequence[float]) -> list[float]:
    return [float(x) for x in v]


def blueprint(link: bool = False) -> Any:
    """The view's layout (``rerun.blueprint.Blueprint``); ``link`` adds the HIL link panel."""
    import rerun.blueprint as rrb

    plots = [
        rrb.TimeSeriesView(origin="/e", name="e = q_d - q [-]"),
        rrb.TimeSeriesView(origin="/e_norm", name="log10 |e|"),
        rrb.TimeSeriesView(origin="/e_f", name="e_f [-]"),
        rrb.TimeSeriesView(origin="/theta", name="theta_hat [kg m^2] (true: dotted)"),
        rrb.TimeSeriesView(origin="/tau", name="tau_B [N m] (saturated: red)"),
        rrb.TimeSeriesView(origin="/counters", name="status and rejections [-]"),
    ]
    if link:
        plots.append(rrb.TimeSeriesView(origin="/hil", name="HIL link health"))
    left = rrb.Vertical(
        rrb.Spatial3DView(origin="/world", name="attitude: body B, reference R (in N)"),
        rrb.TextLogView(origin="/log", name="controller status"),
        row_shares=[4, 1])
    return rrb.Blueprint(rrb.Horizontal(left, rrb.Grid(*plots), column_shares=[2, 3]),
                         collapse_panels=True)


class Scene:
    """Turns decoded samples into Rerun log calls on one recording (reset/update).

    ``rec``: an ``rr.RecordingStream``; ``display_rate_hz`` [Hz]: most updates per topic per
    second of the caller's clock; ``theta_true``: the plant's theta (THETA_ORDER) [kg m^2]
    when known (a simulated plant), drawn beside theta_hat; ``batch_period_s`` [s of the
    caller's clock]: the plots' rows are held and sent per entity at most this long after
    they came (0: each at once; the 3D view's poses always go at once). ``flush()``
    sends what is held (call it before the end).
    """

    def __init__(self, rec: Any, *, display_rate_hz: float = DEFAULT_DISPLAY_RATE_HZ,
                 theta_true: Sequence[float] | None = None,
                 batch_period_s: float = BATCH_PERIOD_S) -> None:
        self.rec = rec
        if not (math.isfinite(batch_period_s) and batch_period_s >= 0.0):
            raise SceneError(f"batch_period_s: {batch_period_s!r} s is not a finite value "
                             ">= 0")
        self.batch_period_s = float(batch_period_s)
        # entity path -> (times [s], rows of scalars), not yet sent
        self._held: dict[str, tuple[list[float], list[Sequence[float]]]] = {}
        self._sent_s: float | None = None   # caller's clock at the last flush [s]
        self._t_s = 0.0                     # the t timeline of the sample being shown [s]
        self.decimator = Decimator(1.0 / check_rate(display_rate_hz))
        self.theta_true: tuple[float, ...] | None = None
        if theta_true is not None:
            self.set_theta_true(theta_true)
        self.epoch_ns: int | None = None
        self.link_seen = False
        self.shown: dict[str, int] = {}      # topic -> samples logged
        self.offered: dict[str, int] = {}    # topic -> samples offered
        self._status: int | None = None
        self._handlers: dict[str, Callable[[Any], None]] = {
            itf.ATTITUDE.name: self._attitude, itf.REFERENCE.name: self._reference,
            itf.TORQUE.name: self._torque, itf.CONTROLLER_STATE.name: self._state,
            itf.CONTROLLER_STATUS.name: self._state, itf.PLANT_TRUTH.name: self._truth,
            itf.LINK_HEALTH.name: self._link,
        }
        self._log_static()

    # ------------------------------------------------------------------------- setup
    def set_theta_true(self, theta: Sequence[float]) -> None:
        """The plant's true theta [kg m^2] (6 values, THETA_ORDER)."""
        values = tuple(float(x) for x in theta)
        if len(values) != len(THETA_ORDER) or not all(map(math.isfinite, values)):
            raise SceneError(f"theta_true: expected {len(THETA_ORDER)} finite values "
                             f"{THETA_ORDER}, got {list(theta)}")
        self.theta_true = values

    def _log_static(self) -> None:
        import rerun as rr

        log = self.rec.log
        log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        eye = np.eye(3)
        log("/world/N", rr.Arrows3D(vectors=eye * 0.8, colors=[(150, 150, 150)] * 3,
                                    labels=["x_N", "y_N", "z_N"]), static=True)
        dim = [tuple(c // 2 + 60 for c in col) for col in AXIS_COLORS]
        log("/world/reference/axes", rr.Arrows3D(
            vectors=eye * 1.1, colors=dim, labels=["x_R", "y_R", "z_R"],
            radii=0.01), static=True)
        log("/world/body/box", rr.Boxes3D(half_sizes=[BOX_HALF_SIZES_M],
                                          colors=[(200, 200, 215)],
                                          fill_mode=rr.components.FillMode.Solid), static=True)
        log("/world/body/axes", rr.Arrows3D(vectors=eye * 1.3, colors=list(AXIS_COLORS),
                                            labels=["x_B", "y_B", "z_B"], radii=0.02),
            static=True)
        log("/e", rr.SeriesLines(colors=list(AXIS_COLORS), names=[f"e_{a}" for a in AXES]),
            static=True)
        log("/e_norm", rr.SeriesLines(names=["log10 |e|"], colors=[(30, 30, 30)]), static=True)
        log("/e_f", rr.SeriesLines(colors=list(AXIS_COLORS),
                                   names=[f"e_f_{a}" for a in AXES]), static=True)
        log("/theta/hat", rr.SeriesLines(colors=list(THETA_COLORS),
                                         names=[f"{n} hat" for n in THETA_ORDER]), static=True)
        log("/theta/true", rr.SeriesPoints(colors=list(THETA_COLORS), marker_sizes=[1.5] * 6,
                                           markers=["circle"] * 6,
                                           names=[f"{n} true" for n in THETA_ORDER]),
            static=True)
        log("/tau/cmd", rr.SeriesLines(colors=list(AXIS_COLORS),
                                       names=[f"tau_{a}" for a in AXES]), static=True)
        log("/tau/saturated", rr.SeriesPoints(colors=[SATURATED_COLOR] * 3,
                                              markers=["cross"] * 3, marker_sizes=[4.0] * 3,
                                              names=[f"tau_{a} saturated" for a in AXES]),
            static=True)
        log("/counters/controller", rr.SeriesLines(names=[
            "rejected attitude", "rejected reference", "rejected stamp", "stale"]), static=True)
        log("/counters/status", rr.SeriesLines(
            names=["status (0 OK, 1 INIT, 2 HELD, 3 NO_REF, 4 RESTARTED)"]), static=True)
        log("/counters/plant", rr.SeriesLines(names=["plant rejected torque"]), static=True)

    # ------------------------------------------------------------------------- feeding
    def set_epoch(self, stamp_ns: int) -> None:
        """The run's epoch [ns] (``/stack/start``): t = 0 of the ``t`` timeline."""
        self.epoch_ns = int(stamp_ns)

    def update(self, topic: str, sample: Any, now_s: float) -> bool:
        """Log one decoded sample of ``topic`` unless decimated away; True if logged.
        ``now_s`` [s]: the caller's clock that the display rate counts in."""
        if topic == itf.START.name:
            self.set_epoch(sample.stamp_ns)
            return False
        handler = self._handlers.get(topic)
        if handler is None:
            raise SceneError(f"topics: unknown topic {topic!r}")
        self.offered[topic] = self.offered.get(topic, 0) + 1
        if not self.decimator.take(topic, now_s):
            self.flush_if_due(now_s)
            return False
        if self.epoch_ns is None:
            self.epoch_ns = int(sample.stamp_ns)
        self._t_s = (int(sample.stamp_ns) - self.epoch_ns) * 1e-9
        handler(sample)
        self.shown[topic] = self.shown.get(topic, 0) + 1
        self.flush_if_due(now_s)
        return True

    # ------------------------------------------------------------------------- batching
    def _row(self, path: str, values: Sequence[float]) -> None:
        """Hold one row of scalars of ``path`` at the current sample's time (sent by
        ``flush``)."""
        held = self._held.get(path)
        if held is None:
            held = self._held[path] = ([], [])
        held[0].append(self._t_s)
        held[1].append(values)

    def _pose(self, path: str, quaternion: Any) -> None:
        """Log one pose of the 3D view at once, at the current sample's time."""
        import rerun as rr

        self.rec.set_time("t", duration=self._t_s)
        self.rec.log(path, rr.Transform3D(quaternion=quaternion))

    def flush_if_due(self, now_s: float) -> bool:
        """Send the held rows once ``batch_period_s`` of the caller's clock [s] passed since
        the last send (the first call only starts counting); True if sent."""
        if self._sent_s is None:
            self._sent_s = now_s
        if now_s - self._sent_s < self.batch_period_s:
            return False
        self.flush()
        self._sent_s = now_s
        return True

    def flush(self) -> None:
        """Send every held row: one ``send_columns`` per entity."""
        import rerun as rr

        for path, (times, rows) in self._held.items():
            self.rec.send_columns(
                path, indexes=[rr.TimeColumn("t", duration=np.asarray(times, dtype=float))],
                columns=rr.Scalars.columns(scalars=np.asarray(rows, dtype=float)))
        self._held.clear()

    def _attitude(self, s: cdr.AttitudeSample) -> None:
        self._pose("/world/body", mrp_to_quat(np.array(s.q, dtype=float)))

    def _reference(self, s: cdr.ReferenceSampleCdr) -> None:
        self._pose("/world/reference", mrp_to_quat(np.array(s.q_d, dtype=float)))

    def _torque(self, s: cdr.TorqueSample) -> None:
        self._row("/tau/cmd", _vec(s.torque))
        if s.saturated:
            self._row("/tau/saturated", _vec(s.torque))

    def _state(self, s: cdr.StateSample) -> None:
        import rerun as rr

        row = self._row
        row("/e", _vec(s.e))
        norm = math.sqrt(sum(x * x for x in s.e))
        if norm > 0.0 and math.isfinite(norm):
            row("/e_norm", [math.log10(norm)])
        row("/e_f", _vec(s.e_f))
        row("/theta/hat", _vec(s.theta_hat))
        if self.theta_true is not None:
            row("/theta/true", self.theta_true)
        row("/counters/controller", [float(c) for c in s.counters[:4]])
        row("/counters/status", [float(s.status)])
        if s.status != self._status:   # rare: logged at once
            self._status = s.status
            level = "INFO" if s.status in (0, 1) else "WARN"
            text = STATUS_NAMES.get(s.status, str(s.status))
            self.rec.set_time("t", duration=self._t_s)
            self.rec.log("/log", rr.TextLog(
                f"{text}{': ' + s.status_text if s.status_text else ''} (seq {s.seq})",
                level=level))

    def _truth(self, s: cdr.TruthSample) -> None:
        self._row("/counters/plant", [float(s.n_rejected_torque)])

    def _link(self, s: LinkSample) -> None:
        import rerun as rr

        if not self.link_seen:
            self.link_seen = True
            self.rec.log("/hil/rejected", rr.SeriesLines(names=list(LINK_COUNTERS)),
                         static=True)
            self.rec.send_blueprint(blueprint(link=True))
        self._row("/hil/rejected", [float(getattr(s, n)) for n in LINK_COUNTERS])
        if math.isfinite(s.rtt_ms):
            self._row("/hil/rtt_ms", [s.rtt_ms])
        self._row("/hil/stale", [1.0 if s.stale else 0.0])
