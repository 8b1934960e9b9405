"""The project's layers, defined once: the order of the packages (a package imports only
those before it) and the modules that never reach ROS.

``test/unit/test_layering.py`` enforces both from the source; the README's layout table and
``docs/architecture.md``'s layer table are checked against ``LAYERS`` by the same test.
"""

from __future__ import annotations

__all__ = ["LAYERS", "RCLPY_FREE", "ROS_PACKAGES"]

#: bottom layer first: a package may import those before it, never those after it
LAYERS: tuple[str, ...] = ("attitude_common", "attitude_ctrl", "sim_plant", "attitude_hil",
                           "attitude_log", "launch_scripts", "attitude_campaign",
                           "attitude_view")

#: what must run without ROS (the algorithms, their bookkeeping, the campaigns: a Dask worker
#: never imports rclpy): no rclpy and no rosidl message package, directly or through a
#: project module, lazy imports included. A name is a module, or a package (all its modules)
RCLPY_FREE: tuple[str, ...] = (
    "attitude_common.answers", "attitude_common.domains", "attitude_common.interfaces",
    "attitude_common.lockstep", "attitude_common.mrp", "attitude_common.params",
    "attitude_common.kernel", "attitude_common.layers", "attitude_common.checkpoint",
    "attitude_ctrl.controller", "attitude_ctrl.reference", "attitude_ctrl.metrics",
    "attitude_ctrl.laws", "attitude_ctrl.host_kernels", "attitude_ctrl.law_kernels",
    "attitude_ctrl.paper_law", "attitude_ctrl.mrp_feedback", "attitude_ctrl.filtered_pd",
    "attitude_ctrl.registry", "attitude_ctrl.node_params", "attitude_ctrl.node_checkpoint",
    "sim_plant.dynamics", "sim_plant.plant", "sim_plant.loop", "sim_plant.closed_loop",
    "attitude_hil.protocol", "attitude_hil.link_clock", "attitude_hil.session",
    "attitude_log.ledger",
    "attitude_log.recorder_params", "launch_scripts.config", "launch_scripts.scenario",
    "launch_scripts.supervision",
    "attitude_campaign",
)

#: the packages that are ROS: rclpy and the rosidl message packages the project uses
ROS_PACKAGES: tuple[str, ...] = ("rclpy", "msg_defs", "std_msgs", "rosgraph_msgs",
                                 "builtin_interfaces", "geometry_msgs")
