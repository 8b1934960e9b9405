"""Cost of the controller's checkpoint (docs/supervision.md) against the node's step.

The controller node writes its checkpoint after every answer (``checkpoint_path``): the
host's and the law's state, the answered sample and the answer's bytes, pickled into the
memory-mapped file's free slot. The budget (issue #31): ≤ 5 % of the node's step.

Measured here, per sample of a real closed loop of the paper's scenario at 100 Hz, in
interleaved rounds so that the machine's drift hits both alike:

- ``answer``: what the node computes for one sample without the middleware: the host's step
  (``HostedController.step``) and the CDR encoding of its TorqueCommand and ControllerState;
- ``checkpoint``: the node's record (``NodeCheckpoint``'s fields) and
  ``CheckpointWriter.write``;
- ``publish``: the node's three DDS publishes of one answer (TorqueCommand, ControllerState
  on /controller/state and, at most every sample, /controller/status), each to a matched
  subscriber of another participant in this process: with ``answer`` that is the node's
  step.

The ratio against ``answer`` alone is an upper bound of the ratio against the node's step.
Run: ``python -m bench.checkpoint_cost [--quick]``.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from attitude_common import cdr
from attitude_common.checkpoint import CheckpointWriter
from attitude_ctrl.paper_law import paper_controller
from attitude_ctrl.reference import PaperTrajectory
from bench.common import Figure, write_result
from sim_plant.plant import RigidBodyPlant

BUDGET = 0.05   # the checkpoint's share of the node's step, at most


def _inputs(n: int) -> list[tuple[int, Any, Any]]:
    """(stamp [ns], measured MRP, reference) of a closed loop of ``n`` samples."""
    traj, plant, ctrl = PaperTrajectory(), RigidBodyPlant(), paper_controller()
    out = []
    for i in range(n):
        stamp = i * 10_000_000
        r, m = traj.sample(stamp * 1e-9), plant.measurement()
        tau, _ = ctrl.step(stamp, m, r)
        out.append((stamp, m, r))
        plant.step(tau, 0.01)
    return out


def run(n: int = 4000, rounds: int = 9) -> dict[str, Any]:
    """Median per-sample costs [µs] of the answer and of the checkpoint over ``rounds``
    interleaved rounds of ``n`` samples, and their ratio."""
    inputs = _inputs(n)
    answer_us: list[float] = []
    ckpt_us: list[float] = []
    clock = time.perf_counter_ns
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            ctrl = paper_controller()
            answers = []
            gc.disable()
            t0 = clock()
            for i, (stamp, m, r) in enumerate(inputs):
                _tau, tel = ctrl.step(stamp, m, r)
                torque = cdr.encode_torque(stamp, b"body", i, tuple(tel.tau_B), False, False)
                state = cdr.encode_state(stamp, b"body", i, tuple(tel.e), tuple(tel.e_f),
                                         tuple(ctrl.p), tuple(tel.tau_B),
                                         tuple(ctrl.theta_hat), ctrl.counters, 0, b"")
                answers.append((stamp, i, torque, state, ctrl.checkpoint()))
            answer_us.append((clock() - t0) * 1e-3 / n)
            gc.enable()
            with CheckpointWriter(Path(tmp) / "controller.ckpt") as w:
                # the core's tuple is taken above; the node takes it the same way, so its
                # cost is counted here too: checkpoint() once more per sample
                ctrl2 = paper_controller()
                gc.disable()
                t0 = clock()
                for stamp, i, torque, state, _core in answers:
                    w.write(("paper", ctrl2.checkpoint(), stamp, i, None, False, torque,
                             state))   # the node's record: NodeCheckpoint's fields
                ckpt_us.append((clock() - t0) * 1e-3 / n)
                gc.enable()
    publish_us = _publish_costs(answers, rounds, min(n, 1000))
    a, c, p = (statistics.median(answer_us), statistics.median(ckpt_us),
               statistics.median(publish_us))
    return {"answer_us": a, "checkpoint_us": c, "publish_us": p, "node_step_us": a + p,
            "ratio": c / (a + p), "ratio_without_dds": c / a, "rounds": rounds,
            "samples": n, "answer_rounds_us": answer_us, "checkpoint_rounds_us": ckpt_us,
            "publish_rounds_us": publish_us}


def _publish_costs(answers: list[tuple], rounds: int, n: int) -> list[float]:
    """Per answer [µs]: the node's three publishes of its bytes (torque, state, status),
    each topic matched by a subscriber on another participant of this process, with the
    stack's QoS; one median per round."""
    import rclpy
    from rclpy.node import Node

    from attitude_common import interfaces as itf
    from attitude_common.ros_util import private_context, qos_profile
    from msg_defs.msg import ControllerState, TorqueCommand

    ctx_pub, ctx_sub = private_context(), private_context()
    pub_node, sub_node = Node("bench_ckpt_pub", context=ctx_pub), \
        Node("bench_ckpt_sub", context=ctx_sub)
    specs = ((itf.TORQUE, TorqueCommand), (itf.CONTROLLER_STATE, ControllerState),
             (itf.CONTROLLER_STATUS, ControllerState))
    pubs = [pub_node.create_publisher(t, s.name, qos_profile(s)) for s, t in specs]
    subs = [sub_node.create_subscription(t, s.name, lambda _m: None, qos_profile(s),
                                         raw=True) for s, t in specs]
    try:
        deadline = time.monotonic() + 20
        while any(p.get_subscription_count() < 1 for p in pubs):
            if time.monotonic() > deadline:
                raise RuntimeError("the bench's publishers were not matched within 20 s")
            time.sleep(0.05)
        out = []
        clock = time.perf_counter_ns
        torque_pub, state_pub, status_pub = pubs
        for _ in range(rounds):
            gc.disable()
            t0 = clock()
            for _stamp, _i, torque, state, _core in answers[:n]:
                torque_pub.publish(torque)
                state_pub.publish(state)
                status_pub.publish(state)
            out.append((clock() - t0) * 1e-3 / n)
            gc.enable()
            time.sleep(0.2)   # the reader drains; its queue (depth 2000) never fills
        return out
    finally:
        del subs
        pub_node.destroy_node()
        sub_node.destroy_node()
        rclpy.shutdown(context=ctx_pub)
        rclpy.shutdown(context=ctx_sub)


