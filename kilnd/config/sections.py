"""The production kiln's part of the config, ``[sections]``: N sections along the kiln (from the
inlet), their R and C from the kiln's geometry and materials or given directly, the shell
scanner that measures them, and the observers (docs/production-kiln.md).

A config has either ``[[thermal.slices]]`` (the lab kiln: thermocouples in each slice) or
``[sections]`` (a production kiln: a shell scanner); the daemon runs the thermal task that fits.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from kilnd.algorithms.kiln_sections import AxialPiece, SectionRC, section_rc_from_geometry
from kilnd.algorithms.rc_model import Shell
from kilnd.algorithms.rise import critically_damped_gains
from kilnd.config.base import CurrentLoopInput, Finite, PositiveFloat, Strict
from kilnd.config.process import Burner
from kilnd.config.scanner import ScannerOpcua, ScannerSectors, scanner_points
from kilnd.config.thermal import Material, RiseGains
from kilnd.signals.names import BURNER_AIR, BURNER_FUEL, INLET_TEMPERATURE, OUTLET_TEMPERATURE
from kilnd.signals.points import Point

__all__ = ["KilnGeometry", "ScannerInput", "SectionKalman", "Sections", "section_points"]

NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]


def _gains(bandwidth: float) -> RiseGains:
    k1, tau = critically_damped_gains(bandwidth)
    return RiseGains(k1=round(k1, 6), k2=0.0, tau_s=round(tau, 3))


class LiningPart(Strict):
    material: str
    thickness_m: PositiveFloat


class ShellWall(Strict):
    material: str = "steel"
    thickness_m: PositiveFloat


class Zone(Strict):
    """One construction along [from_m, to_m): the lining's parts from the hot face outwards
    (the refractory; a permanent coating only if T_I is to be its surface) and the shell."""

    from_m: NonNegative
    to_m: PositiveFloat
    lining: Annotated[list[LiningPart], Field(min_length=1)]
    shell: ShellWall

    @model_validator(mode="after")
    def _ordered(self) -> Zone:
        if not self.to_m > self.from_m:
            raise ValueError(f"to_m ({self.to_m}) must exceed from_m ({self.from_m})")
        return self


class Tyre(Strict):
    """A riding ring: the scanner cannot see the shell under it (width_m), and the shell is
    thicker within shell_half_length_m of its centre."""

    position_m: NonNegative
    width_m: PositiveFloat = 1.0
    shell_thickness_m: PositiveFloat | None = None
    shell_half_length_m: PositiveFloat = 1.5


class Hidden(Strict):
    """A band the scanner cannot see (the girth gear, a blocked view)."""

    position_m: NonNegative
    width_m: PositiveFloat


class KilnGeometry(Strict):
    shell_inner_radius_m: PositiveFloat
    h_air: PositiveFloat = 30.0  # W/m2/K, shell to ambient (radiation and convection together)
    zones: Annotated[list[Zone], Field(min_length=1)]
    tyres: list[Tyre] = []
    hidden: list[Hidden] = []


class SectionValues(Strict):
    r1: PositiveFloat  # K/W, hot face to shell
    r2: PositiveFloat  # K/W, shell to ambient
    c_s: PositiveFloat  # J/K, shell
    c_i: PositiveFloat  # J/K, lining
    r_h: PositiveFloat | None = None  # K/W, hot face to mid-lining (default r1/2)


class ScannerInput(Strict):
    """Which shell scanner of ``[devices]`` measures the sections (a ``scanner-opcua``, or the
    coarse profile of a ``scanner-sectors``: kilnd.config.scanner, whose ``scanner_points``
    give the task its profile point), and how its profile is reduced to sections. The profile
    carries kiln metres from the inlet: the scanner's calibration is its device's."""

    device: str = "scanner"
    # below: the section is uncertain (a tyre hides half of a 2.5 m section: still good)
    min_coverage: Annotated[float, Field(gt=0, le=1)] = 0.4
    min_points: Annotated[int, Field(ge=1)] = 3  # below: no value (bad)
    max_jump_c: PositiveFloat = 3.0  # a section mean jumping more in one revolution is held
    persist: Annotated[int, Field(ge=1)] = 10  # ... until the new level has lasted this many
    timeout_s: PositiveFloat = 180.0  # no revolution for this long: the scanner is lost

    @model_validator(mode="before")
    @classmethod
    def _moved(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key in ("channel", "capacity", "offset_m", "scale"):
                if key in data:
                    raise ValueError(
                        f"'{key}' is the scanner device's now: set it in [devices.{data.get('device', 'scanner')}] "
                        "(its capacity, its calibration); see docs/scanner.md"
                    )
        return data


class SectionKalman(Strict):
    """The network Kalman filter (kilnd.algorithms.section_kalman.NetworkKalman). The heat into
    the lining is a random walk: it can change by q_change_w_per_m (W per metre of kiln) in an
    hour; sigma_ts_c is the section mean's noise."""

    lining: Literal["tnet", "face"] = "tnet"
    sigma_ts_c: PositiveFloat = 0.5
    q_change_w_per_m: PositiveFloat = 8000.0
    band: Annotated[int, Field(ge=0, le=20)] = 2
    uncertain_std_c: PositiveFloat = 100.0  # a T_I hat with a larger std is published uncertain


