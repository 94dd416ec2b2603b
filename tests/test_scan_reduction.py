"""A shell scanner's profile reduced to sections: points placed in sections, coverage and quality,
the dust gate and the stuck-image check."""

from __future__ import annotations

import numpy as np
import pytest

from kilnd.algorithms.scan_reduction import ScanGate, SectionMap, reduce_profile
from kilnd.signals.quality import Quality

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
EDGES = [0.0, 2.5, 5.0, 7.5]


def test_points_fall_in_their_sections_and_outside_points_count_nowhere():
    m = SectionMap(EDGES)
    pos = np.array([-0.5, 1.0, 5.0, 7.0, 7.5, 70.0])  # kiln z: before the inlet, ..., past the end
    assert m.update(pos) and not m.update(pos.copy())  # mapped once, not again when unchanged
    assert m.section.tolist() == [-1, 0, 2, 2, -1, -1]
    assert m.expected.tolist() == [1.0, 0.0, 2.0]


def test_coverage_makes_a_section_good_uncertain_or_bad():
    m = SectionMap(EDGES)
    pos = np.linspace(0.05, 7.45, 75)  # 25 points per section
    m.update(pos)
    vals = np.full(75, 250.0)
    q = np.zeros(75, dtype=np.int8)
    q[25:40] = BAD  # 15 of section 2's 25 points behind a tyre: 40 % coverage
    vals[50:73] = np.nan  # only 2 of section 3's points have a value
    vals[0] = 999.0  # a value the scanner flags bad does not count
    q[0] = BAD
    mean, qual, cov = reduce_profile(m, vals, q, min_coverage=0.5, min_points=3)
    assert qual.tolist() == [GOOD, UNCERTAIN, BAD]
    assert mean[0] == pytest.approx(250.0) and mean[1] == pytest.approx(250.0) and np.isnan(mean[2])
    assert cov == pytest.approx([24 / 25, 10 / 25, 2 / 25])


def test_the_mean_not_the_median_of_a_section_with_two_linings():
    m = SectionMap([0.0, 10.0])
    m.update(np.arange(10) + 0.5)
    vals = np.array([200.0] * 6 + [300.0] * 4)
    mean, _, _ = reduce_profile(m, vals, np.zeros(10, dtype=np.int8), 0.5, 3)
    assert mean[0] == pytest.approx(240.0)  # the heat balance's mean; a median would say 200


def test_the_gate_holds_a_jump_until_it_persists():
    gate = ScanGate(2, max_jump_c=3.0, persist=3)
    raw = np.arange(4.0)
    q = np.zeros(2, dtype=np.int8)
    gate.apply(raw, np.array([250.0, 260.0]), q)
    seen = []
    for k in range(4):  # dust on section 1: 20 K low
        q = np.zeros(2, dtype=np.int8)
        gate.apply(raw + k + 1, np.array([230.0, 260.1]), q)
        seen.append(q.tolist())
    assert seen[:2] == [[BAD, GOOD], [BAD, GOOD]]  # held back twice
    assert seen[2] == [GOOD, GOOD] and gate.accepted[0] == 230.0  # a real change: accepted
    assert gate.rejected == 2


def test_the_same_image_twice_is_a_stuck_scanner():
    gate = ScanGate(1)
    raw = np.array([250.0, np.nan, 251.0])
    assert gate.apply(raw, np.array([250.5]), np.zeros(1, dtype=np.int8))
    q = np.zeros(1, dtype=np.int8)
    assert not gate.apply(raw.copy(), np.array([250.5]), q)
    assert q.tolist() == [BAD] and gate.stuck == 1
    assert gate.apply(raw + 0.01, np.array([250.51]), np.zeros(1, dtype=np.int8))  # moving again
