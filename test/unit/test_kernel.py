"""The kernels: one source run as Python by the nodes and compiled by the engine.

* The classes the nodes host (AdaptiveController, RigidBodyPlant, MrpFeedback) and the
  compiled engine's trial loop call the same function objects, and those are the ones
  ``@kernel`` recorded (no port anywhere).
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

from attitude_campaign import baselines, engine_kernel
from attitude_common import kernel as kmod
from attitude_common.kernel import KernelError, compile_timed, jit
from attitude_ctrl import controller, law_kernels
from sim_plant import plant, plant_kernel


def test_nodes_and_engine_call_the_same_kernels() -> None:
    recorded = set(map(id, kmod.kernels()))
    for name in ("paper_step", "check_measurement", "paper_state0"):
        fn = getattr(law_kernels, name)
        assert id(fn) in recorded
        assert getattr(controller, name) is fn
    for name in ("paper_step_rates", "check_measurement", "att_tracking_error",
                 "mrp_feedback_law", "nearer_set"):
        assert getattr(engine_kernel, name) is getattr(law_kernels, name)
    for name in ("att_tracking_error", "mrp_feedback_law", "nearer_set",
                 "check_measurement"):
        assert getattr(baselines, name) is getattr(law_kernels, name)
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
    a = kmod.cache_dir(engine_kernel.fly_trial)
    assert a.parent == tmp_path / "cache" and a == kmod.cache_dir(engine_kernel.fly_trial)
    files = {Path(f).name for f in kmod._source_files(engine_kernel.fly_trial)}
    assert {"engine_kernel.py", "law_kernels.py", "plant_kernel.py", "_vec3.py",
            "kernel.py"} <= files and "test_kernel.py" not in files
    kmod._KERNELS.append(_not_compilable)  # recorded, but not reached by fly_trial
    try:
        assert kmod.cache_dir(engine_kernel.fly_trial) == a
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
    """paper_step compiled alone against itself as Python, over a rejection, a restart and
    the ZOH branch (the trial-level equality is in test_campaign_engine)."""
    fly = jit(_steps)
    rng = np.random.default_rng(3)
    for foh in (True, False):
        prm = (50.0, 51.0, 2501.0, (5e4, 5e4, 5e4, 1e5, 1e5, 1e5), (0.0,) * 6, 4.0, foh, foh,
               500_000_000, 1e4)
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
    for n in range(stamps.shape[0]):
        st, code = law_kernels.paper_step(
            st, prm, stamps[n], (q[n, 0], q[n, 1], q[n, 2]), (r[n, 0], r[n, 1], r[n, 2]),
            (r[n, 3], r[n, 4], r[n, 5]), (r[n, 6], r[n, 7], r[n, 8]),
            (r[n, 9], r[n, 10], r[n, 11]), False)
        out[n, 0] = st[11][0]
        out[n, 1] = st[11][1]
        out[n, 2] = st[10][3]
        out[n, 3] = code
