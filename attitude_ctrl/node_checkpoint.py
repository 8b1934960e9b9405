"""The controller node's checkpoint record (``controller_node``'s ``checkpoint_path``): what
it writes after every answer and what a restarted node goes on from. Here, without rclpy,
so that the launcher and the tests read a checkpoint (``attitude_common.checkpoint``) with
no ROS at all."""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["NodeCheckpoint", "ReferenceCheckpoint"]


class NodeCheckpoint(NamedTuple):
    """What the node writes after every answer (``checkpoint_path``) and a restarted node
    goes on from: the host's and the law's state, the answered sample, the status schedule
    and the answer's own bytes (sent again on restore: the plant may not have had them)."""

    law: str                  #: the ``law`` parameter: a checkpoint of another law is refused
    core: tuple               #: ``HostedController.checkpoint()``
    stamp_ns: int             #: the answered sample's stamp [ns]
    seq: int                  #: ... and its seq
    next_status_ns: int | None  #: stamp from which the next /controller/status is due [ns]
    input_shadowed: bool      #: the input stage's set, as last logged
    torque: bytes             #: the answer: TorqueCommand as CDR
    state: bytes              #: ... and its ControllerState


class ReferenceCheckpoint(NamedTuple):
    """The reference node's (lockstep): its ``LeadSchedule`` before a tick's references go
    out; a restarted node goes on from it and sends that tick's references again (the
    recorder writes them once)."""

    next_k: int                 #: the first sample index not yet published
    last_tick_ns: int | None    #: the last tick handled [ns]
