"""Live view of the stack: Rerun (web or native viewer) and a Foxglove WebSocket endpoint.

Layer: the top one (may import attitude_common, attitude_log, launch_scripts; nothing below
imports it). ``scene`` is the pure core (decoded samples -> Rerun log calls), ``servers``
starts the Rerun sinks and checks ports, ``viewer_node`` and ``foxglove_server`` are the thin
ROS nodes, ``log_view`` plays a recorded log into the same scene. See docs/live_view.md.
"""
