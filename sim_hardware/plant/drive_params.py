"""The drive train's parameters for the simulated plant (sim_hardware/plant/drive.py): the PMDC
motor (thesis Table 2), the kiln's load (eqs 49-51 with errata 6 and 7; Table 1 for the
production kiln) and the amplifier, with the factories of the lab and the production kiln."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from kilnd.algorithms.profile import Profile

__all__ = [
    "G",
    "AmplifierParams",
    "KilnLoadParams",
    "MotorParams",
    "lab_kiln_estimate",
    "lab_kiln_load",
    "table1_amplifier",
    "table1_kiln_load",
]

G = 9.81  # m/s2, as in the thesis
_RPM = 60.0 / (2.0 * math.pi)  # rad/s -> rpm
_COS30 = math.cos(math.radians(30.0))


@dataclass(frozen=True)
class MotorParams:
    """PMDC motor, thesis Table 2 defaults (SI units)."""

    j_m: float = 0.1590  # kg m2
    b: float = 3.9323e-4  # N m s/rad
    l_a: float = 3.5e-3  # H
    r_a: float = 1.65  # ohm
    k_e: float = 3.0291  # V s/rad
    k_t: float = 3.0291  # N m/A

    def __post_init__(self) -> None:
        for name in ("j_m", "l_a", "r_a", "k_e", "k_t"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        if not self.b >= 0.0:
            raise ValueError("b must be >= 0")


@dataclass(frozen=True, kw_only=True)
class KilnLoadParams:
    """Kiln, burden and gear as seen by the drive (eqs 48-51, errata 6-7).

    gear_ratio n (motor turns per kiln turn), j_kiln (kg m2, kiln side), radius_m (radius at
    which the burden slides on the wall), burden_mass_kg m_v (or `burden_profile`: m_v over
    simulated time), mu_c, burden_angle_rad theta_r, kiln_weight_n P, mu_brg, bearing_arm_l,
    bearing_arm_k (l, k of eq 50).

    Extensions (defaults leave eqs 48-51 as they are):
    breakaway_ratio: Coulomb torque multiplier at standstill, decaying as exp(-(w/w_s)^2) with
        w_s = stribeck_kiln_rpm (start-up torque "2.5 x full load" in the thesis is 2.5).
    sign_eps_kiln_rpm: width of the smooth sign (see module docstring).
    unbalance_kg_m: m*e of an eccentric kiln; adds m e g sin(theta_kiln + phase) / n at the motor
        (position-dependent, not dissipative).
    load_noise_std_nm, load_noise_tau_s: burden "avalanche" torque noise at the motor shaft,
        a first-order (Ornstein-Uhlenbeck) process drawn from the plant's rng once per step().
    """

    gear_ratio: float = 112.0 / 12.0
    j_kiln: float
    radius_m: float
    burden_mass_kg: float
    mu_c: float
    burden_angle_rad: float
    kiln_weight_n: float
    mu_brg: float = 0.001
    bearing_arm_l: float = 0.19
    bearing_arm_k: float = 0.05
    burden_profile: Profile | None = field(default=None, compare=False)
    breakaway_ratio: float = 1.0
    stribeck_kiln_rpm: float = 0.05
    sign_eps_kiln_rpm: float = 0.001
    unbalance_kg_m: float = 0.0
    unbalance_phase_rad: float = 0.0
    load_noise_std_nm: float = 0.0
    load_noise_tau_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.gear_ratio > 0.0:
            raise ValueError("gear_ratio must be > 0")
        for name in (
            "j_kiln",
            "radius_m",
            "burden_mass_kg",
            "mu_c",
            "kiln_weight_n",
            "mu_brg",
            "bearing_arm_l",
            "bearing_arm_k",
            "unbalance_kg_m",
            "load_noise_std_nm",
        ):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0")
        if not self.breakaway_ratio >= 1.0:
            raise ValueError("breakaway_ratio must be >= 1")
        for name in ("stribeck_kiln_rpm", "sign_eps_kiln_rpm", "load_noise_tau_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")

    def j_eq(self, j_m: float) -> float:
        """Inertia at the motor shaft, J_m + J_kiln / n^2 (eq 49, erratum 6)."""
        return j_m + self.j_kiln / self.gear_ratio**2

    def burden_at(self, t: float) -> float:
        if self.burden_profile is not None:
            return max(self.burden_profile.value(t), 0.0)
        return self.burden_mass_kg

    def burden_friction_force_n(self, burden_kg: float | None = None) -> float:
        """|F_w| = mu_c m_v g cos(theta_r), N (eq 51 corrected)."""
        m = self.burden_mass_kg if burden_kg is None else burden_kg
        return self.mu_c * m * G * math.cos(self.burden_angle_rad)

    def bearing_torque_nm(self) -> float:
        """|T| of eq 50 at the kiln, N m."""
        return (
            2.0 * self.mu_brg * (self.kiln_weight_n / 2.0) * _COS30 * ((self.bearing_arm_l + self.bearing_arm_k) / 2.0)
        )

    def coulomb_torque_motor_nm(self, burden_kg: float | None = None) -> float:
        """|T_load| at the motor shaft while turning, (F_w R + T) / n, N m."""
        return (self.burden_friction_force_n(burden_kg) * self.radius_m + self.bearing_torque_nm()) / self.gear_ratio

    def omega_eps_motor(self) -> float:
        return self.sign_eps_kiln_rpm / _RPM * self.gear_ratio

    def load_torque_motor_nm(self, omega_m: float, theta_m: float = 0.0, t: float = 0.0) -> float:
        """Reference (noise-free) load torque at the motor shaft, N m, same law as the plant."""
        tc = self.coulomb_torque_motor_nm(self.burden_at(t))
        if self.breakaway_ratio != 1.0:
            ws = self.stribeck_kiln_rpm / _RPM * self.gear_ratio
            tc *= 1.0 + (self.breakaway_ratio - 1.0) * math.exp(-((omega_m / ws) ** 2))
        out = tc * math.tanh(omega_m / self.omega_eps_motor())
        if self.unbalance_kg_m:
            out += (self.unbalance_kg_m * G / self.gear_ratio) * math.sin(
                theta_m / self.gear_ratio + self.unbalance_phase_rad
            )
        return out


@dataclass(frozen=True)
class AmplifierParams:
    """Drive amplifier. mode "current": command = armature current reference (A), internal current
    PI at the substep rate, crossover `current_crossover_hz`; mode "voltage": command = armature
    voltage (V). Both clamp the armature voltage to +-v_max and limit the current to +-i_max."""

    mode: Literal["current", "voltage"] = "current"
    v_max: float = 90.0
    i_max: float = 10.0
    current_crossover_hz: float = 1000.0

    def __post_init__(self) -> None:
        if self.mode not in ("current", "voltage"):
            raise ValueError(f"mode must be 'current' or 'voltage', got {self.mode!r}")
        if not (self.v_max > 0.0 and self.i_max > 0.0 and self.current_crossover_hz > 0.0):
            raise ValueError("v_max, i_max and current_crossover_hz must be > 0")


# ------------------------------------------------------------------------------------ factories
def _annulus(r_in: float, r_out: float, length: float, rho: float) -> tuple[float, float]:
    """(mass kg, polar inertia kg m2) of a thick-walled cylinder about its axis."""
    m = math.pi * (r_out**2 - r_in**2) * length * rho
    return m, 0.5 * m * (r_out**2 + r_in**2)


_IN = 0.0254


def lab_kiln_estimate() -> dict[str, object]:
    """Mass and inertia of the lab kiln from the geometry of design.md §7 (an estimate).

    Rotating parts, each a thick-walled cylinder (J = m (r_o^2 + r_i^2)/2), length 2.0 m:
      alumina tube 4" OD / 3.5" bore (rho 3900); potting from 2" to the pipe bore (rho 1600);
      12" NPS steel pipe, 12.75" OD, 1/4" wall (rho 7850).
    Appurtenances (assumed, not in the thesis): two steel riding rings 0.162->0.190 m x 50 mm and
    the 112-tooth driven sprocket (#40 chain, pitch circle r = 12.7 mm / (2 sin(pi/112)) = 0.226 m)
    as a 7 mm steel plate from the shell out to the pitch circle.
    """
    length = 2.0
    r_bore, r_tube = 1.75 * _IN, 2.0 * _IN
    r_pipe_o = 12.75 / 2 * _IN
    r_pipe_i = r_pipe_o - 0.25 * _IN
    parts = {
        "alumina": _annulus(r_bore, r_tube, length, 3900.0),
        "potting": _annulus(r_tube, r_pipe_i, length, 1600.0),
        "steel_pipe": _annulus(r_pipe_i, r_pipe_o, length, 7850.0),
        "riding_rings": tuple(2 * x for x in _annulus(r_pipe_o, 0.190, 0.050, 7850.0)),
        "sprocket_112t": _annulus(r_pipe_o, 0.0127 / (2 * math.sin(math.pi / 112)), 0.007, 7850.0),
    }
    mass = sum(p[0] for p in parts.values())
    j = sum(p[1] for p in parts.values())
    return {
        "parts": parts,
        "mass_kg": mass,
        "j_kiln": j,
        "bore_radius_m": r_bore,
        "shell_radius_m": r_pipe_o,
        "length_m": length,
    }


def lab_kiln_load(**overrides: object) -> KilnLoadParams:
    """Lab kiln (design.md §7): 112/12 gear, J_kiln from `lab_kiln_estimate` (~6.4 kg m2, mass
    ~360 kg), burden 3 kg of raw meal (~2.3 L at 1.3 t/m3: ~19 % of the 3.5" bore's 12.4 L)
    sliding on the alumina bore (R = 44.45 mm, mu_c = 0.4, theta_r = 35 deg), P = (kiln + burden)
    g, rollers: l = riding-ring radius 0.19 m, k = roller radius 0.05 m (assumed).
    Keyword overrides replace any field (e.g. burden_profile=..., breakaway_ratio=2.5)."""
    est = lab_kiln_estimate()
    burden = 3.0
    p = KilnLoadParams(
        gear_ratio=112.0 / 12.0,
        j_kiln=float(est["j_kiln"]),  # type: ignore[arg-type]
        radius_m=float(est["bore_radius_m"]),  # type: ignore[arg-type]
        burden_mass_kg=burden,
        mu_c=0.4,
        burden_angle_rad=math.radians(35.0),
        kiln_weight_n=(float(est["mass_kg"]) + burden) * G,  # type: ignore[arg-type]
        mu_brg=0.001,
        bearing_arm_l=0.19,
        bearing_arm_k=0.05,
    )
    return replace(p, **overrides) if overrides else p  # type: ignore[arg-type]


def table1_kiln_load(**overrides: object) -> KilnLoadParams:
    """Thesis Table 1 production kiln: n = 1076.5, R = 2.17 m, J_o = 6.978e6 kg m2, m_v = 580 t,
    mu_c = 0.4, P = 16.512 MN, l = 0.7155 m, k = 0.5475 m; with J_m = 0.159, J_eq = 6.1805
    (erratum 6). The burden angle is not in Table 1: 35 deg assumed."""
    p = KilnLoadParams(
        gear_ratio=1076.5,
        j_kiln=6.978e6,
        radius_m=2.17,
        burden_mass_kg=580e3,
        mu_c=0.4,
        burden_angle_rad=math.radians(35.0),
        kiln_weight_n=16.512e6,
        mu_brg=0.001,
        bearing_arm_l=0.7155,
        bearing_arm_k=0.5475,
    )
    return replace(p, **overrides) if overrides else p  # type: ignore[arg-type]


def table1_amplifier(mode: Literal["current", "voltage"] = "current") -> AmplifierParams:
    """An amplifier big enough to run the Table 1 kiln with the Table 2 motor (as the thesis's
    PLECS model does): ~3.8 kN m at the motor is ~1.25 kA, and 1.65 ohm * 1.25 kA + k_e * 225 rad/s
    (2 kiln rpm) is ~2.7 kV. Not a physical drive; a consistent test configuration."""
    return AmplifierParams(mode=mode, v_max=4000.0, i_max=4000.0)