class Sections(Strict):
    length_m: PositiveFloat
    count: Annotated[int, Field(ge=1, le=2000)] | None = None  # equal sections ...
    edges_m: list[NonNegative] | None = None  # ... or their edges, from 0 to length_m
    geometry: KilnGeometry | None = None  # R and C from geometry and materials ...
    rc: list[SectionValues] | None = None  # ... or given, one per section
    rho_b: list[NonNegative] | None = None  # W/K between neighbours, with rc
    ambient_c: Finite = 25.0
    settle_s: NonNegative = 3600.0  # virtual signals 'uncertain' until then
    max_hold_s: Annotated[float, Field(gt=0)] = 600.0  # a section without data longer: bad
    dt_max_s: PositiveFloat = 120.0  # the longest revolution the observers must take (1 rpm, one missed)
    revolution_s: PositiveFloat | None = None  # nominal; default 60 / drive.speed_ref_rpm
    scanner: ScannerInput = ScannerInput()
    inlet: CurrentLoopInput | None = None  # gas temperature at the feed end
    outlet: CurrentLoopInput | None = None  # hood / burner-end pyrometer
    method: Literal["rise", "kalman"] = "kalman"
    ti_observer: RiseGains = _gains(2e-4)
    q_observer: RiseGains = _gains(1e-4)
    kalman: SectionKalman = SectionKalman()
    tyre_quality: Literal["uncertain", "good"] = "uncertain"  # estimates of tyre sections

    @model_validator(mode="after")
    def _consistent(self) -> Sections:
        if (self.count is None) == (self.edges_m is None):
            raise ValueError("give exactly one of 'count' (equal sections) or 'edges_m'")
        if self.edges_m is not None:
            e = self.edges_m
            if len(e) < 2 or any(b <= a for a, b in zip(e, e[1:])):
                raise ValueError("edges_m must be at least two increasing positions")
            if abs(e[0]) > 1e-9 or abs(e[-1] - self.length_m) > 1e-6:
                raise ValueError(f"edges_m must run from 0 to length_m ({self.length_m:g})")
        n = self.n
        if (self.geometry is None) == (self.rc is None):
            raise ValueError("give exactly one of 'geometry' or 'rc' (values per section)")
        if self.rc is not None:
            if len(self.rc) != n:
                raise ValueError(f"rc has {len(self.rc)} rows for {n} sections")
            if self.rho_b is None or len(self.rho_b) != n - 1:
                raise ValueError(f"with rc, rho_b needs {n - 1} values (one per pair of neighbours)")
        elif self.rho_b is not None:
            raise ValueError("rho_b goes with rc; the geometry gives it")
        if self.geometry is not None:
            self._check_zones(self.geometry)
        return self

    def _check_zones(self, geo: KilnGeometry) -> None:
        zones = sorted(geo.zones, key=lambda z: z.from_m)
        if abs(zones[0].from_m) > 1e-9 or abs(zones[-1].to_m - self.length_m) > 1e-6:
            raise ValueError(f"geometry.zones must cover 0..{self.length_m:g} m")
        for a, b in zip(zones, zones[1:]):
            if abs(a.to_m - b.from_m) > 1e-6:
                raise ValueError(f"geometry.zones must be contiguous: {a.to_m:g} m then {b.from_m:g} m")
        edges = self.edges()
        for z in zones[1:]:
            # A section across a lining change averages two linings: 40 K of bias measured.
            if np.min(np.abs(edges - z.from_m)) > 1e-6:
                raise ValueError(f"the lining changes at {z.from_m:g} m, which is not a section edge")
        bands: list[Tyre | Hidden] = [*geo.tyres, *geo.hidden]
        for t in bands:
            if not 0.0 <= t.position_m <= self.length_m:
                raise ValueError(f"position {t.position_m:g} m is outside the kiln (0..{self.length_m:g} m)")

    @property
    def n(self) -> int:
        return self.count if self.count is not None else len(self.edges_m or ()) - 1

    def edges(self) -> np.ndarray:
        if self.edges_m is not None:
            return np.array(self.edges_m, dtype=float)
        return np.linspace(0.0, self.length_m, self.n + 1)

    def centres(self) -> np.ndarray:
        e = self.edges()
        return 0.5 * (e[:-1] + e[1:])

    def nominal_revolution_s(self, speed_ref_rpm: float) -> float:
        if self.revolution_s is not None:
            return self.revolution_s
        return 60.0 / speed_ref_rpm if speed_ref_rpm > 0 else 30.0

    def q_heat(self) -> np.ndarray:
        """The Kalman filter's heat-rate density per section, W^2/s."""
        change = self.kalman.q_change_w_per_m * np.diff(self.edges())
        return change**2 / 3600.0

    # ------------------------------------------------------------------ R and C
    def axial_pieces(self, materials: dict[str, Material]) -> list[AxialPiece]:
        """The kiln cut into pieces of one construction (zones, split where a tyre's thicker
        shell begins and ends)."""
        geo = self.geometry
        assert geo is not None
        cuts = {0.0, self.length_m}
        for z in geo.zones:
            cuts |= {z.from_m, z.to_m}
        thick = [t for t in geo.tyres if t.shell_thickness_m is not None]
        for t in thick:
            cuts |= {
                max(0.0, t.position_m - t.shell_half_length_m),
                min(self.length_m, t.position_m + t.shell_half_length_m),
            }
        pts = sorted(cuts)
        pieces = []
        r_si = geo.shell_inner_radius_m
        for a, b in zip(pts, pts[1:]):
            if b - a <= 1e-9:
                continue
            mid = 0.5 * (a + b)
            zone = next(z for z in geo.zones if z.from_m <= mid < z.to_m)
            t_sh = zone.shell.thickness_m
            for t in thick:
                if abs(mid - t.position_m) < t.shell_half_length_m:
                    t_sh = max(t_sh, t.shell_thickness_m or 0.0)
            lining = []
            r = r_si - sum(p.thickness_m for p in zone.lining)
            if not r > 0:
                raise ValueError(f"the lining at {mid:g} m is thicker than the shell's radius")
            for part in zone.lining:
                m = materials[part.material]
                lining.append(Shell(r, r + part.thickness_m, m.k, m.rho, m.cp))
                r += part.thickness_m
            st = materials[zone.shell.material]
            shell = Shell(r_si, r_si + t_sh, st.k, st.rho, st.cp)
            pieces.append(AxialPiece(a, b, tuple(lining), shell, geo.h_air))
        return pieces

    def section_rc(self, materials: dict[str, Material]) -> SectionRC:
        """Every section's R and C: given, or from the geometry and materials."""
        if self.rc is not None:
            return SectionRC.from_values([r.model_dump() for r in self.rc], self.rho_b or [])
        return section_rc_from_geometry(self.edges(), self.axial_pieces(materials))

    # ------------------------------------------------------------------ what the scanner sees
    def hidden_bands(self) -> list[tuple[float, float]]:
        """(centre, width) of every band the scanner cannot see: the tyres and the hidden ones."""
        if self.geometry is None:
            return []
        bands: list[Tyre | Hidden] = [*self.geometry.tyres, *self.geometry.hidden]
        return [(b.position_m, b.width_m) for b in bands]

    def blocked_fraction(self) -> np.ndarray:
        """The fraction of each section the scanner cannot see (tyres, hidden bands)."""
        e = self.edges()
        out = np.zeros(self.n)
        for centre, width in self.hidden_bands():
            lo, hi = centre - width / 2, centre + width / 2
            out += np.clip(np.minimum(e[1:], hi) - np.maximum(e[:-1], lo), 0.0, None)
        return np.minimum(out / np.diff(e), 1.0)

    def tyre_sections(self) -> np.ndarray:
        """Bool (N,): sections a tyre covers (partly): their estimates carry its hidden band."""
        e = self.edges()
        out = np.zeros(self.n, dtype=bool)
        for t in [] if self.geometry is None else self.geometry.tyres:
            lo, hi = t.position_m - t.width_m / 2, t.position_m + t.width_m / 2
            out |= (e[1:] > lo) & (e[:-1] < hi)
        return out

    def inputs(self):
        """(field path, channel reference) of every device channel [sections] uses (the scanner's
        are its device's: kilnd.config.scanner.scanner_inputs)."""
        if self.inlet is not None:
            yield "sections.inlet", self.inlet
        if self.outlet is not None:
            yield "sections.outlet", self.outlet


