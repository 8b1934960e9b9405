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
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

from rclpy.executors import ExternalShutdownException  # noqa: E402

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


def publisher_gid(pub: Any) -> bytes:
    """The GID of ``pub``'s writer (16 bytes, as ``TopicEndpointInfo.endpoint_gid`` gives
    it): how a node finds itself in the launcher's list of the run's writers
    (``/stack/run_writers``) after a restart. rclpy has no accessor; rcl gives the rmw
    handle and the loaded rmw implementation the GID."""
    rcl, _rcutils = _rcl()
    if "gid" not in _LIBS:
        for name in ("librmw_implementation.so", "librmw_fastrtps_cpp.so",
                     "librmw_cyclonedds_cpp.so"):
            try:
                lib = ctypes.CDLL(_loaded_library(name))
                fn = lib.rmw_get_gid_for_publisher
            except (OSError, AttributeError):
                continue
            fn.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Gid)]
            fn.restype = ctypes.c_int
            rcl.rcl_publisher_get_rmw_handle.argtypes = [ctypes.c_void_p]
            rcl.rcl_publisher_get_rmw_handle.restype = ctypes.c_void_p
            _LIBS["gid"] = fn
            break
        else:
            raise RuntimeError("no loaded rmw implementation exports rmw_get_gid_for_publisher")
    handle = rcl.rcl_publisher_get_rmw_handle(pub.handle.pointer)
    gid = _Gid()
    if not handle or _LIBS["gid"](handle, ctypes.byref(gid)) != _RCL_RET_OK:
        raise _rclpy.RCLError(f"rmw_get_gid_for_publisher failed on {pub.topic_name}")
    return bytes(gid.data)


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


class LeanSpinner:
    """Wait on a node's subscriptions and run their callbacks, with little Python per turn.

    rclpy's executors rebuild the wait set, enter a context manager per entity and go
    through generators on every turn: measured here at ~0.25 ms of Python per turn, more
    than the DDS round trip itself, and on the lockstep critical path twice per sample.
    This spinner keeps one wait set over a fixed list of subscriptions and the node's
    services (its parameter services: ``ros2 param`` is answered between two samples; no
    timers or guard conditions, the lockstep nodes have none) and drains each ready queue.
    The subscriptions must outlive the spinner. A shutdown (SIGINT, SIGTERM) is seen at the
    next turn, so keep timeouts short.
    """

    def __init__(self, node: Node, subscriptions: Sequence[Any] | None = None,
                 events: bool = False, gids: Sequence[Any] = ()) -> None:
        """``events``: also wait on the subscriptions' QoS event handlers (message lost,
        incompatible QoS) and run their callbacks. ``gids``: raw subscriptions (of
        ``subscriptions``) whose message info also carries the writer's ``publisher_gid``
        (``rclpy_internals.GidTaker``; their callbacks take (bytes, info))."""
        self.context = node.context
        self.subs = list(node.subscriptions if subscriptions is None else subscriptions)
        self.events = [h for s in self.subs for h in s.event_handlers] if events else []
        self.services = list(node.services)
        self._wait_set = wait_set(len(self.subs), len(self.events), self.context,
                                  len(self.services))
        self._with_info = [takes_message_info(s) for s in self.subs]
        self._gid_takers = {id(s): GidTaker(s) for s in gids}

    def spin_once(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` [s]; run every callback that is ready; return how many.

        Raises ExternalShutdownException once the context is shut down."""
        ws = self._wait_set
        ws.clear_entities()
        for sub in self.subs:
            ws.add_subscription(sub.handle)
        for handler in self.events:
            handler.add_to_wait_set(ws)
        for srv in self.services:
            ws.add_service(srv.handle)
        ws.wait(int(timeout_s * 1e9))
        if not self.context.ok():
            raise ExternalShutdownException()
        if self.services:
            self._serve(ws.get_ready_entities("service"))
        ready = ws.get_ready_entities("subscription")
        n = 0
        for handler in self.events:
            if handler.is_ready(ws) and (data := handler.take_data()) is not None:
                handler.callback(data)
        for sub, with_info in zip(self.subs, self._with_info, strict=True):
            if sub.handle.pointer in ready:
                while (taken := self._take(sub)) is not None:
                    if with_info:
                        sub.callback(taken[0], taken[1])
                    else:
                        sub.callback(taken[0])
                    n += 1
        return n

    def _serve(self, ready: Any) -> None:
        """Answer each ready service request (rclpy's executor does the same per request)."""
        for srv in self.services:
            if srv.handle.pointer in ready:
                srv_type: Any = srv.srv_type  # a generated service class: Request, Response
                taken = srv.handle.service_take_request(srv_type.Request)
                if taken is not None and taken[1] is not None:
                    srv.send_response(srv.callback(taken[0], srv_type.Response()), taken[1])

    def _take(self, sub: Any) -> Any:
        """One message or None; a shutdown (a signal) racing the take ends the spin."""
        try:
            taker = self._gid_takers.get(id(sub))
            return sub.handle.take_message(sub.msg_type, sub.raw) if taker is None \
                else taker.take()
        except RuntimeError:
            if not self.context.ok():
                raise ExternalShutdownException() from None
            raise

    def spin(self) -> None:
        """Run until shutdown."""
        while True:
            self.spin_once(0.1)
