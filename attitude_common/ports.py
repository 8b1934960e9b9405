"""A free port on this host: the one helper every launcher, server, test and bench uses."""

from __future__ import annotations

import socket

__all__ = ["free_port"]


def free_port(host: str = "127.0.0.1", kind: str = "tcp") -> int:
    """A port on ``host`` that nothing holds right now (the OS's pick; a race with another
    process binding it before the caller remains possible, as with any such helper).

    Parameters
    ----------
    host : str
        Address to bind (IPv4 or IPv6).
    kind : str
        ``"tcp"`` (servers: the live view, Foxglove) or ``"udp"`` (the HIL link).

    Returns
    -------
    int
        The port number.
    """
    if kind not in ("tcp", "udp"):
        raise ValueError(f"kind: {kind!r} is not 'tcp' or 'udp'")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
