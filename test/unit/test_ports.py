"""attitude_common.ports: one free-port helper for launchers, servers, tests and benches."""

from __future__ import annotations

import pytest


def test_free_port_binds_tcp_and_udp_and_refuses_other_kinds() -> None:
    import socket

    from attitude_common.ports import free_port

    for kind, sock_type in (("tcp", socket.SOCK_STREAM), ("udp", socket.SOCK_DGRAM)):
        port = free_port(kind=kind)
        with socket.socket(socket.AF_INET, sock_type) as s:
            s.bind(("127.0.0.1", port))    # free: this process can take it
    with pytest.raises(ValueError, match=r"^kind"):
        free_port(kind="sctp")
