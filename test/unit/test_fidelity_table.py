"""The measured-fidelity table of docs/algorithms.md is what the code flies today.

The sampled-data loop (``sim_plant.closed_loop.run_sampled``: the controller and the RK4
plant in one process, the torque held over each period, a transport delay of d samples)
against the continuous-time closed loop (``continuous_closed_loop``, DOP853 rtol 1e-10), the
paper scenario for 60 s, three discretizations (FOH + trapezoid, the ZOH baseline, FOH +
rectangular integrals): each cell of the 50, 100 and 200 Hz rows of the page's table is
recomputed here and must read the same, to the digits the page prints. The rows at 20, 500
and 1000 Hz are the same computation, slower: ``.venv/bin/python
test/unit/test_fidelity_table.py`` prints the whole table's rows, for the page after a
change that moves them (this was ``bench/fidelity.py``, a study rather than a benchmark).

"RMS e err" = RMS over the samples of |e_s − e_c| / RMS|e_c|; "θ̂(60) err" = |θ̂_s(60) −
θ̂_c(60)| / |θ̂_c(60)|; "bounded" = |e| ≤ 10 throughout (else the time it left the bound).

Cost: about 11 s (the continuous reference is most of it).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.reference import PaperTrajectory
from sim_plant.closed_loop import continuous_closed_loop, run_sampled

PAGE = Path(__file__).resolve().parents[2] / "docs" / "algorithms.md"
DURATION_S = 60.0
CHECKED_RATES_HZ = (50, 100, 200)
ALL_RATES_HZ = (20, 50, 100, 200, 500, 1000)
VARIANTS = (("foh", "trapezoid"), ("zoh", "trapezoid"), ("foh", "rectangular"))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=1))))


def _pct(bounded: bool, left_s: float, value: float) -> str:
    return f"{100.0 * value:.3g} %" if bounded else f"diverged ({left_s:.2f} s)"


def _reference() -> tuple[np.ndarray, np.ndarray]:
    t_ref = np.arange(round(DURATION_S * 1000) + 1) / 1000.0
    cont = continuous_closed_loop(PaperTrajectory(), t_ref, ControllerParams(), rtol=1e-10,
                                  atol=1e-12)
    return cont["e"], cont["theta_hat"][-1]


def row_cells(rate: int, delay: int, e_c: np.ndarray, th_c: np.ndarray) -> list[str]:
    """The table's cells of one (rate, delay) row, as the page prints them."""
    cells = [str(rate), str(delay)]
    e_ref = e_c[::1000 // rate]
    for k, (disc, integ) in enumerate(VARIANTS):
        res = run_sampled(PaperTrajectory(), rate, DURATION_S,
                          ControllerParams(discretization=disc, integration=integ),
                          delay_samples=delay)
        left = float(res.t_s[res.n_samples_run - 1])
        e_rel = _rms(res.e - e_ref) / _rms(e_ref) if res.bounded else 0.0
        th_rel = (float(np.linalg.norm(res.theta_hat[-1] - th_c) / np.linalg.norm(th_c))
                  if res.bounded else 0.0)
        cells += [_pct(res.bounded, left, e_rel), _pct(res.bounded, left, th_rel)]
        if k < 2:
            cells.append("yes" if res.bounded else "no")
    return cells


def page_rows() -> dict[tuple[int, int], list[str]]:
    """The fidelity table's rows on the page: (rate, delay) -> cells."""
    text = PAGE.read_text(encoding="utf-8").split("### Measured fidelity", 1)[1]
    out = {}
    for line in text.splitlines():
        m = re.match(r"^\| (\d+) \| (\d) \|", line)
        if m:
            out[(int(m.group(1)), int(m.group(2)))] = [c.strip() for c in
                                                       line.strip("|").split("|")]
        elif out and not line.startswith("|"):
            break
    return out


def regenerate(rates: tuple[int, ...] = ALL_RATES_HZ) -> str:
    """The whole table's rows as markdown (for the page, after a change that moves them)."""
    e_c, th_c = _reference()
    return "\n".join("| " + " | ".join(row_cells(r, d, e_c, th_c)) + " |"
                     for r in rates for d in (0, 1))


@pytest.fixture(scope="module")
def reference() -> Any:
    return _reference()


@pytest.mark.parametrize("rate", CHECKED_RATES_HZ)
def test_the_pages_fidelity_rows_are_what_the_loop_flies(rate: int, reference: Any) -> None:
    rows = page_rows()
    assert sorted({r for r, _d in rows}) == list(ALL_RATES_HZ), "the table lost a rate"
    for delay in (0, 1):
        assert row_cells(rate, delay, *reference) == rows[(rate, delay)], (rate, delay)


def test_the_claims_under_the_table_hold(reference: Any) -> None:
    """The page's reading of the table: FOH + trapezoid within 0.5 % at 100 Hz and within 5 %
    at 50 Hz with a sample of delay; the ZOH baseline leaves the bound at 100 Hz; forward
    Euler integrals are several times worse than the trapezoid."""
    rows = page_rows()

    def pct(cell: str) -> float:
        return float(cell.split(maxsplit=1)[0])

    assert pct(rows[(100, 0)][2]) <= 0.5 and pct(rows[(50, 1)][2]) <= 5.0
    assert rows[(100, 0)][7] == "no"
    assert all(pct(rows[(r, 0)][8]) > 5 * pct(rows[(r, 0)][2]) for r in CHECKED_RATES_HZ)


if __name__ == "__main__":
    print(regenerate())
