"""Where the compiled trial loop's time goes: the plant, the paper's law and the rest.

One trial of the shipped ``paper_dispersed`` (the paper controller) is prepared as the
campaign engine prepares it (``batch.prepare``), then three compiled loops run over its
samples, each the best of ``REPEATS`` (CPU-bound, one core):

* **plant**: ``plant_kernel.plant_step`` + ``plant_publish`` per sample with a constant
  torque: the RK4 substeps of one period (the scenario's ``substeps``, 4);
* **law**: the paper's law in the loop's form (``engine_kernel.paper_engine_update``, i.e.
  ``law_kernels.paper_update_rates``) per sample on the trial's reference table, with a
  measurement that moves a little each sample (every branch the normal one);
* **trial loop**: ``engine_kernel.fly_paper`` itself (the one loop with the paper's law:
  the host's stages, plant, law, truth error, schedule, tallies, metrics).

"The loop's own work" is the trial loop minus the other two. The same trial is then flown
by the scalar reference loop (``trial.run_scalar``: the one host and ``RigidBodyPlant`` as
Python, the loop executive), once, for the compiled loop's speedup over it (this was
``bench/campaign_step_cost.py``). Issue 22's scale goal is set on
the whole campaign command; this bench says what the kernel alone costs of it. Every loop
calls the shipped kernels (no copy of an equation here), compiled with the engine's options
(``attitude_common.kernel.COMPILE_OPTIONS``). Run: ``python -m bench.loop_parts [--quick]``
(writes bench/results/loop_parts.{md,json}; ``make bench`` runs it).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

REPEATS = 20
TRIAL_INDEX = 1  #: a 50 Hz trial of the shipped campaign's seed (3,000 samples)
TITLE = "The compiled trial loop's parts (one trial, one core)"


def _loops() -> tuple[Any, Any]:
    """The plant-only and law-only loops, compiled with the engine's options."""
    import numba

    import attitude_campaign.engine_kernel as ek
    from attitude_common.kernel import COMPILE_OPTIONS
    from sim_plant.plant_kernel import plant_publish, plant_step

    @numba.njit(**COMPILE_OPTIONS)
    def plant_only(kst: tuple, kprm: tuple, n: int, period_ns: int) -> tuple:
        u = (0.1, 0.2, -0.1)
        for _ in range(n):
            kst, _u = plant_step(kst, kprm, u, period_ns * 1e-9, period_ns)
            kst, _pub = plant_publish(kst, kprm)
        return kst

    @numba.njit(**COMPILE_OPTIONS)
    def law_only(pst: tuple, pprm: tuple, ref: Any, n: int, period_ns: int) -> float:
        acc = 0.0
        for i in range(n):
            q = (0.1 + 1e-9 * i, 0.2, 0.3)
            pst, tau = ek.paper_engine_update(pst, pprm, i * period_ns, q, ek.ref_row7(ref, i),
                                              (0.0, 0.0, 0.0))
            acc += tau[0]
        return acc

    return plant_only, law_only


def _best_us(fn: Any, args: tuple[Any, ...], steps: int, repeats: int) -> float:
    """The best of ``repeats`` calls of ``fn(*args)`` [µs per step] (after one warm-up)."""
    fn(*args)
    best = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        fn(*args)
        best = min(best, time.process_time() - t)
    return best / steps * 1e6


def measure(repeats: int = REPEATS) -> dict[str, Any]:
    """The three loops' CPU µs per trial-step and the rest (module docstring)."""
    from attitude_campaign import batch
    from attitude_campaign.campaign import load
    from attitude_campaign.trial import controller_law, make_trial, trial_config
    from bench.campaign_kernel import campaign_file

    with tempfile.TemporaryDirectory() as d:
        camp = load(campaign_file(Path(d), False, "loop_parts"))
    spec = make_trial(camp.base, camp.parsed, camp.seed, TRIAL_INDEX)
    cfg = trial_config(spec)
    law = controller_law("paper", cfg, None)
    a = batch.prepare(spec, cfg, law, None, False)  # type: ignore[arg-type]  # a KernelLaw
    n = int(a.n_last)
    plant_only, law_only = _loops()
    fly = batch.compiled_entry(type(law))[0]
    plant = _best_us(plant_only, (a.kst, a.kprm, n, a.period_ns), n, repeats)
    law_us = _best_us(law_only, (a.lst, a.lprm, a.ref, n, a.period_ns), n, repeats)
    loop = _best_us(fly, (a,), n + 1, repeats)
    from attitude_campaign.trial import run_scalar

    t = time.process_time()
    run_scalar(spec, "paper")
    scalar = (time.process_time() - t) / (n + 1) * 1e6
    return {"scalar_loop_us_per_trial_step": scalar, "compiled_speedup": scalar / loop,
            "trial": TRIAL_INDEX, "repeats": repeats, "rate_hz": cfg.rate_hz, "samples": n + 1,
            "substeps": int(a.kprm[1]), "us_per_trial_step": {
                "plant": plant, "law": law_us, "trial loop": loop,
                "the loop's own work": loop - plant - law_us}}


def to_markdown(res: dict[str, Any]) -> str:
    """The measurement as a table."""
    u = res["us_per_trial_step"]
    rows = [f"Trial {res['trial']} of the shipped paper_dispersed: {res['rate_hz']:g} Hz, "
            f"{res['samples']:,} samples, {res['substeps']} RK4 substeps a sample. CPU µs per "
            f"trial-step, best of {res['repeats']}.", "", "| part | µs per trial-step |",
            "| --- | ---: |"]
    rows += [f"| {k} | {v:.3f} |" for k, v in u.items()]
    rows += ["", f"The same trial in the scalar reference loop: "
                 f"{res['scalar_loop_us_per_trial_step']:.1f} µs per trial-step, "
                 f"{res['compiled_speedup']:.0f}× the compiled loop's."]
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.loop_parts [--print-only]``."""
    from bench.common import Figure, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--print-only", action="store_true", help="print, do not write results")
    ap.add_argument("--quick", action="store_true", help=f"best of 5, not {REPEATS}")
    args = ap.parse_args(argv)
    res = measure(5 if args.quick else REPEATS)
    md = to_markdown(res)
    print(md)
    if not args.print_only:
        u = res["us_per_trial_step"]
        write_result("loop_parts", TITLE, md, res, figures=[
            *(Figure(k, v, "CPU µs per trial-step") for k, v in u.items()),
            Figure("compiled loop's speedup over the scalar loop", res["compiled_speedup"],
                   "×")])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
