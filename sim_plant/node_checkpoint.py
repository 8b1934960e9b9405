"""The plant node's checkpoint record (``plant_node``'s ``checkpoint_path``): what it writes
before every sample goes out (lockstep) or after every tick (realtime), and what a
restarted plant goes on from. Here, without rclpy, so that the launcher and the tests read
it (``attitude_common.checkpoint``) with no ROS at all."""

from __future__ import annotations

from typing import Any, NamedTuple

__all__ = ["PlantCheckpoint"]


class PlantCheckpoint(NamedTuple):
    """The plant node's whole state at one sample (written as a plain tuple in this field
    order; read back by name)."""

    plant: tuple[Any, ...]     #: ``RigidBodyPlant.checkpoint()``: state, t, noise RNG, sample
    loop: tuple[Any, ...]      #: ``LoopExecutive.checkpoint()``: k, times, hold, delay line
    ledger: tuple[Any, ...]    #: ``AnswerLedger.checkpoint()``: answerable samples, counts
    n_refused: int             #: torques refused as malformed or non-finite
    n_mismatched: int          #: answers under the waited seq with another stamp
    n_clock_retries: int       #: first ticks announced again
    next_tick_ns: int          #: ``ClockTicks``: the stamp of the next /clock tick [ns]
