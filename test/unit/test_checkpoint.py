"""The checkpoint file (``attitude_common.checkpoint``) and the host's checkpoint/restore:
a restored controller goes on bit for bit, a write cut short by SIGKILL is never read, and
a plain law's own objects survive too."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from attitude_common.checkpoint import (
    CheckpointError,
    CheckpointWriter,
    checkpoint_path,
    read_checkpoint,
)
from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.filtered_pd import FilteredPD
from attitude_ctrl.laws import ControlLaw, HostedController
from attitude_ctrl.paper_law import paper_controller
from attitude_ctrl.reference import PaperTrajectory

MS = 1_000_000


def _q(n: int) -> np.ndarray:
    return np.array([0.1 * np.sin(0.3 * n), 0.05 * n / (1 + 0.01 * n), 0.2 * np.cos(0.1 * n)])


def test_a_checkpoint_reads_back_the_last_write(tmp_path: Path) -> None:
    path = checkpoint_path(tmp_path, "controller")
    assert path == tmp_path / "state" / "controller.ckpt"
    with CheckpointWriter(path) as w:
        assert read_checkpoint(path) is None   # made, never written
        for i in range(1, 6):
            assert w.write((i, float(i) / 3, (True, b"x" * i))) == i
            got = read_checkpoint(path)
            assert got is not None and got.generation == i
            assert got.state == (i, float(i) / 3, (True, b"x" * i))


def test_a_new_writer_goes_on_from_the_file_and_a_big_state_grows_it(tmp_path: Path) -> None:
    path = tmp_path / "c.ckpt"
    with CheckpointWriter(path, slot_bytes=256) as w:
        w.write((1,))
        w.write((2,))
    with CheckpointWriter(path, slot_bytes=256) as w:   # a restarted node
        assert w.generation == 2
        assert w.write((3,)) == 3
        big = tuple(range(2000))                         # more than a 256-byte slot
        assert w.write(big) == 4
        got = read_checkpoint(path)
        assert got is not None and got.state == big
        w.write((5,))
    got = read_checkpoint(path)
    assert got is not None and got.generation == 5 and got.state == (5,)


def test_a_torn_slot_is_skipped_and_the_other_one_read(tmp_path: Path) -> None:
    """A write cut short leaves its slot marked invalid (generation 0): the reader takes
    the other slot, the previous write."""
    path = tmp_path / "c.ckpt"
    with CheckpointWriter(path, slot_bytes=256) as w:
        w.write(("first",))
        w.write(("second",))
        slot = w._base + (3 & 1) * w.slot_bytes
        m = w._map
        assert m is not None
        m[slot:slot + 8] = bytes(8)     # generation 3 began in slot 1: marked invalid
        m[slot + 13:slot + 20] = b"garbage"
        got = read_checkpoint(path)
        assert got is not None and got.generation == 2 and got.state == ("second",)


def test_not_a_checkpoint_is_refused_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "x.ckpt"
    bad.write_bytes(b"hello")
    with pytest.raises(CheckpointError, match=r"x\.ckpt: not a checkpoint file"):
        read_checkpoint(bad)
    with pytest.raises(CheckpointError, match="cannot read"):
        read_checkpoint(tmp_path / "missing.ckpt")
    with CheckpointWriter(bad) as w:    # an unreadable file is replaced
        w.write((1,))
    assert read_checkpoint(bad) is not None


WRITER = """
import sys
from attitude_common.checkpoint import CheckpointWriter
w = CheckpointWriter(sys.argv[1])
print("ready", flush=True)
i = w.generation
while True:
    i += 1
    # a state whose parts check each other, with a size that changes every write
    w.write((i, i * 7, "x" * (i % 97), tuple(range(i % 13))))