def _loop(key: str, ref: CurrentLoopInput) -> Point:
    params = {"low": ref.span.low, "high": ref.span.high, "shunt_ohm": ref.shunt_ohm}
    return Point(key, "current_4_20", ref.device, ref.channel, ref.span.unit, params)


def section_points(sections: Sections, burner: Burner, devices: dict[str, Any]) -> list[Point]:
    """The section task's inputs: the scanner device's points (its profile, and a sector
    scanner's loops: kilnd.config.scanner.scanner_points), the burner's flows, inlet and outlet."""
    name = sections.scanner.device
    pts = scanner_points({name: devices[name]}) if name in devices else []
    pts += [_loop(BURNER_FUEL, burner.fuel), _loop(BURNER_AIR, burner.air)]
    if sections.inlet is not None:
        pts.append(_loop(INLET_TEMPERATURE, sections.inlet))
    if sections.outlet is not None:
        pts.append(_loop(OUTLET_TEMPERATURE, sections.outlet))
    return pts


def _scanner_problems(cfg) -> list[str]:
    """[sections.scanner] names a scanner device; a scanner-opcua's blocked bands cover every
    band the geometry hides (else the tyres' points count as dropouts)."""
    s: Sections = cfg.sections
    name = s.scanner.device
    dev = cfg.devices.get(name)
    if not isinstance(dev, (ScannerOpcua, ScannerSectors)):
        what = "is not in [devices]" if dev is None else f"is a {dev.model}, not a shell scanner"
        return [f"sections.scanner.device: '{name}' {what} (scanner-opcua or scanner-sectors)"]
    if not isinstance(dev, ScannerOpcua) or s.geometry is None:
        return []
    out = []
    blocked = dev.checks.blocked_m
    for centre, width in s.hidden_bands():
        lo, hi = centre - width / 2, centre + width / 2
        if not any(b0 <= lo + 1e-3 and b1 >= hi - 1e-3 for b0, b1 in blocked):
            out.append(
                f"devices.{name}.checks.blocked_m: no band covers {lo:g}-{hi:g} m, which [sections.geometry] "
                "hides from the scanner (a tyre, the girth gear): its points would count as dropouts"
            )
    return out


