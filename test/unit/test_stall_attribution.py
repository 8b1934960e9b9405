"""The realtime benchmark's attribution of late periods and slow answers to host stalls."""

from __future__ import annotations

import numpy as np

from bench.stall_probe import overlaps


def test_overlaps_against_a_brute_force_check() -> None:
    rng = np.random.default_rng(3)
    starts = np.sort(rng.integers(0, 10_000, 40))
    stalls = []
    for s in starts:  # disjoint, sorted, as the probes' union is
        if stalls and s <= stalls[-1][1]:
            continue
        stalls.append([s, s + int(rng.integers(1, 60))])
    st = np.array(stalls, dtype=np.int64)
    a = rng.integers(0, 10_000, 500)
    b = a + rng.integers(0, 100, 500)
    brute = np.array([any(s0 < y and s1 > x for s0, s1 in stalls)
                      for x, y in zip(a, b, strict=True)])
    np.testing.assert_array_equal(overlaps(st, a, b), brute)
    assert brute.any() and not brute.all()


def test_no_stalls_means_nothing_is_attributed() -> None:
    out = overlaps(np.zeros((0, 2), dtype=np.int64), np.array([1, 2]), np.array([3, 4]))
    assert not out.any()
