"""The production kiln's section model (thesis eqs 76-77 generalised, corrected): its equations
against the RC network they come from, and R/C from geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.kiln_sections import AxialPiece, SectionRC, section_rc_from_geometry
from kilnd.algorithms.rc_model import Shell

BRICK = (2.5, 2950.0, 1050.0)
STEEL = (45.0, 7850.0, 520.0)


def piece(z0, z1, t_shell=0.04, h=30.0, t_brick=0.2):
    r_si = 2.25
    return AxialPiece(
        z0,
        z1,
        (Shell(r_si - t_brick, r_si, *BRICK),),
        Shell(r_si, r_si + t_shell, *STEEL),
        h,
    )


def three():
    """Fig. 35: three sections, one rho_B, unequal sections (so nothing cancels by symmetry)."""
    return SectionRC(
        r1=np.array([2.4e-3, 3.0e-3, 3.3e-3]),
        r2=np.array([9.0e-4, 9.3e-4, 9.6e-4]),
        c_s=np.array([5.8e6, 6.4e6, 5.9e6]),
        c_i=np.array([2.1e7, 1.8e7, 1.7e7]),
        r_h=np.array([1.2e-3, 1.5e-3, 1.6e-3]),
        rho_b=np.array([10.3, 12.0]),
    )


def test_three_sections_give_the_corrected_eqs_76_to_78():
    rc = three()
    r1, r2, rb = 1 / rc.r1, 1 / rc.r2, rc.rho_b
    k = rc.shell_matrix()
    # eq 76': C_s1 dT_s1/dt = -(rho_11 + rho_21 + rho_B12) T_s1 + rho_B12 T_s2 + rho_21 T_A + rho_11 T_I1
    # eq 77': the middle section has both neighbours: -(rho_12 + rho_22 + rho_B12 + rho_B23) T_s2 + ...
    want = np.array(
        [
            [r1[0] + r2[0] + rb[0], -rb[0], 0.0],
            [-rb[0], r1[1] + r2[1] + rb[0] + rb[1], -rb[1]],
            [0.0, -rb[1], r1[2] + r2[2] + rb[1]],
        ]
    )
    np.testing.assert_allclose(k, want, rtol=1e-15)
    assert np.allclose(k, k.T) and np.all(np.linalg.eigvalsh(k) > 0)  # symmetric, grounded
    a, b = rc.network()
    ts, ti, amb = np.array([250.0, 240.0, 230.0]), np.array([900.0, 950.0, 1000.0]), 25.0
    q = np.zeros(3)
    dts = (a @ np.concatenate([ti, ts]) + b @ np.concatenate([q, [amb]]))[3:]
    by_hand = (-(r1 + r2) * ts + r2 * amb + r1 * ti + rc.axial_heat(ts)) / rc.c_s
    np.testing.assert_allclose(dts, by_hand, rtol=1e-12)


def test_the_network_conserves_energy_axial_heat_moves_it_only():
    rc = three()
    a, b = rc.network()
    rng = np.random.default_rng(3)
    x = rng.uniform(100.0, 1200.0, 6)
    q = rng.uniform(1e5, 3e5, 3)
    amb = 25.0
    dx = a @ x + b @ np.concatenate([q, [amb]])
    c = np.concatenate([rc.c_i, rc.c_s])
    stored_rate = float(c @ dx)  # d/dt sum C T
    loss = float(np.sum((x[3:] - amb) / rc.r2))
    assert stored_rate == pytest.approx(q.sum() - loss, rel=1e-12)
    assert rc.axial_heat(x[3:]).sum() == pytest.approx(0.0, abs=1e-9)


def test_heat_flows_along_the_shell_from_the_hot_neighbour_to_the_cold():
    rc = three()
    cold_middle = np.array([300.0, 200.0, 300.0])
    ax = rc.axial_heat(cold_middle)
    assert ax[1] > 0 and ax[0] < 0 and ax[2] < 0  # the middle one gains from both sides
    assert ax[1] == pytest.approx(100.0 * (rc.rho_b[0] + rc.rho_b[1]))
    a, _ = rc.network()
    assert np.all(a[3:, 3:][~np.eye(3, dtype=bool)] >= 0)  # a hotter neighbour only ever heats


def test_steady_state_is_an_equilibrium_and_without_coupling_the_series_chain():
    rc = three()
    q = np.array([2.0e5, 2.6e5, 1.5e5])
    ti, ts = rc.steady_state(q, 25.0)
    a, b = rc.network()
    dx = a @ np.concatenate([ti, ts]) + b @ np.concatenate([q, [25.0]])
    assert np.max(np.abs(dx)) < 1e-10
    np.testing.assert_allclose(rc.quasi_steady(ts, 25.0)[0], ti, rtol=1e-12)  # its inverse
    lone = SectionRC(rc.r1, rc.r2, rc.c_s, rc.c_i, rc.r_h, np.zeros(2))
    ti0, ts0 = lone.steady_state(q, 25.0)
    np.testing.assert_allclose(ts0, 25.0 + rc.r2 * q, rtol=1e-12)
    np.testing.assert_allclose(ti0, ts0 + rc.r1 * q, rtol=1e-12)
    # coupling pulls the hot middle section's shell towards its neighbours
    assert ts[1] < ts0[1] and ts[2] > ts0[2]


def test_a_bare_2_5_m_section_from_geometry_matches_the_formulas():
    rc = section_rc_from_geometry([0.0, 2.5, 5.0], [piece(0.0, 5.0)])
    r_ref = math.log(2.25 / 2.05) / (2 * math.pi * 2.5 * 2.5)
    r_st = math.log(2.29 / 2.25) / (2 * math.pi * 2.5 * 45.0)
    np.testing.assert_allclose(rc.r1, r_ref + r_st, rtol=1e-12)
    np.testing.assert_allclose(rc.r2, 1 / (30.0 * 2 * math.pi * 2.29 * 2.5), rtol=1e-12)
    np.testing.assert_allclose(rc.r_h, r_ref / 2, rtol=1e-12)
    np.testing.assert_allclose(rc.c_s, math.pi * (2.29**2 - 2.25**2) * 2.5 * 7850 * 520, rtol=1e-12)
    # centre to centre through 2.5 m of steel
    assert rc.rho_b[0] == pytest.approx(45.0 * math.pi * (2.29**2 - 2.25**2) / 2.5, rel=1e-12)
    assert 1 / rc.r1[0] == pytest.approx(417.5, rel=1e-3) and 1 / rc.r2[0] == pytest.approx(1079, rel=1e-3)


def test_pieces_of_a_section_add_their_conductances_and_capacities():
    # a thicker shell over half the section (a tyre): conductances add, axial halves in series
    split = section_rc_from_geometry([0.0, 2.5, 5.0], [piece(0.0, 1.25, 0.08), piece(1.25, 5.0)])
    whole = section_rc_from_geometry([0.0, 2.5], [piece(0.0, 2.5)])
    thick = section_rc_from_geometry([0.0, 2.5], [piece(0.0, 2.5, 0.08)])
    assert split.c_s[0] == pytest.approx(0.5 * (whole.c_s[0] + thick.c_s[0]), rel=1e-12)
    assert 1 / split.r2[0] == pytest.approx(0.5 * (1 / whole.r2[0] + 1 / thick.r2[0]), rel=1e-12)
    a_thin, a_thick = math.pi * (2.29**2 - 2.25**2), math.pi * (2.33**2 - 2.25**2)
    want = 1 / (1.25 / (45 * a_thin) + 1.25 / (45 * a_thin))  # centres at 1.25 and 3.75 m
    assert split.rho_b[0] == pytest.approx(want, rel=1e-12) and a_thick > a_thin


def test_gaps_and_bad_values_are_refused():
    with pytest.raises(ValueError, match="not covered"):
        section_rc_from_geometry([0.0, 2.5, 5.0], [piece(0.0, 4.0)])
    with pytest.raises(ValueError, match="rho_b"):
        SectionRC(np.ones(3), np.ones(3), np.ones(3), np.ones(3), 0.5 * np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="r_h"):
        SectionRC(np.ones(2), np.ones(2), np.ones(2), np.ones(2), np.ones(2), np.ones(1))
    with pytest.raises(ValueError, match="r2"):
        SectionRC(np.ones(2), np.array([1.0, -1.0]), np.ones(2), np.ones(2), 0.5 * np.ones(2), np.ones(1))
