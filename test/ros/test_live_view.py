"""The live view with real components: the viewer and Foxglove processes on real DDS, a real
headless Chromium over its DevTools protocol, a real websockets client.

Costs (2-core machine, measured): browser end to end ~40 s (slow); Foxglove ~2 s; viewer
bad parameters ~2 s; launcher port in use ~2 s; viewer killed mid-run ~12 s.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from stack_util import node_topics

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.ports import free_port
from attitude_common.process import stop_process
from attitude_view.servers import stop_server

pytestmark = [pytest.mark.ros]

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"   # test/artifacts (gitignored)
VIEW_ENTITIES = ("/world/body", "/world/reference", "/e", "/e_norm", "/e_f", "/theta/hat",
                 "/theta/true", "/tau/cmd", "/counters/controller")


@contextlib.contextmanager
def process(cmd: list[str], env: dict[str, str], log: Path) -> Iterator[subprocess.Popen[str]]:
    """A child process with its output in ``log``, stopped (SIGINT, then SIGKILL) after."""
    with open(log, "w", encoding="utf-8") as out:
        p = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, text=True)
        try:
            yield p
        finally:
            stop_process(p, timeout_s=10)


def wait_for_line(log: Path, pattern: str, proc: subprocess.Popen[str],
                  timeout_s: float = 60.0) -> re.Match[str]:
    """The first match of ``pattern`` in the growing ``log``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = re.search(pattern, log.read_text(encoding="utf-8", errors="replace"))
        if m:
            return m
        assert proc.poll() is None, f"exited {proc.returncode}:\n{log.read_text()}"
        time.sleep(0.1)
    raise AssertionError(f"no {pattern!r} within {timeout_s} s:\n{log.read_text()}")


