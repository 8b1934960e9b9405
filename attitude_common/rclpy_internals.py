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