"""


@pytest.mark.parametrize("delay_s", [0.05, 0.11, 0.23])
def test_sigkill_during_writes_never_leaves_a_half_written_state(tmp_path: Path,
                                                                 delay_s: float) -> None:
    """A process writing as fast as it can is SIGKILLed three times, going on from the
    file each time: every read is a whole state, and the generations only grow."""
    path = tmp_path / "c.ckpt"
    last_gen = 0
    for _ in range(3):
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(path)],
                             stdout=subprocess.PIPE, text=True)
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        time.sleep(delay_s)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        got = read_checkpoint(path)
        assert got is not None
        i, seven, xs, rng = got.state
        assert got.generation == i and seven == 7 * i and xs == "x" * (i % 97)
        assert rng == tuple(range(i % 13))
        assert got.generation > last_gen
        last_gen = got.generation


def _controller() -> HostedController:
    return paper_controller(ControllerParams())


def _drive(ctrl: HostedController, n0: int, n1: int) -> list:
    traj = PaperTrajectory()
    out = []
    for n in range(n0, n1):
        stamp = n * 10 * MS
        _tau, tel = ctrl.step(stamp, _q(n), traj.sample(stamp * 1e-9))
        out.append(tel)
    return out


def test_a_restored_controller_goes_on_bit_for_bit(tmp_path: Path) -> None:
    """The paper's controller checkpointed after 50 samples, restored into a fresh one
    through the file: the next 50 steps equal the uninterrupted run's exactly (filter,
    θ̂, FOH memory, set choice, counters)."""
    whole = _controller()
    ref = _drive(whole, 0, 100)
    first = _controller()
    _drive(first, 0, 50)
    first.step(50 * 10 * MS - 1, np.array([np.nan, 0, 0]),   # a refusal, counted
               PaperTrajectory().sample(0.5))
    path = tmp_path / "c.ckpt"
    with CheckpointWriter(path) as w:
        w.write(first.checkpoint())
    got = read_checkpoint(path)
    assert got is not None
    again = _controller()
    again.restore(got.state)
    assert again.state_snapshot() == first.state_snapshot()
    rest = _drive(again, 50, 100)
    for a, b in zip(ref[50:], rest, strict=True):
        np.testing.assert_array_equal(a.tau_B, b.tau_B)
        np.testing.assert_array_equal(a.theta_hat, b.theta_hat)
        np.testing.assert_array_equal(a.p, b.p)
        assert a.n_steps == b.n_steps
    assert rest[-1].n_rejected_measurement == 1   # the refusal's count came back


def test_restore_refuses_what_is_not_this_hosts_checkpoint() -> None:
    ctrl = _controller()
    _drive(ctrl, 0, 3)
    snap = ctrl.state_snapshot()
    with pytest.raises(ValueError, match="not a checkpoint of this controller"):
        ctrl.restore((1, 2, 3))
    assert ctrl.state_snapshot() == snap
    other = HostedController(FilteredPD())
    _drive(other, 0, 3)
    with pytest.raises(ValueError, match="not a checkpoint"):
        ctrl.restore(other.checkpoint()[:2])


class _Plain(ControlLaw):
    """A plain law with numpy state (the checkpoint pickles it)."""

    name = "plain_integral"

    def reset(self) -> None:
        self.acc = np.zeros(3)

    def step(self, stamp_ns, sigma_BN, ref):
        self.acc = self.acc + (np.asarray(ref.q_d) - np.asarray(sigma_BN))
        return 3.0 * self.acc


def test_a_plain_laws_own_state_is_restored(tmp_path: Path) -> None:
    whole = HostedController(_Plain())
    ref = _drive(whole, 0, 20)
    first = HostedController(_Plain())
    _drive(first, 0, 10)
    with CheckpointWriter(tmp_path / "p.ckpt") as w:
        w.write(first.checkpoint())
    got = read_checkpoint(tmp_path / "p.ckpt")
    assert got is not None
    again = HostedController(_Plain())
    again.restore(got.state)
    rest = _drive(again, 10, 20)
    for a, b in zip(ref[10:], rest, strict=True):
        np.testing.assert_array_equal(a.tau_B, b.tau_B)


def test_a_restored_plant_and_loop_go_on_bit_for_bit(tmp_path: Path) -> None:
    """The plant node's cores through the file (a noisy plant with a transport delay): the
    restored RigidBodyPlant, LoopExecutive and AnswerLedger continue exactly as the
    uninterrupted ones: the same states, measurements (noise stream), delayed torques and
    counts."""
    from attitude_common.answers import AnswerLedger
    from sim_plant.loop import LoopExecutive, LoopParams
    from sim_plant.node_checkpoint import PlantCheckpoint
    from sim_plant.plant import PlantParams, RigidBodyPlant

    params = PlantParams(noise_std=1e-3, noise_seed=7)
    loop_params = LoopParams(period_ns=10_000_000, delay_samples=3)

    def make() -> tuple[RigidBodyPlant, LoopExecutive, AnswerLedger]:
        plant = RigidBodyPlant(params)
        return plant, LoopExecutive(loop_params, plant.step), AnswerLedger(1)

    def fly(plant: RigidBodyPlant, loop: LoopExecutive, ledger: AnswerLedger,
            k0: int, k1: int) -> list[tuple]:
        out = []
        for k in range(k0, k1):
            ledger.published(k, k * 10_000_000)
            ledger.classify(k, k * 10_000_000)
            tau = (0.01 * np.sin(0.1 * k), -0.02, 0.005 * k % 0.3)
            loop.sample(tau)
            out.append((tuple(plant.measurement()), tuple(plant.state), loop.k,
                        tuple(plant.tau_applied_B)))
        return out

    whole = fly(*make(), 0, 200)
    first = make()
    fly(*first, 0, 80)
    record = PlantCheckpoint(first[0].checkpoint(), first[1].checkpoint(),
                             first[2].checkpoint(), 0, 0, 0, 0)
    with CheckpointWriter(tmp_path / "plant.ckpt") as w:
        w.write(tuple(record))
    got = read_checkpoint(tmp_path / "plant.ckpt")
    assert got is not None
    again = make()
    ck = PlantCheckpoint(*got.state)
    again[0].restore(ck.plant)
    again[1].restore(ck.loop)
    again[2].restore(ck.ledger)
    assert fly(*again, 80, 200) == whole[80:]
    with pytest.raises(ValueError, match="not a checkpoint of this plant"):
        again[0].restore((1, 2))
    with pytest.raises(ValueError, match="not a checkpoint of this loop"):
        again[1].restore((1, 2))