# ----------------------------------------------------------------------------- Foxglove
class RawPublisher:
    """The stack's messages as CDR bytes (the project's encoders) on the stack's QoS."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.node import Node

        from attitude_common.msg_types import message_class
        from attitude_common.ros_util import qos_profile

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node("live_view_test_pub", context=self.context)
        self.pubs = {s.name: self.node.create_publisher(message_class(s.type), s.name,
                                                        qos_profile(s))
                     for s in (itf.ATTITUDE, itf.REFERENCE, itf.TORQUE)}

    def publish(self, i: int) -> tuple[cdr.AttitudeSample, cdr.TorqueSample]:
        t = 10**9 + i * 10**7
        q = (0.01 * i, -0.02, 0.3)
        tau = (1.0 + i, -2.5, 0.125 * i)
        self.pubs[itf.REFERENCE.name].publish(cdr.encode_reference(
            t, b"", (0.0, 0.1, 0.2), (0,) * 3, (0,) * 3, (0,) * 3, b"test"))
        self.pubs[itf.ATTITUDE.name].publish(cdr.encode_attitude(t, b"body", q, i))
        self.pubs[itf.TORQUE.name].publish(cdr.encode_torque(t, b"body", i, tau, i % 2 == 1,
                                                             False))
        return (cdr.AttitudeSample(t, "body", q, i, False),
                cdr.TorqueSample(t, "body", i, tau, i % 2 == 1, False))

    def close(self) -> None:
        self.node.destroy_node()
        import rclpy

        rclpy.shutdown(context=self.context)


async def foxglove_client(port: int, topics: tuple[str, ...], want: int,
                          publish: Any) -> tuple[dict[str, Any], dict[str, list[bytes]]]:
    """Subscribe to ``topics`` over the Foxglove WebSocket protocol; collect ``want``
    payloads of each while calling ``publish()`` every 50 ms. (advertised channels,
    payloads)."""
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        channels: dict[str, Any] = {}
        got: dict[str, list[bytes]] = {t: [] for t in topics}
        subs: dict[int, str] = {}
        end = time.monotonic() + 30
        while any(len(v) < want for v in got.values()):
            assert time.monotonic() < end, f"got {({t: len(v) for t, v in got.items()})}"
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.05)
            except TimeoutError:
                publish()
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
                    new = [t for t in topics if t in channels and t not in subs.values()]
                    if new:
                        first = len(subs)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": first + k, "channelId": channels[t]["id"]}
                            for k, t in enumerate(new)]}))
                        subs.update({first + k: t for k, t in enumerate(new)})
                continue
            opcode, sub_id, _log_time = struct.unpack_from("<BIQ", frame)
            if opcode == 1 and sub_id in subs:
                got[subs[sub_id]].append(bytes(frame[13:]))
        return channels, got


def test_foxglove_serves_the_topics_decodable_with_the_projects_codec(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    from attitude_log.schema import message_definition_text
    from attitude_view.foxglove_server import FRAME_TOPIC

    port = free_port()
    cmd = [sys.executable, "-m", "attitude_view.foxglove_server", "--ros-args", "-p",
           f"port:={port}", "-p", "queue_depth:=50"]
    with process(cmd, ros_env, tmp_path / "foxglove.log") as proc:
        wait_for_line(tmp_path / "foxglove.log", r"foxglove: ws://127\.0\.0\.1:\d+", proc)
        pub = RawPublisher()
        sent: dict[str, dict[int, Any]] = {itf.ATTITUDE.name: {}, itf.TORQUE.name: {}}
        counter = [0]

        def publish() -> None:
            att, tau = pub.publish(counter[0])
            sent[itf.ATTITUDE.name][att.seq] = att
            sent[itf.TORQUE.name][tau.seq] = tau
            counter[0] += 1

        try:
            channels, got = asyncio.run(foxglove_client(
                port, (itf.ATTITUDE.name, itf.TORQUE.name, FRAME_TOPIC), 5, publish))
        finally:
            pub.close()
    for spec in (itf.ATTITUDE, itf.TORQUE, itf.CONTROLLER_STATE, itf.LINK_HEALTH):
        c = channels[spec.name]
        assert (c["encoding"], c["schemaEncoding"]) == ("cdr", "ros2msg")
        assert c["schemaName"] == spec.type
        assert c["schema"] == message_definition_text(spec.type)   # what the MCAP holds
    assert channels[FRAME_TOPIC]["schemaName"] == "foxglove.FrameTransform"
    for payload in got[itf.ATTITUDE.name]:
        sample = cdr.decode_attitude(payload)
        assert sample == sent[itf.ATTITUDE.name][sample.seq]       # bit for bit
    for payload in got[itf.TORQUE.name]:
        sample = cdr.decode_torque(payload)
        assert sample == sent[itf.TORQUE.name][sample.seq]
    assert len(got[FRAME_TOPIC]) >= 5


# ----------------------------------------------------------------------------- source
VIEWER = [sys.executable, "-m", "attitude_view.viewer_node", "--ros-args", "-p", "mode:=none"]


def publish_until(pub: RawPublisher, log: Path, pattern: str, proc: subprocess.Popen[str],
                  start: int = 0, timeout_s: float = 60.0) -> int:
    """Publish a sample every 5 ms until ``pattern`` is in ``log``; the next index."""
    end = time.monotonic() + timeout_s
    i = start
    while not re.search(pattern, log.read_text(encoding="utf-8", errors="replace")):
        assert proc.poll() is None, f"exited {proc.returncode}:\n{log.read_text()}"
        assert time.monotonic() < end, f"no {pattern!r}:\n{log.read_text()}"
        pub.publish(i)
        i += 1
        time.sleep(0.005)
    return i


def publish_for(pub: RawPublisher, duration_s: float, start: int) -> int:
    """Publish a sample every 5 ms for ``duration_s`` [s]; the next index."""
    end = time.monotonic() + duration_s
    i = start
    while time.monotonic() < end:
        pub.publish(i)
        i += 1
        time.sleep(0.005)
    return i


def shown_of(log: Path, topic: str) -> int:
    """How many samples of ``topic`` the viewer's last line says it showed."""
    m = re.search(r"viewer: shown (\{[^}]*\})", log.read_text())
    assert m, log.read_text()
    return int(re.search(rf"'{re.escape(topic)}': (\d+)", m.group(1)).group(1)) \
        if topic in m.group(1) else 0


