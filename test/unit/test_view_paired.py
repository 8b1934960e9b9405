"""The paired-window arithmetic of bench/view_paired.py (no processes: the figures the
benchmark reports come from these functions)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from bench import view_paired as vp


def _cpu(plant: float, recorder: float, viewer: float | None = None) -> dict[str, float]:
    out = {"plant": plant, "controller": plant / 2, "reference": plant / 4,
           "recorder": recorder}
    if viewer is not None:
        out["viewer"] = viewer
    return out


def test_a_window_counts_the_stamps_inside_it_and_the_cpu_between_its_edges() -> None:
    stamps = np.arange(0.0, 10.0, 1e-3)   # 1000 samples a second
    row = vp.window_row("feed", 2.0, 4.0, _cpu(10.0, 1.0, 0.0), _cpu(11.0, 1.5, 0.1),
                        stamps)
    assert row["samples"] == 2000
    assert_allclose(row["samples_per_s"], 1000.0)
    # loop: plant 1 s + controller 0.5 s + reference 0.25 s over 2000 samples
    assert_allclose(row["loop_cpu_us_per_sample"], 1e6 * 1.75 / 2000)
    assert_allclose(row["cpu_percent"]["recorder"], 25.0)
    assert_allclose(row["cpu_percent"]["viewer"], 5.0)


def test_an_empty_window_has_no_cpu_per_sample() -> None:
    row = vp.window_row("off", 20.0, 21.0, _cpu(0.0, 0.0), _cpu(1.0, 0.0),
                        np.arange(0.0, 10.0, 1e-3))
    assert row["samples"] == 0 and np.isnan(row["loop_cpu_us_per_sample"])


def _row(arm: str, rate: float, cpu: float, recorder: float,
         viewer: float | None = None) -> dict[str, object]:
    pct = {"recorder": recorder, **({} if viewer is None else {"viewer": viewer})}
    return {"arm": arm, "samples_per_s": rate, "loop_cpu_us_per_sample": cpu,
            "cpu_percent": pct}


def test_each_on_window_is_compared_with_the_mean_of_its_two_off_neighbours() -> None:
    rows = [_row("off", 1000, 1000, 20), _row("feed", 945, 1010, 21, 6),
            _row("off", 1100, 1020, 22), _row("stack", 800, 1200, 19, 15),
            _row("off", 900, 980, 18)]
    pairs = vp.pair_ratios(rows)
    assert [p["arm"] for p in pairs] == ["feed", "stack"]
    assert_allclose([p["ratio"] for p in pairs], [945 / 1050, 800 / 1000])
    assert_allclose([p["loop_cpu_ratio"] for p in pairs], [1010 / 1010, 1200 / 1000])
    assert_allclose([p["viewer_cpu_percent"] for p in pairs], [6, 15])
    assert_allclose([p["recorder_cpu_delta_percent"] for p in pairs], [0, -1])


@pytest.mark.parametrize("arms", [["off", "feed"], ["feed", "off", "feed"],
                                  ["off", "off", "off"]])
def test_windows_out_of_order_are_refused(arms: list[str]) -> None:
    with pytest.raises(ValueError, match="alternate"):
        vp.pair_ratios([_row(a, 1000, 1000, 20, 5) for a in arms])


def test_a_frozen_viewer_on_the_loops_topics_is_refused_before_anything_starts() -> None:
    with pytest.raises(ValueError, match="--method freeze"):
        vp.paired(["feed", "stack"], 1, 1.0, 1.0, 0.1, 0.1, method="freeze")


def test_the_bootstrap_interval_holds_the_median_and_narrows_with_more_pairs() -> None:
    rng = np.random.default_rng(7)
    few, many = rng.normal(1.0, 0.05, 10), rng.normal(1.0, 0.05, 400)
    lo, hi = vp.bootstrap_ci(list(few))
    assert lo <= float(np.median(few)) <= hi
    lo2, hi2 = vp.bootstrap_ci(list(many))
    assert hi2 - lo2 < (hi - lo) / 2
    assert vp.bootstrap_ci(list(few)) == (lo, hi)   # seeded: the report is reproducible
