"""The live view with real components: the viewer and Foxglove processes on real DDS, a real
headless Chromium over its DevTools protocol, a real websockets client.

Costs (2-core machine, measured): browser end to end ~35 s (slow); Foxglove ~6 s; viewer
bad parameters ~4 s; launcher port in use ~2 s; viewer killed mid-run ~15 s.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from attitude_common import cdr
from attitude_common import interfaces as itf

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"   # test/artifacts (gitignored)
VIEW_ENTITIES = ("/world/body", "/world/reference", "/e", "/e_norm", "/e_f", "/theta/hat",
                 "/theta/true", "/tau/cmd", "/counters/controller")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def process(cmd: list[str], env: dict[str, str], log: Path) -> Iterator[subprocess.Popen[str]]:
    """A child process with its output in ``log``, stopped (SIGINT, then SIGKILL) after."""
    with open(log, "w", encoding="utf-8") as out:
        p = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, text=True)
        try:
            yield p
        finally:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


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


# ----------------------------------------------------------------------------- bad input
def test_viewer_names_an_unknown_topic_and_a_port_in_use(ros_env: dict[str, str]) -> None:
    base = [sys.executable, "-m", "attitude_view.viewer_node", "--ros-args"]
    bad = subprocess.run([*base, "-p", "topics:=[/attitude,/nope]"], env=ros_env,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "invalid parameter topics: unknown topic '/nope'" in bad.stderr
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        busy = subprocess.run([*base, "-p", f"web_port:={port}", "-p",
                               f"grpc_port:={free_port()}"], env=ros_env,
                              capture_output=True, text=True, timeout=60)
    assert busy.returncode == 2
    assert f"web_port: port {port} on 127.0.0.1 is in use" in busy.stderr
