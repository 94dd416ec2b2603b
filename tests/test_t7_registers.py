"""The T7 register map (addresses pinned to the LabJack Modbus map, not derived from the code)
and the read planner (invariants, and optimality against a brute-force search)."""

from __future__ import annotations

import random

import pytest

from drivers.labjack import registers as rm
from kilnd.config import load_config

DOCUMENTED = [
    # name, address, type, writable
    ("AIN0", 0, "FLOAT32", False),
    ("AIN4", 8, "FLOAT32", False),
    ("AIN119", 238, "FLOAT32", False),
    ("DAC0", 1000, "FLOAT32", True),
    ("DAC1", 1002, "FLOAT32", True),
    ("DIO0_EF_READ_A", 3000, "UINT32", False),
    ("AIN50_EF_READ_A", 7100, "FLOAT32", False),
    ("AIN50_EF_READ_B", 7400, "FLOAT32", True),
    ("AIN50_EF_READ_C", 7700, "FLOAT32", True),
    ("AIN50_EF_INDEX", 9100, "UINT32", True),
    ("AIN50_EF_CONFIG_A", 9400, "UINT32", True),
    ("AIN50_EF_CONFIG_B", 9700, "UINT32", True),
    ("AIN149_EF_READ_A", 7298, "FLOAT32", False),
    ("AIN50_RANGE", 40100, "FLOAT32", True),
    ("AIN50_NEGATIVE_CH", 41050, "UINT16", True),
    ("AIN50_RESOLUTION_INDEX", 41550, "UINT16", True),
    ("DIO0_EF_ENABLE", 44000, "UINT32", True),
    ("DIO1_EF_INDEX", 44102, "UINT32", True),
    ("PRODUCT_ID", 60000, "FLOAT32", False),
    ("SERIAL_NUMBER", 60028, "UINT32", False),
    ("TEST_FLOAT32", 55124, "FLOAT32", False),
]


@pytest.mark.parametrize("name,address,dtype,writable", DOCUMENTED)
def test_documented_addresses(name, address, dtype, writable):
    reg = rm.lookup(name)
    assert (reg.address, reg.dtype, reg.writable) == (address, dtype, writable)
    assert rm.address_of(name) == (address, dtype)
    assert rm.register_at(address) == reg
    assert rm.covering(address + reg.width - 1) == reg


@pytest.mark.parametrize(
    "name",
    [
        "AIN150_EF_READ_A",
        "AIN250",
        "AIN050",
        "DAC2",
        "DIO23_EF_INDEX",
        "AIN5_EF_CONFIG_C",
        "FOO",
        "ain5",
        "AIN",
        "DIO0_EF_READ_B",
    ],
)
def test_unknown_names(name):
    with pytest.raises(rm.UnknownRegister):
        rm.lookup(name)


def test_reverse_lookup_of_gaps_and_second_words():
    assert rm.register_at(7101) is None and rm.covering(7101).name == "AIN50_EF_READ_A"
    assert rm.covering(5000) is None and rm.covering(60001).name == "PRODUCT_ID"
    assert not rm.gap_readable(600)  # unmapped
    assert not rm.gap_readable(98)  # AIN49: a conversion
    assert rm.gap_readable(7098) and rm.gap_readable(9099)


def test_families_do_not_overlap():
    spans = sorted(
        [(f.base, f.end) for f in rm.FAMILIES] + [(r.address, r.address + r.width) for r in rm.SINGLES.values()]
    )
    for (_, end), (start, _) in zip(spans, spans[1:]):
        assert end <= start


def test_thermocouple_table():
    assert rm.TC_EF_INDEX == {"E": 20, "J": 21, "K": 22, "R": 23, "T": 24, "S": 25, "N": 27, "B": 28, "C": 30}
    assert rm.EF_INDEX_TC[30] == "C"


def test_mux80_pairs():
    assert rm.mux80_negative(48) == 56 and rm.mux80_negative(119) == 127
    for bad in (4, 47, 56, 63, 120, 128):
        with pytest.raises(ValueError):
            rm.mux80_negative(bad)
    assert rm.mux80_host(48) == 4 and rm.mux80_host(56) == 5 and rm.mux80_host(127) == 13


def test_range_for():
    assert rm.range_for(0.05) == 0.1 and rm.range_for(6.0) == 10.0 and rm.range_for(0.01) == 0.01
    with pytest.raises(ValueError):
        rm.range_for(12.0)


