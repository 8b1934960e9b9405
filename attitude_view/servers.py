"""Rerun sinks for the live view: a bounded gRPC server and the web viewer, bound to one host.

Why not ``rr.serve_grpc()`` + ``rr.serve_web_viewer()`` as they are: in rerun-sdk 0.41 both
listen on 0.0.0.0 and neither takes a host. ``rr.GrpcServerSink`` is the server
``serve_grpc`` starts, with a ``bind_ip``; the web viewer (static HTML + wasm from the
wheel) is served by the wheel's own ``rerun`` binary (``rerun --serve-web --bind HOST
--web-viewer-port PORT <grpc url>``: with a URL it hosts only the web page), a child of the
calling process that dies with it. The page connects the browser to the gRPC server
directly, so both listen on the same host.

Neither server reports a port in use (Rerun logs an error and carries on), so
``check_port_free`` is asked first; ``ViewError`` names the flag or parameter.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
import socket
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

from attitude_common.cli import Exit
from attitude_common.ports import free_port

DEFAULT_HOST = "127.0.0.1"
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
DEFAULT_MEMORY_LIMIT_MB = 256
MODES = ("web", "native", "none")
LISTEN_TIMEOUT_S = 10.0     # the web viewer process must listen within this [s]
_PR_SET_PDEATHSIG = 1


class ViewError(RuntimeError):
    """A live-view server cannot start (port in use, no display, no rerun binary); the
    message names the flag or parameter."""

    exit_code = Exit.USAGE


class PortInUseError(ViewError):
    """A server's port cannot be bound; the message names the flag or parameter."""

    exit_code = Exit.PORT_IN_USE


def add_server_arguments(p: argparse.ArgumentParser, modes: Sequence[str],
                         defaults: bool, old_rate: str, rate: float) -> None:
    """The live view's server flags (docs/cli.md), shared by ``attitude-view`` and
    ``attitude-log view``: ``--view``, ``--view-host``, ``--view-grpc-port``,
    ``--view-web-port``, ``--view-memory-mb``, ``--view-rate-hz``, each with its old
    spelling (``old_rate``: this tool's old name of the display rate, whose default is
    ``rate`` [Hz]) for one release.
    ``defaults``: give argparse the defaults (else None: the node's parameters decide)."""
    from attitude_common.cli import add_renamed
    from attitude_view.scene import MAX_DISPLAY_RATE_HZ

    def d(value: Any) -> Any:
        return value if defaults else None

    add_renamed(p, "--view", "--mode", choices=tuple(modes), default=d("web"),
                help="web: print the URL of the web viewer; native: a native window (needs "
                "a display)" + ("; none: only the gRPC server" if "none" in modes else "")
                + ("" if defaults else " (default web)"))
    add_renamed(p, "--view-host", "--host", default=d(DEFAULT_HOST), metavar="HOST",
                help="address both servers bind" + ("" if defaults else
                                                    f" (default {DEFAULT_HOST})"))
    add_renamed(p, "--view-grpc-port", "--grpc-port", type=int, default=d(DEFAULT_GRPC_PORT),
                metavar="PORT", help="Rerun gRPC port" + ("" if defaults else
                                                          f" (default {DEFAULT_GRPC_PORT})"))
    add_renamed(p, "--view-web-port", "--web-port", type=int, default=d(DEFAULT_WEB_PORT),
                metavar="PORT", help="web viewer port" + ("" if defaults else
                                                          f" (default {DEFAULT_WEB_PORT})"))
    add_renamed(p, "--view-memory-mb", "--memory-limit-mb", type=int,
                default=d(DEFAULT_MEMORY_LIMIT_MB), metavar="MB",
                help="history the gRPC server keeps for late viewers [MB]"
                + ("" if defaults else f" (default {DEFAULT_MEMORY_LIMIT_MB})"))
    add_renamed(p, "--view-rate-hz", old_rate, type=float, default=d(rate), metavar="HZ",
                help=f"most updates per topic per second [Hz], at most "
                f"{MAX_DISPLAY_RATE_HZ:g}" + ("" if defaults else f" (default {rate:g})"))


def check_port_free(host: str, port: int, what: str) -> None:
    """ViewError naming ``what`` (a flag or parameter) if TCP ``port`` on ``host`` cannot
    be bound now. Port 0 (the OS picks) always passes."""
    if not 0 <= port <= 65535:
        raise ViewError(f"{what}: port {port} is not in 0..65535")
    if port == 0:
        return
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the servers bind
        try:
            s.bind((host, port))
        except OSError as exc:
            raise PortInUseError(f"{what}: port {port} on {host} is in use or cannot be bound "
                            f"({exc.strerror}); pick another port") from None