def section_problems(cfg) -> list[str]:
    """Cross-table checks of [sections] (materials, stability of the RISE gains at dt_max_s)."""
    from kilnd.config.checks import gain_problem

    s: Sections | None = cfg.sections
    if s is None:
        return []
    out = []
    if s.geometry is not None:
        for i, z in enumerate(s.geometry.zones):
            parts: list[LiningPart | ShellWall] = [*z.lining, z.shell]
            for j, part in enumerate(parts):
                where = f"lining[{j}]" if j < len(z.lining) else "shell"
                if part.material not in cfg.materials:
                    out.append(
                        f"sections.geometry.zones[{i}].{where}.material: unknown material "
                        f"'{part.material}' (not in [materials])"
                    )
    if s.method == "rise":
        for name in ("ti_observer", "q_observer"):
            g = getattr(s, name)
            msg = gain_problem(s.dt_max_s, g.k1, g.tau_s)
            if msg:
                out.append(f"sections.{name}: {msg} (dt_max_s: the longest revolution period)")
    if not out:
        try:
            s.section_rc(cfg.materials)
        except ValueError as exc:
            out.append(f"sections: {exc}")
    if cfg.drive.speed_ref_rpm > 0 and s.dt_max_s < 60.0 / cfg.drive.speed_ref_rpm - 1e-9:
        out.append(
            f"sections.dt_max_s: {s.dt_max_s:g} s is shorter than one revolution at the drive's "
            f"speed_ref_rpm ({60.0 / cfg.drive.speed_ref_rpm:g} s)"
        )
    return out + _scanner_problems(cfg)
