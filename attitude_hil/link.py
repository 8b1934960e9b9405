"""HIL link transports: UDP datagrams, serial lines (pyserial), and a pty for the emulator.

Pure (no rclpy). Every transport hands received data to ``attitude_hil.protocol`` and returns
decoded frames or the reason each candidate was rejected; the caller counts and acts.
A UDP datagram is exactly one frame; a serial line is a byte stream re-framed by
``StreamDeframer``.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import tty
from pathlib import Path

from attitude_hil.protocol import Frame, ProtocolError, StreamDeframer, decode

MAX_DATAGRAM = 2048  # [bytes] bigger than any valid frame, so oversized frames are seen whole


class LinkError(RuntimeError):
    """The link could not be opened or failed while running."""


class Link:
    """Common interface: ``send(frame)``, ``recv(timeout_s)`` -> frames or errors."""

    def fileno(self) -> int:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def recv(self, timeout_s: float) -> list[Frame | ProtocolError]:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def pending(self) -> bool:
        """True when received data waits to be read (the device is not silent)."""
        return self._wait(0.0)

    def _wait(self, timeout_s: float) -> bool:
        try:
            r, _, _ = select.select([self.fileno()], [], [], max(timeout_s, 0.0))
        except (OSError, ValueError):
            return False
        return bool(r)


class UdpLink(Link):
    """One UDP socket bound to ``bind``; frames go to ``peer``. Loopback in tests."""

    def __init__(self, key: bytes, bind: tuple[str, int], peer: tuple[str, int]) -> None:
        self.key = key
        self.peer = peer
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"cannot bind UDP {bind[0]}:{bind[1]}: {exc}") from None
        self.sock.setblocking(False)
        self.send_errors = 0

    @property
    def local_port(self) -> int:
        return int(self.sock.getsockname()[1])

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.peer)
        except OSError:  # peer not up yet (ICMP refused) or buffer full: a lost frame
            self.send_errors += 1

    def recv(self, timeout_s: float) -> list[Frame | ProtocolError]:
        out: list[Frame | ProtocolError] = []
        if not self._wait(timeout_s):
            return out
        while True:
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # e.g. ICMP port unreachable reported on a later call
                continue
            try:
                out.append(decode(self.key, data))
            except ProtocolError as exc:
                out.append(exc)

    def close(self) -> None:
        self.sock.close()


class _StreamLink(Link):
    """A byte stream re-framed by StreamDeframer."""

    def __init__(self, key: bytes) -> None:
        self.deframer = StreamDeframer(key)
        self.send_errors = 0

    def _read(self) -> bytes:
        raise NotImplementedError

    def recv(self, timeout_s: float) -> list[Frame | ProtocolError]:
        if not self._wait(timeout_s):
            return []
        data = self._read()
        return self.deframer.feed(data) if data else []


class SerialLink(_StreamLink):
    """A serial device opened with pyserial (a real UART, a USB adapter, a pty)."""

    def __init__(self, key: bytes, device: str, baudrate: int = 115200, bytesize: int = 8,
                 parity: str = "N", stopbits: float = 1.0) -> None:
        import serial

        super().__init__(key)
        try:
            self.port = serial.Serial(device, baudrate=baudrate, bytesize=bytesize,
                                      parity=parity, stopbits=stopbits, timeout=0,
                                      write_timeout=0.05, exclusive=True)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise LinkError(f"cannot open serial device {device!r}: {exc}") from None
        self.port.reset_input_buffer()
        self._serial = serial

    def fileno(self) -> int:
        return self.port.fileno()

    def _read(self) -> bytes:
        try:
            return bytes(self.port.read(4096))
        except self._serial.SerialException as exc:
            raise LinkError(f"serial read failed: {exc}") from None

    def send(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except (self._serial.SerialTimeoutException, self._serial.SerialException, OSError):
            self.send_errors += 1

    def close(self) -> None:
        self.port.close()


class PtyLink(_StreamLink):
    """The device end of a pseudo-terminal pair (emulator side; os.openpty).

    The slave's name is published as a symlink at ``link_path`` for the bridge to open
    with pyserial. The slave is set raw (no echo, no line discipline) and kept open here so
    the pair survives the bridge closing and reopening it. Writes never block: with nobody
    reading, a full pty buffer drops the frame (counted), as a UART with no receiver would.
    """

    def __init__(self, key: bytes, link_path: str | Path) -> None:
        super().__init__(key)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.link_path = Path(link_path)
        with contextlib.suppress(FileNotFoundError):
            self.link_path.unlink()
        tmp = self.link_path.with_name(self.link_path.name + ".tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(os.ttyname(self.slave), tmp)
        tmp.replace(self.link_path)  # atomic: the bridge never sees a half-made link

    def fileno(self) -> int:
        return self.master

    def _read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # EIO while no process holds the slave side
            return b""

    def send(self, data: bytes) -> None:
        try:
            n = os.write(self.master, data)
            if n != len(data):
                self.send_errors += 1
        except (BlockingIOError, InterruptedError, OSError):
            self.send_errors += 1

    def close(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.link_path.unlink()
        os.close(self.master)
        os.close(self.slave)
