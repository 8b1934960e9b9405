"""Every private rclpy API the stack relies on, in one place (Jazzy, rclpy 7.1.6).

rclpy offers no public way to wait on a fixed set of subscriptions without an executor's
per-turn overhead, to tell a subscription's callback signature, or to list the parameter
overrides a node was started with. These accessors are the only code that touches rclpy's
internals; ``test/ros/test_rclpy_internals.py`` exercises each one against the installed rclpy
and fails naming the accessor when an upgrade changes it. Node layer only (imports rclpy).
"""

from __future__ import annotations

from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription

# What a wait or a take raises when a signal shut the context down under it.
RCL_ERRORS: tuple[type[BaseException], ...] = (_rclpy.RCLError, _rclpy.InvalidHandle)


def wait_set(n_subscriptions: int, n_events: int, context: Any, n_services: int = 0) -> Any:
    """A C-level wait set (``rclpy._rclpy_pybind11.WaitSet``) for ``n_subscriptions``
    subscriptions, ``n_services`` services and ``n_events`` QoS events of ``context`` (an
    ``rclpy.Context``); what rclpy's executors build anew every turn."""
    return _rclpy.WaitSet(n_subscriptions, 0, 0, 0, n_services, n_events, context.handle)


def takes_message_info(sub: Subscription) -> bool:
    """True when ``sub``'s callback takes (message, message_info): rclpy decides it from the
    callback's signature at creation and keeps it in a private attribute."""
    return sub._callback_type is Subscription.CallbackType.WithMessageInfo


def parameter_overrides(node: Node) -> dict[str, Any]:
    """The parameters given to ``node`` at start (``--ros-args -p``, params files), declared
    or not: the only way to name an unknown or misspelled one."""
    return dict(node._parameter_overrides)


# -- takes that say which writer sent the message ------------------------------------------
# rclpy's take_message returns the message info without the publisher's GID; rcl has it.
# GidTaker calls rcl_take_serialized_message itself (ctypes, on the subscription's rcl
# handle) for the recorder and the launcher, which must tell the run's own writers from
# anyone else's on the domain. Layouts: rmw/types.h and rcutils/types/uint8_array.h of
# Jazzy (RMW_GID_STORAGE_SIZE 16).
import ctypes  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

GID_SIZE = 16
_RCL_RET_OK = 0
_RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401


class _Allocator(ctypes.Structure):
    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p),
                ("reallocate", ctypes.c_void_p), ("zero_allocate", ctypes.c_void_p),
                ("state", ctypes.c_void_p)]


class _Uint8Array(ctypes.Structure):
    _fields_ = [("buffer", ctypes.POINTER(ctypes.c_uint8)), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Allocator)]


class _Gid(ctypes.Structure):
    _fields_ = [("implementation_identifier", ctypes.c_char_p),
                ("data", ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):
    _fields_ = [("source_timestamp", ctypes.c_int64), ("received_timestamp", ctypes.c_int64),
                ("publication_sequence_number", ctypes.c_uint64),
                ("reception_sequence_number", ctypes.c_uint64),
                ("publisher_gid", _Gid), ("from_intra_process", ctypes.c_bool)]


def _loaded_library(name: str) -> str:
    """The path of ``name`` as this process loaded it (rclpy's own copy), else the venv's."""
    try:
        for line in Path("/proc/self/maps").read_text().splitlines():
            path = line.split()[-1] if line.strip() else ""
            if Path(path).name == name:
                return path
    except OSError:
        pass
    return str(Path(sys.prefix) / "lib" / name)


_LIBS: dict[str, Any] = {}


def _rcl() -> tuple[Any, Any]:
    if not _LIBS:
        rcl = ctypes.CDLL(_loaded_library("librcl.so"))
        rcutils = ctypes.CDLL(_loaded_library("librcutils.so"))
        rcl.rcl_take_serialized_message.argtypes = [
            ctypes.c_void_p, ctypes.POINTER(_Uint8Array), ctypes.POINTER(_MessageInfo),
            ctypes.c_void_p]
        rcl.rcl_take_serialized_message.restype = ctypes.c_int
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [
            ctypes.POINTER(_Uint8Array), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_init.restype = ctypes.c_int
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Uint8Array)]
        rcutils.rcutils_uint8_array_fini.restype = ctypes.c_int
        _LIBS.update(rcl=rcl, rcutils=rcutils)
    return _LIBS["rcl"], _LIBS["rcutils"]


class GidTaker:
    """Takes the CDR bytes of one raw subscription's messages with their writer's GID.

    ``take()`` gives (bytes, info) or None when the queue is empty; ``info`` has the keys of
    rclpy's message info (``source_timestamp``, ``received_timestamp`` [ns],
    ``publication_sequence_number``, ``reception_sequence_number``) and ``publisher_gid``
    (16 bytes, as ``TopicEndpointInfo.endpoint_gid`` gives it). The subscription must
    outlive the taker; ``close()`` frees its buffer.
    """

    def __init__(self, sub: Subscription, capacity: int = 1024) -> None:
        self._rcl, self._rcutils = _rcl()
        self.sub = sub
        self._msg = _Uint8Array()
        self._info = _MessageInfo()
        allocator = self._rcutils.rcutils_get_default_allocator()
        if self._rcutils.rcutils_uint8_array_init(ctypes.byref(self._msg), capacity,
                                                  ctypes.byref(allocator)) != _RCL_RET_OK:
            raise MemoryError("rcutils_uint8_array_init failed")
        self._open = True

    def take(self) -> tuple[bytes, dict[str, Any]] | None:
        ret = self._rcl.rcl_take_serialized_message(
            self.sub.handle.pointer, ctypes.byref(self._msg), ctypes.byref(self._info), None)
        if ret == _RCL_RET_SUBSCRIPTION_TAKE_FAILED:
            return None
        if ret != _RCL_RET_OK:
            raise _rclpy.RCLError(f"rcl_take_serialized_message failed on "
                                  f"{self.sub.topic_name} (rcl_ret_t {ret})")
        info = self._info
        data = ctypes.string_at(self._msg.buffer, self._msg.buffer_length)
        return data, {"source_timestamp": info.source_timestamp,
                      "received_timestamp": info.received_timestamp,
                      "publication_sequence_number": info.publication_sequence_number,
                      "reception_sequence_number": info.reception_sequence_number,
                      "publisher_gid": bytes(info.publisher_gid.data)}

    def close(self) -> None:
        if self._open:
            self._rcutils.rcutils_uint8_array_fini(ctypes.byref(self._msg))
            self._open = False

    def __del__(self) -> None:
        self.close()