# -------------------------------------------------------------------------------- planner
def lab_tc_registers():
    return [rm.lookup(f"{p.channel}_EF_READ_A") for p in load_config().thermal_points() if p.device == "t7"]


def test_lab_kiln_thermocouples_take_two_reads():
    spans = rm.plan_reads(lab_tc_registers())
    assert [(s.address, s.count) for s in spans] == [(7096, 112), (7224, 16)]
    assert sum(len(s.registers) for s in spans) == 40


def test_without_gap_merging_each_run_is_a_read():
    spans = rm.plan_reads(lab_tc_registers(), max_gap=0)
    assert [(s.address, s.count) for s in spans] == [(7096 + 32 * k, 16) for k in range(5)]


def test_gaps_of_conversion_registers_are_never_read():
    spans = rm.plan_reads([rm.lookup("AIN48"), rm.lookup("AIN50")])
    assert len(spans) == 2


def test_duplicates_and_order_do_not_matter():
    regs = [rm.lookup("AIN51_EF_READ_A"), rm.lookup("AIN48_EF_READ_A"), rm.lookup("AIN51_EF_READ_A")]
    (span,) = rm.plan_reads(regs)
    assert (span.address, span.count) == (7096, 8)
    assert [r.name for r in span.registers] == ["AIN48_EF_READ_A", "AIN51_EF_READ_A"]
    assert span.offset(span.registers[1]) == 6


def test_unreadable_gap_splits():
    regs = [rm.lookup("AIN48_EF_READ_A"), rm.lookup("AIN50_EF_READ_A")]
    assert len(rm.plan_reads(regs, gap_ok=lambda a: a != 7098)) == 2
    assert len(rm.plan_reads(regs)) == 1


def _min_reads(regs, max_count, max_gap, gap_ok):
    """Brute force: the fewest contiguous groups (in address order) that are each feasible."""
    regs = sorted({r.address: r for r in regs}.values(), key=lambda r: r.address)

    def feasible(i, j):
        if regs[j].address + regs[j].width - regs[i].address > max_count:
            return False
        for k in range(i, j):
            end = regs[k].address + regs[k].width
            nxt = regs[k + 1].address
            if nxt - end > max_gap or not all(gap_ok(a) for a in range(end, nxt)):
                return False
        return True

    best = [0] + [10**9] * len(regs)
    for j in range(1, len(regs) + 1):
        best[j] = min(best[i] + 1 for i in range(j) if feasible(i, j - 1))
    return best[-1]


@pytest.mark.parametrize("seed", range(40))
def test_planner_invariants_and_optimality(seed):
    rng = random.Random(seed)
    pool = (
        [f"AIN{n}_EF_READ_A" for n in range(150)]
        + [f"AIN{n}" for n in range(0, 128)]
        + [f"AIN{n}_NEGATIVE_CH" for n in range(60)]
        + ["DAC0", "DAC1", "DIO0_EF_READ_A", "TEST_FLOAT32", "PRODUCT_ID"]
    )
    regs = [rm.lookup(n) for n in rng.sample(pool, rng.randint(1, 60))]
    max_gap = rng.choice([0, 4, 32, 125])
    max_count = rng.choice([8, 64, 125])
    spans = rm.plan_reads(regs, max_count=max_count, max_gap=max_gap)
    planned = [r for s in spans for r in s.registers]
    assert sorted(r.address for r in planned) == sorted({r.address for r in regs})
    for s in spans:
        assert 1 <= s.count <= max_count
        assert s.registers[0].address == s.address
        assert s.registers[-1].address + s.registers[-1].width == s.address + s.count
        wanted = {a for r in s.registers for a in range(r.address, r.address + r.width)}
        assert all(rm.gap_readable(a) for a in range(s.address, s.address + s.count) if a not in wanted)
    for a, b in zip(spans, spans[1:]):
        assert a.address + a.count <= b.address
    assert len(spans) == _min_reads(regs, max_count, max_gap, rm.gap_readable)


def test_plan_writes_contiguous_only_and_writable():
    regs = [rm.lookup(n) for n in ("DIO0_EF_INDEX", "DIO1_EF_INDEX", "DIO3_EF_INDEX", "DAC0")]
    spans = rm.plan_writes(regs)
    assert [(s.address, s.count) for s in spans] == [(1000, 2), (44100, 4), (44106, 2)]
    with pytest.raises(ValueError, match="read-only"):
        rm.plan_writes([rm.lookup("AIN0")])
    with pytest.raises(ValueError, match="twice"):
        rm.plan_writes([rm.lookup("DAC0"), rm.lookup("DAC0")])
