"""The kernels: one source run as Python by the nodes and compiled by the engine.

* The laws and the host the nodes run (PaperLaw, MrpFeedbackLaw, HostedController),
  RigidBodyPlant and the compiled engine's trial loop call the same function objects, and
  those are the ones ``@kernel`` recorded (no port anywhere).
* A kernel that cannot compile, or a cache that cannot be written, raises KernelError naming
  why: no silent fallback to interpreted code.
* The cache directory changes when any kernel source changes; a source changed on disk since
  the process imported it is refused (its cache would hold the old code under the new name).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from attitude_campaign import engine_kernel
from attitude_common import kernel as kmod
from attitude_common.kernel import KernelError, compile_timed, jit
from attitude_ctrl import host_kernels, law_kernels, laws, mrp_feedback
from attitude_ctrl.paper_law import PaperLaw
from sim_plant import plant, plant_kernel


def test_nodes_and_engine_call_the_same_kernels() -> None:
    recorded = set(map(id, kmod.kernels()))
    assert PaperLaw.update is law_kernels.paper_update
    assert PaperLaw.estimate is law_kernels.paper_estimate
    for name in ("paper_update", "paper_update_rates", "paper_estimate", "paper_state0",
                 "check_measurement", "nearer_set"):
        assert id(getattr(law_kernels, name)) in recorded
    for name in ("paper_update_rates", "paper_estimate", "nearer_set"):
        assert getattr(engine_kernel, name) is getattr(law_kernels, name)
    for name in ("att_tracking_error", "mrp_feedback_law", "reference_rates_N"):
        assert getattr(mrp_feedback, name) is getattr(law_kernels, name)
    assert engine_kernel.mrpf_engine_update is mrp_feedback.MrpFeedbackLaw.engine_update
    for name in ("host_input", "host_output", "host_accept", "host_state0"):
        fn = getattr(host_kernels, name)
        assert id(fn) in recorded
        assert getattr(laws, name) is fn  # the Python host
        assert getattr(engine_kernel, name) is fn  # the compiled loop
    assert engine_kernel.tally is host_kernels.tally
    for name in ("plant_step", "plant_publish", "true_sigma"):
        fn = getattr(plant_kernel, name)
        assert id(fn) in recorded
        assert getattr(plant, name) is fn
        assert getattr(engine_kernel, name) is fn


def _not_compilable(x):  # a Python object inside: numba cannot type it
    return {"a": object()}, x


def test_a_kernel_that_cannot_compile_stops_with_a_reason(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    monkeypatch.setenv("ATTITUDE_KERNEL_CACHE", str(tmp_path / "cache"))
    with pytest.raises(KernelError, match="_not_compilable cannot be compiled: Typing"):
        compile_timed(jit(_not_compilable), 1.0)


def test_an_unwritable_cache_stops_with_a_reason(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("ATTITUDE_KERNEL_CACHE", str(blocker))
    with pytest.raises(KernelError, match=r"cannot be written.*ATTITUDE_KERNEL_CACHE"):
        jit(_not_compilable)


def test_cache_directory_follows_the_kernel_sources(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """The cache is named after the sources of the entry point and of the kernels it
    reaches: an edit of one of them starts a new cache; a kernel it does not call (another
    module a process happens to import, such as a user's law) does not."""
    import importlib.util

    monkeypatch.setenv("ATTITUDE_KERNEL_CACHE", str(tmp_path / "cache"))
    a = kmod.cache_dir(engine_kernel.fly_paper)
    assert a.parent == tmp_path / "cache" and a == kmod.cache_dir(engine_kernel.fly_paper)
    files = {Path(f).name for f in kmod._source_files(engine_kernel.fly_paper)}
    assert {"engine_kernel.py", "law_kernels.py", "host_kernels.py", "plant_kernel.py",
            "_vec3.py", "kernel.py"} <= files and "test_kernel.py" not in files
    # the law a built-in entry flies is part of its cache: mrp_feedback's file is not the
    # paper's entry's, and is mrp_feedback's
    assert "mrp_feedback.py" not in files
    assert "mrp_feedback.py" in {Path(f).name for f in
                                 kmod._source_files(engine_kernel.fly_mrp_feedback)}
    kmod._KERNELS.append(_not_compilable)  # recorded, but not reached by fly_paper
    try:
        assert kmod.cache_dir(engine_kernel.fly_paper) == a
    finally:
        kmod._KERNELS.remove(_not_compilable)
    # an entry point and its kernel in files of their own: edit the kernel's file
    (tmp_path / "kmod_a.py").write_text(
        "from attitude_common.kernel import kernel\n\n\n@kernel\ndef f(x):\n"
        "    return x + 1.0\n", encoding="utf-8")
    (tmp_path / "kmod_b.py").write_text(
        "from kmod_a import f\n\n\ndef entry(x):\n    return f(x)\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    spec = importlib.util.spec_from_file_location("kmod_b", tmp_path / "kmod_b.py")
    assert spec is not None and spec.loader is not None
    mod_b = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod_b)
    try:
        before = kmod.cache_dir(mod_b.entry)
        assert str(tmp_path / "kmod_a.py") in kmod._source_files(mod_b.entry)
        with open(tmp_path / "kmod_a.py", "a", encoding="utf-8") as f:
            f.write("# an edit\n")
        kmod._LOADED.pop(str(tmp_path / "kmod_a.py"))  # as a new process reads it
        assert kmod.cache_dir(mod_b.entry) != before
    finally:
        kmod._KERNELS.remove(sys.modules["kmod_a"].f)
        sys.modules.pop("kmod_a", None)
        for name in ("kmod_a.py", "kmod_b.py"):
            kmod._LOADED.pop(str(tmp_path / name), None)


def test_a_source_changed_since_import_is_refused(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util

    monkeypatch.setenv("ATTITUDE_KERNEL_CACHE", str(tmp_path / "cache"))
    src = tmp_path / "edited_kernels.py"
    src.write_text("from attitude_common.kernel import kernel\n\n\n@kernel\n"
                   "def twice(x):\n    return 2.0 * x\n\n\ndef run(x):\n"
                   "    return twice(x)\n", encoding="utf-8")
    spec = importlib.util.spec_from_file_location("edited_kernels", src)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    try:
        src.write_text(src.read_text(encoding="utf-8").replace("2.0", "3.0"),
                       encoding="utf-8")
        with pytest.raises(KernelError, match=r"edited_kernels\.py changed on disk"):
            jit(mod.run)
    finally:
        kmod._KERNELS.remove(mod.twice)
        kmod._LOADED.pop(str(src), None)


def test_compiled_paper_step_equals_the_python_one() -> None:
    """The host's stages around paper_update compiled alone against themselves as Python,
    over a rejection, a restart and the ZOH branch (the trial-level equality is in
    test_campaign_engine)."""
    fly = jit(_steps)
    rng = np.random.default_rng(3)
    for foh in (True, False):
        prm = (50.0, 51.0, 2501.0, (5e4, 5e4, 5e4, 1e5, 1e5, 1e5), (0.0,) * 6, foh, foh,
               500_000_000, True)
        q = rng.normal(0, 0.5, (40, 3))
        q[7] = np.nan  # a rejection
        r = rng.normal(0, 0.3, (40, 12))
        stamps = np.arange(40, dtype=np.int64) * 10_000_000
        stamps[20:] += 1_000_000_000  # a gap: filter restart
        out_c = np.zeros((40, 4))
        fly(prm, stamps, q, r, out_c)
        out_p = np.zeros((40, 4))
        _steps(prm, stamps, q, r, out_p)
        assert np.array_equal(out_c, out_p)
        assert out_p[7, 3] == law_kernels.CODE_BAD_MEAS
        assert out_p[20, 3] == law_kernels.CODE_RESTARTED


def _steps(prm, stamps, q, r, out):
    st = law_kernels.paper_state0(prm[4])
    hst = host_kernels.host_state0()
    tau = (0.0, 0.0, 0.0)
    for n in range(stamps.shape[0]):
        r0, r1 = (r[n, 0], r[n, 1], r[n, 2]), (r[n, 3], r[n, 4], r[n, 5])
        r2, r3 = (r[n, 6], r[n, 7], r[n, 8]), (r[n, 9], r[n, 10], r[n, 11])
        code, qv, shadowed, restart = host_kernels.host_input(
            hst, 1e4, law_kernels.paper_gap_ns(prm), stamps[n], (q[n, 0], q[n, 1], q[n, 2]),
            r0, r1, r2, r3, False)
        if code == law_kernels.CODE_PASS:
            new, raw = law_kernels.paper_update(st, prm, stamps[n], qv, r0, r1, r2, r3)
            code, out_tau, _sat = host_kernels.host_output(raw, 4.0)
            if code == law_kernels.CODE_PASS:
                st = new
                tau = out_tau
                hst, code = host_kernels.host_accept(hst, stamps[n], qv, shadowed, restart)
        out[n, 0] = tau[0]
        out[n, 1] = tau[1]
        out[n, 2] = st[law_kernels.ST_THETA][3]
        out[n, 3] = code