def test_the_viewer_reads_the_recorders_feed_and_adds_no_reader_to_the_loop(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    """With a recorder running, the viewer (source auto) settles on the display feed: its
    subscriptions are the /display/ copies only, so the loop's writers keep exactly one
    reader (the recorder), and it shows samples that came through the feed."""
    rec_log, view_log = tmp_path / "recorder.log", tmp_path / "viewer.log"
    recorder = [sys.executable, "-m", "attitude_log.recorder_node", "--ros-args", "-p",
                f"output_dir:={tmp_path / 'bag'}"]
    with process(recorder, ros_env, rec_log) as rec, process(VIEWER, ros_env, view_log) as view:
        pub = RawPublisher()
        try:
            wait_for_line(rec_log, "recorder ready", rec)
            i = publish_until(pub, view_log, "reading the recorder's display feed", view)
            last = itf.display_topic(itf.LINK_HEALTH).name   # the viewer's last data reader
            end = time.monotonic() + 30
            while last not in (subs := node_topics(pub.node, "viewer", publishers=False)):
                assert time.monotonic() < end, subs
                i = publish_for(pub, 0.05, i)
            assert {t for t in subs if not t.startswith(itf.DISPLAY_PREFIX)} == \
                {itf.START.name}, subs
            while pub.pubs[itf.TORQUE.name].get_subscription_count() < 1:   # the recorder
                assert time.monotonic() < end, rec_log.read_text()
                i = publish_for(pub, 0.05, i)
            publish_for(pub, 1.0, i)
            for name in (itf.ATTITUDE.name, itf.TORQUE.name):
                assert pub.pubs[name].get_subscription_count() == 1   # the recorder only
        finally:
            pub.close()
        view.send_signal(signal.SIGINT)
        assert view.wait(timeout=30) == 0, view_log.read_text()
    assert "from auto" in view_log.read_text()
    assert shown_of(view_log, itf.ATTITUDE.name) > 0, view_log.read_text()
    assert shown_of(view_log, itf.TORQUE.name) > 0, view_log.read_text()


def test_without_a_recorder_the_viewer_reads_the_stacks_topics(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    """No recorder, so no feed: AUTO_GRACE_S after the stack's topics appear, the viewer
    (source auto) says so and subscribes to them directly, and shows their samples."""
    view_log = tmp_path / "viewer.log"
    with process(VIEWER, ros_env, view_log) as view:
        pub = RawPublisher()
        try:
            i = publish_until(pub, view_log, "reading them directly", view)
            end = time.monotonic() + 30
            while pub.pubs[itf.TORQUE.name].get_subscription_count() < 1:
                assert time.monotonic() < end, view_log.read_text()
                i = publish_for(pub, 0.05, i)
            publish_for(pub, 1.0, i)
        finally:
            pub.close()
        view.send_signal(signal.SIGINT)
        assert view.wait(timeout=30) == 0, view_log.read_text()
    assert shown_of(view_log, itf.ATTITUDE.name) > 0, view_log.read_text()
    assert shown_of(view_log, itf.TORQUE.name) > 0, view_log.read_text()


# ----------------------------------------------------------------------------- bad input
def test_viewer_names_an_unknown_topic_and_a_port_in_use(ros_env: dict[str, str]) -> None:
    base = [sys.executable, "-m", "attitude_view.viewer_node", "--ros-args"]
    bad = subprocess.run([*base, "-p", "topics:=[/attitude,/nope]"], env=ros_env,
                         capture_output=True, text=True, timeout=60, check=False)
    assert bad.returncode == 2
    assert "invalid parameter topics: unknown topic '/nope'" in bad.stderr
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        busy = subprocess.run([*base, "-p", f"web_port:={port}", "-p",
                               f"grpc_port:={free_port()}"], env=ros_env,
                              capture_output=True, text=True, timeout=60, check=False)
    assert busy.returncode == 11   # a port in use (docs/cli.md)
    assert f"web_port: port {port} on 127.0.0.1 is in use" in busy.stderr


def test_launcher_names_the_flag_of_a_port_in_use(ros_env: dict[str, str],
                                                  tmp_path: Path) -> None:
    out = tmp_path / "run"
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        for flags, named in ((["--view", "--view-web-port", str(port)], "--view-web-port"),
                             (["--foxglove", str(port)], "--foxglove")):
            proc = subprocess.run(
                [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--duration-s",
                 "1", "--out", str(out), "--quiet", *flags], env=ros_env, capture_output=True,
                text=True, timeout=60, check=False)
            assert proc.returncode == 11   # a port in use, as the viewer's (docs/cli.md)
            assert f"{named}: port {port} on 127.0.0.1 is in use" in proc.stderr
            assert not out.exists()          # refused before the run started


def test_a_killed_viewer_never_fails_the_run_nor_touches_its_log(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    import psutil

    from attitude_log.columns import log_info

    out, log = tmp_path / "run", tmp_path / "launcher.log"
    duration_s = 20.0   # lockstep: 1.5-4 s of wall time here; the kill comes ~0.2 s in
    cmd = [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--duration-s",
           str(duration_s),
           "--no-report", "--out", str(out), "--view", "--view-grpc-port", str(free_port()),
           "--view-web-port", str(free_port())]
    with process(cmd, ros_env, log) as launcher:
        wait_for_line(log, r"live view: http://\S+", launcher)
        viewer = None
        while viewer is None:
            assert launcher.poll() is None, log.read_text()
            viewer = next((p for p in psutil.Process(launcher.pid).children()
                           if "attitude_view.viewer_node" in " ".join(p.cmdline())), None)
        # a recording run's viewer reads the recorder's feed, not the loop's topics
        wait_for_line(out / "logs" / "viewer.log", r"viewer ready: .* from recorder", launcher)
        wait_for_line(log, r"attitude-stack: paper", launcher)   # the run has started
        web_server = viewer.children(recursive=True)  # the web page's server
        assert web_server, "the viewer started no web page server"
        viewer.kill()
        plant_log = (out / "logs" / "plant.log").read_text()
        assert "lockstep run complete" not in plant_log      # killed mid-run
        assert launcher.wait(timeout=120) == 0, log.read_text()
    assert "run complete" in log.read_text()
    assert "the live view's viewer ended with code -9" in log.read_text()
    # nothing of the killed viewer outlives it (the web server dies with its parent)
    _gone, alive = psutil.wait_procs(web_server, timeout=10)
    assert not alive, [p.cmdline() for p in alive]
    summary = log_info(out / "bag")
    assert summary.complete, summary.problem
    steps = round(duration_s * 100)
    for topic in (itf.ATTITUDE.name, itf.TORQUE.name, itf.CONTROLLER_STATE.name):
        assert summary.topics[topic].count == steps + 1, (topic, summary.topics[topic].count)


# ----------------------------------------------------------------------------- browser
class Cdp:
    """A small Chrome DevTools protocol client over one browser-level WebSocket (flat
    sessions: page commands carry their sessionId)."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.n = 0

    async def call(self, method: str, session: str | None = None, **params: Any) -> Any:
        self.n += 1
        msg: dict[str, Any] = {"id": self.n, "method": method, "params": params}
        if session is not None:
            msg["sessionId"] = session
        await self.ws.send(json.dumps(msg))
        while True:
            reply = json.loads(await asyncio.wait_for(self.ws.recv(), 60))
            if reply.get("id") == self.n:
                if "error" in reply:
                    raise AssertionError(f"{method}: {reply['error']}")
                return reply["result"]

    async def evaluate(self, session: str, expression: str) -> Any:
        r = await self.call("Runtime.evaluate", session, expression=expression,
                            returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise AssertionError(f"{expression[:60]}: {r['exceptionDetails']}")
        return r["result"].get("value")


# a viewer method's bytes (a Uint8Array, or a promise of one) as base64
BYTES_OF = """(async () => {{ const v = await Promise.resolve(window._handle.{}());
  const u = v instanceof Uint8Array ? v : new Uint8Array(v); let s = '';
  for (let i = 0; i < u.length; i += 32768)
    s += String.fromCharCode.apply(null, u.subarray(i, i + 32768));
  return btoa(s); }})()"""


def recording_rows(rrd: bytes, where: Path) -> dict[str, int]:
    """Temporal rows per entity of an RRD (what the viewer received), read with Rerun's
    own reader."""
    from rerun.chunk import RrdReader

    where.write_bytes(rrd)
    rows: dict[str, int] = {}
    reader = RrdReader(where)
    if not reader.recordings():   # nothing received yet
        return rows
    for chunk in reader.stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


@contextlib.contextmanager
def chromium(profile: Path) -> Iterator[str]:
    """Headless Chromium (900x600: keeps up on software WebGL; 1400x900 fell behind);
    yields its DevTools WebSocket URL."""
    binary = shutil.which("chromium")
    assert binary is not None
    proc = subprocess.Popen(
        [binary, "--headless=new", "--no-sandbox", "--no-first-run", "--remote-debugging-port=0",
         f"--user-data-dir={profile}", "--window-size=900,600", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        active = profile / "DevToolsActivePort"
        end = time.monotonic() + 60
        while not (active.is_file() and len(active.read_text().split()) >= 2):
            assert proc.poll() is None, f"chromium exited with {proc.returncode}"
            assert time.monotonic() < end, "chromium opened no DevTools port within 60 s"
            time.sleep(0.1)
        port, path = active.read_text().split()[:2]
        yield f"ws://127.0.0.1:{port}{path}"
    finally:
        stop_server(proc, timeout_s=10.0)


async def watch_in_browser(devtools: str, url: str, work: Path) -> dict[str, Any]:
    """Open ``url``; wait for the viewer's handle and for every expected entity; sample
    what it received twice, 2 s apart; its state; a screenshot."""
    import websockets

    async with websockets.connect(devtools, max_size=None) as ws:
        cdp = Cdp(ws)
        target = await cdp.call("Target.createTarget", url=url)
        session = (await cdp.call("Target.attachToTarget", targetId=target["targetId"],
                                  flatten=True))["sessionId"]
        end = time.monotonic() + 90
        while True:
            try:   # no execution context yet while the page is still navigating
                if await cdp.evaluate(session, "typeof window._handle") == "object":
                    break
            except AssertionError as exc:
                if "execution context" not in str(exc):
                    raise
            assert time.monotonic() < end, "the page never exposed window._handle"
            await asyncio.sleep(0.25)
        first: dict[str, int] = {}
        problem = ""
        while not all(first.get(e, 0) > 0 for e in VIEW_ENTITIES):
            assert time.monotonic() < end, f"entities received so far: {first} {problem}"
            await asyncio.sleep(1.0)
            try:   # the viewer may refuse while it has no recording open yet
                first = recording_rows(base64.b64decode(await cdp.evaluate(
                    session, BYTES_OF.format("save_recording"))), work / "first.rrd")
            except AssertionError as exc:
                problem = f"(last refusal: {exc})"
                print(f"save_recording refused: {str(exc)[:300]}")
        await asyncio.sleep(2.0)
        second = recording_rows(base64.b64decode(await cdp.evaluate(
            session, BYTES_OF.format("save_recording"))), work / "second.rrd")
        state = base64.b64decode(await cdp.evaluate(session, BYTES_OF.format("viewer_state")))
        shot = base64.b64decode((await cdp.call("Page.captureScreenshot", session,
                                                format="png"))["data"])
        return {"first": first, "second": second, "state": state, "png": shot}


@pytest.mark.slow
def test_live_view_in_a_real_browser(ros_env: dict[str, str], tmp_path: Path) -> None:
    """The stack with --view on free ports, watched by headless Chromium: the viewer
    receives every expected entity and keeps receiving; the 3D view and the plots are
    there; the screenshot is the running view, not the loading screen."""
    if shutil.which("chromium") is None:
        pytest.skip("Debian chromium is not installed (apt-get install chromium); the "
                    "browser test needs a real browser")
    import matplotlib.image as mpimg

    log = tmp_path / "launcher.log"
    # long enough that the run is still flying when the browser has seen what it needs,
    # however slow the host is that hour (a 25 s run had ended once, under load, and the
    # SIGINT then met the held view, exit 0); the SIGINT ends it early either way
    cmd = [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--mode",
           "realtime", "--duration-s", "300", "--no-report", "--out", str(tmp_path / "run"),
           "--view", "--view-grpc-port", str(free_port()), "--view-web-port", str(free_port())]
    with process(cmd, ros_env, log) as launcher:
        url = wait_for_line(log, r"live view: (http://\S+)", launcher).group(1)
        assert url.startswith("http://127.0.0.1:")
        with chromium(tmp_path / "profile") as devtools:
            seen = asyncio.run(watch_in_browser(devtools, url, tmp_path))
        launcher.send_signal(signal.SIGINT)      # enough seen: stop the run cleanly
        assert launcher.wait(timeout=60) == 130, log.read_text()   # interrupted
    for entity in VIEW_ENTITIES:
        assert seen["second"][entity] > seen["first"][entity], (entity, seen)
    assert b"3D" in seen["state"]                           # the 3D view's class
    assert seen["state"].count(b"TimeSeries") >= 6          # e, log|e|, e_f, theta, tau, status
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / ".gitignore").write_text("*\n")
    shot = ARTIFACTS / "live_view.png"
    shot.write_bytes(seen["png"])
    print(f"live view screenshot: {shot}")
    pixels = (mpimg.imread(shot)[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
    colors = len(np.unique(pixels, axis=0))
    assert colors > 500, f"{shot} looks like the loading screen ({colors} colors; it has 2)"