def web_url(host: str, web_port: int, grpc_url: str) -> str:
    """The web viewer's address, opening ``grpc_url``."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    return f"http://{shown}:{web_port}/?url={quote(grpc_url, safe='')}"


def _die_with_parent() -> None:
    """preexec_fn: the child gets SIGTERM when the process that started it dies (Linux)."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def rerun_binary() -> str:
    """The viewer executable of the installed rerun-sdk wheel, itself: not the ``rerun``
    console script, a Python wrapper that runs it as a child, so that the child would
    outlive a killed wrapper (``_die_with_parent`` reaches one generation only)."""
    override = os.environ.get("RERUN_CLI_PATH")  # as the wrapper honours it
    if override:
        return override
    try:
        import rerun_cli
    except ImportError as exc:
        raise ViewError("view: the rerun executable (rerun-sdk wheel) is not installed") \
            from exc
    found = Path(rerun_cli.__file__).with_name("rerun")
    if not found.is_file():
        raise ViewError(f"view: the rerun executable is missing from the wheel ({found})")
    return str(found)


def _wait_listening(host: str, port: int, proc: subprocess.Popen[bytes], what: str) -> None:
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    end = time.monotonic() + LISTEN_TIMEOUT_S
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise ViewError(f"{what}: the web viewer server exited with code {proc.returncode}"
                            f" (port {port} on {host} in use?)")
        try:
            with socket.create_connection((shown, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise ViewError(f"{what}: the web viewer did not listen on {host}:{port} within "
                    f"{LISTEN_TIMEOUT_S:g} s")


def stop_server(proc: subprocess.Popen[Any], timeout_s: float = 3.0) -> None:
    """SIGTERM a server process if it still runs, SIGKILL it when it has not exited
    ``timeout_s`` [s] later, and reap it."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@dataclass
class RerunView:
    """The sinks of one view: where to look (``url``) and the web page's server process."""

    mode: str
    url: str
    grpc_url: str = ""
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def close(self) -> None:
        """Stop the web page server (the gRPC server stops with the recording)."""
        for p in self.procs:
            stop_server(p, timeout_s=3.0)


def start_rerun(recording: Any, *, mode: str = "web", host: str = DEFAULT_HOST,
                grpc_port: int = DEFAULT_GRPC_PORT, web_port: int = DEFAULT_WEB_PORT,
                memory_limit_mb: int = DEFAULT_MEMORY_LIMIT_MB,
                blueprint: Any = None, flags: tuple[str, str] = ("grpc_port", "web_port"),
                ) -> RerunView:
    """Give ``recording`` (an ``rr.RecordingStream``) its sinks.

    Parameters
    ----------
    recording : rerun.RecordingStream
        The stream the scene logs into.
    mode : str
        ``web``: gRPC server + web page on ``host``; ``native``: spawn the native viewer
        (needs a display) and stream to it; ``none``: keep the data in memory (tests).
    host : str
        Address both servers bind (``127.0.0.1`` by default: this machine only).
    grpc_port, web_port : int
        TCP ports [-] of the gRPC server and the web page (0: the OS picks the gRPC port).
    memory_limit_mb : int
        History the gRPC server keeps for late viewers [MB]; the oldest is dropped beyond.
    blueprint : rerun.blueprint.Blueprint or None
        Default layout sent with the stream.
    flags : (str, str)
        How the caller names the two ports in errors (flags or parameters).

    Returns
    -------
    RerunView
        ``url`` to print: the web page (``web``) or the gRPC address (``native``).
    """
    import rerun as rr

    if mode not in MODES:
        raise ViewError(f"view: mode {mode!r} is not one of {', '.join(MODES)}")
    if memory_limit_mb < 1:
        raise ViewError(f"memory limit: {memory_limit_mb} MB must be at least 1 MB")
    if mode == "none":
        recording.memory_recording()
        if blueprint is not None:
            recording.send_blueprint(blueprint)
        return RerunView(mode, "")
    if mode == "native":
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ViewError("--view native: no display here (DISPLAY and WAYLAND_DISPLAY are "
                            "unset); use --view web and open the printed URL")
        check_port_free(DEFAULT_HOST, grpc_port, flags[0])
        recording.spawn(port=grpc_port, memory_limit=f"{memory_limit_mb}MB",
                        default_blueprint=blueprint)
        return RerunView(mode, f"rerun+http://127.0.0.1:{grpc_port}/proxy (native viewer)")
    check_port_free(host, grpc_port, flags[0])
    check_port_free(host, web_port, flags[1])
    if grpc_port == 0:
        grpc_port = free_port(host)
    sink = rr.GrpcServerSink(bind_ip=host, port=grpc_port,
                             server_memory_limit=f"{memory_limit_mb}MB")
    recording.set_sinks(sink)
    if blueprint is not None:
        recording.send_blueprint(blueprint)
    grpc_url = sink.uri.replace("0.0.0.0", "127.0.0.1")
    env = dict(os.environ, RERUN_ANALYTICS="0")
    proc = subprocess.Popen(
        [rerun_binary(), "--serve-web", "--bind", host, "--web-viewer-port", str(web_port),
         grpc_url], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, env=env, preexec_fn=_die_with_parent)  # noqa: PLW1509
    view = RerunView(mode, web_url(host, web_port, grpc_url), grpc_url, [proc])
    try:
        _wait_listening(host, web_port, proc, flags[1])
    except ViewError:
        view.close()
        raise
    return view