def to_markdown(r: dict[str, Any]) -> str:
    verdict = "met" if r["ratio"] <= BUDGET else "MISSED"
    return "\n".join([
        "| per sample | median [µs] |", "|---|---:|",
        f"| the answer without DDS (host step + two CDR encodes) | {r['answer_us']:.2f} |",
        f"| its three DDS publishes | {r['publish_us']:.2f} |",
        f"| the node's step (the two) | {r['node_step_us']:.2f} |",
        f"| the checkpoint (the node's record + write) | {r['checkpoint_us']:.2f} |",
        "",
        f"Checkpoint / node step: **{100 * r['ratio']:.1f} %** (budget ≤ {100 * BUDGET:g} %: "
        f"{verdict}); against the answer without DDS alone "
        f"{100 * r['ratio_without_dds']:.1f} %. {r['rounds']} interleaved rounds of "
        f"{r['samples']} samples."])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples and rounds")
    args = parser.parse_args(argv)
    r = run(1000, 3) if args.quick else run()
    md = to_markdown(r)
    print(md, flush=True)
    write_result("checkpoint_cost", "Controller checkpoint cost", md, r,
                 figures=[Figure("checkpoint share of the node's step", 100 * r["ratio"],
                                 "%", f"<= {100 * BUDGET:g} %"),
                          Figure("checkpoint share of the answer without DDS",
                                 100 * r["ratio_without_dds"], "%"),
                          Figure("checkpoint write", r["checkpoint_us"], "µs median")],
                 command="python -m bench.checkpoint_cost")
    return 0 if r["ratio"] <= BUDGET else 1


if __name__ == "__main__":
    raise SystemExit(main())
