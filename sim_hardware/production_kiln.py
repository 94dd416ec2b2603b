"""The simulated production kiln assembled from a kilnd config with ``[sections]``: the fine wall
plant (sim_hardware/plant/kiln_shell.py) built from the config's geometry, the burning zone and
coating (burning_zone.py), the shell scanner (scanner.py), the burner's flows and the inlet and
outlet temperatures; the kiln's rotation from the drive train or a speed profile.

`ProductionKiln.advance(dt)` steps the wall, the zone and the coating (substeps of at most
``sim.kiln.step_s``) and returns the scanner's image when a revolution ended; the truth per
section is `section_ti`, `section_q`, `section_ts` (and `section_ts_seen`, what the scanner can
see of it). The in-process backend (sim_hardware/production.py) and the bench's wall-clock kiln
(sim_hardware.wiring.WallClockKiln) advance it; `KilnScannerSource` serves `kiln.scanner.latest`
to the scanner's emulators.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from kilnd.algorithms.profile import Profile
from kilnd.algorithms.rc_model import shell_capacitance, shell_resistance
from kilnd.config.root import KilndConfig
from kilnd.config.sim_kiln import SimKiln
from kilnd.runtime.backends import BackendError
from sim_hardware.kiln import SimDrive
from sim_hardware.plant.burner import MassFlowController
from sim_hardware.plant.burning_zone import BurningZone, ZoneParams
from sim_hardware.plant.kiln_shell import ShellCells, ShellPlant
from sim_hardware.plant.scanner import ScanImage, ScannerParams, ShellScanner
from sim_hardware.plant.sensors import CurrentLoop4_20
from sim_hardware.scanner_source import Revolution

__all__ = [
    "DriveRotation",
    "KilnScannerSource",
    "ProductionKiln",
    "SpeedProfileRotation",
    "build_cells",
    "no_advance",
]


def _radial(parts, r_a: float, r_b: float, ell: float) -> tuple[float, float, float]:
    """(R, C, k A) of the lining between radii r_a < r_b: parts are (r_in, r_out, material)."""
    r = c = ka = 0.0
    for lo, hi, m in parts:
        a, b = max(lo, r_a), min(hi, r_b)
        if b > a:
            r += shell_resistance(a, b, ell, m.k)
            c += shell_capacitance(a, b, ell, m.rho, m.cp)
            ka += math.pi * (b * b - a * a) * m.k
    return r, c, ka


def build_cells(cfg: KilndConfig) -> tuple[ShellCells, np.ndarray]:
    """The plant's cells (``sim.kiln.refine`` per section) from [sections.geometry] and
    [materials], and the section (0-based) of each cell."""
    s = cfg.sections
    if s is None or s.geometry is None:
        raise BackendError("the simulated production kiln needs [sections.geometry] (not R and C given directly)")
    sk = (cfg.sim.kiln if cfg.sim is not None else None) or SimKiln()
    geo, mats = s.geometry, cfg.materials
    if sk.coating_material not in mats:
        raise BackendError(f"sim.kiln.coating_material: unknown material '{sk.coating_material}' (not in [materials])")
    edges = s.edges()
    sub = np.linspace(0.0, 1.0, sk.refine + 1)
    cell_edges = np.concatenate([edges[i] + (edges[i + 1] - edges[i]) * sub[:-1] for i in range(s.n)] + [edges[-1:]])
    z = 0.5 * (cell_edges[:-1] + cell_edges[1:])
    ell = np.diff(cell_edges)
    section = np.repeat(np.arange(s.n), sk.refine)
    cols: dict[str, list[float]] = {k: [] for k in ("r_ri", "r_so", "r_b1", "r_b2", "c_b1", "c_b2", "ka_b1", "ka_b2")}
    k_st, rhocp_st, r_air = [], [], []
    r_si = geo.shell_inner_radius_m
    for zj, lj in zip(z, ell):
        zone = next(zn for zn in geo.zones if zn.from_m <= zj < zn.to_m or zj == zn.to_m == s.length_m)
        r = r_si - sum(p.thickness_m for p in zone.lining)
        parts = []
        for p in zone.lining:
            parts.append((r, r + p.thickness_m, mats[p.material]))
            r += p.thickness_m
        r_ri = r_si - sum(p.thickness_m for p in zone.lining)
        r_mid = 0.5 * (r_ri + r_si)
        rb1, cb1, kab1 = _radial(parts, r_ri, r_mid, lj)
        rb2, cb2, kab2 = _radial(parts, r_mid, r_si, lj)
        t_sh, h = zone.shell.thickness_m, geo.h_air * sk.h_factor
        for t in geo.tyres:
            if t.shell_thickness_m is not None and abs(zj - t.position_m) < t.shell_half_length_m:
                t_sh = max(t_sh, t.shell_thickness_m)
            if abs(zj - t.position_m) <= t.width_m / 2:
                h *= sk.tyre_h_factor
        st = mats[zone.shell.material]
        r_so = r_si + t_sh
        for key, v in zip(cols, (r_ri, r_so, rb1, rb2, cb1, cb2, kab1, kab2)):
            cols[key].append(v)
        k_st.append(st.k)
        rhocp_st.append(st.rho * st.cp)
        r_air.append(1.0 / (h * 2.0 * math.pi * r_so * lj))
    coat = mats[sk.coating_material]
    arr = {k: np.array(v) for k, v in cols.items()}
    cells = ShellCells(
        z=z,
        ell=ell,
        r_ri=arr["r_ri"],
        r_si=np.full(z.shape, r_si),
        r_so=arr["r_so"],
        r_b1=arr["r_b1"],
        r_b2=arr["r_b2"],
        c_b1=arr["c_b1"],
        c_b2=arr["c_b2"],
        ka_b1=arr["ka_b1"],
        ka_b2=arr["ka_b2"],
        k_steel=np.array(k_st),
        rhocp_steel=np.array(rhocp_st),
        r_air=np.array(r_air),
        coating=(coat.k, coat.rho * coat.cp),
        h_gas=sk.h_gas,
    )
    return cells, section


class DriveRotation:
    """The kiln's rotation from the simulated drive train (advanced by the drive task)."""

    def __init__(self, drive: SimDrive, gear_ratio: float) -> None:
        self.plant = drive.plant
        self.gear = gear_ratio

    def advance(self, dt: float) -> None:
        pass  # the drive task advances the drive plant

    @property
    def rpm(self) -> float:
        return float(self.plant.kiln_rpm)

    @property
    def turns(self) -> float:
        """Revolutions since the start, from the motor's angle."""
        return float(self.plant.theta_m) / (2.0 * math.pi * self.gear)


class SpeedProfileRotation:
    """A kiln turning at a given speed profile (kiln rpm over plant time, linear between the
    points): for runs of hours without the 1 kHz drive train (benchmarks, tests)."""

    def __init__(self, points: list[tuple[float, float]]) -> None:
        self.t_pts = np.array([p[0] for p in points], dtype=float)
        self.rpm_pts = np.array([p[1] for p in points], dtype=float)
        self.t = 0.0
        self.turns = 0.0

    @property
    def rpm(self) -> float:
        return float(np.interp(self.t, self.t_pts, self.rpm_pts))

    def advance(self, dt: float) -> None:
        mid = float(np.interp(self.t + dt / 2, self.t_pts, self.rpm_pts))
        self.turns += mid * dt / 60.0
        self.t += dt


class ProductionKiln:
    """The thermal side of the simulated production kiln, advanced by the thermal task.
    rotation: DriveRotation (the daemon) or SpeedProfileRotation."""

    def __init__(self, cfg: KilndConfig, rotation, rng: np.random.Generator) -> None:
        s, sim = cfg.sections, cfg.sim
        assert s is not None and sim is not None and s.geometry is not None
        self.sk = sk = sim.kiln or SimKiln()
        self.cfg = cfg
        self.rotation = rotation
        self.n = s.n
        self.cells, self.section = build_cells(cfg)
        self._counts = np.bincount(self.section, minlength=self.n).astype(float)
        self.zone = BurningZone(
            ZoneParams(
                length_m=s.length_m,
                t_inlet_c=sk.t_inlet_c,
                t_outlet_c=sk.t_outlet_c,
                peak_c=sk.peak_c,
                peak_width_m=sk.peak_width_m,
                distance_m=sk.distance_m,
                fuel_shift_m=sk.fuel_shift_m,
                speed_shift_m=sk.speed_shift_m,
                tau_s=sk.tau_s,
                coating_max_m=sk.coating_max_m,
                coating_width_m=sk.coating_width_m,
                coating_build_s=sk.coating_build_s,
                coating_erode_s=sk.coating_erode_s,
            ),
            self.cells.z,
        )
        b = cfg.burner
        steady = sim.start == "steady"
        fuel_p, air_p = Profile(list(sim.fuel_profile)), Profile(list(sim.air_profile))
        self.fuel_nominal = fuel_p.value(0.0)
        self.speed_nominal = cfg.drive.speed_ref_rpm
        self.fuel = MassFlowController(
            fuel_p, sim.mfc_time_constant_s, b.fuel.span.high, initial_flow=self.fuel_nominal if steady else 0.0
        )
        self.air = MassFlowController(
            air_p, sim.mfc_time_constant_s, b.air.span.high, initial_flow=air_p.value(0.0) if steady else 0.0
        )
        self.fuel_loop = CurrentLoop4_20((b.fuel.span.low, b.fuel.span.high), sim.flow_noise_ma, rng)
        self.air_loop = CurrentLoop4_20((b.air.span.low, b.air.span.high), sim.flow_noise_ma, rng)
        self.inlet_loop = self.outlet_loop = None
        for which, ref, noise in (("inlet", s.inlet, sk.inlet_noise_c), ("outlet", s.outlet, sk.outlet_noise_c)):
            if ref is not None:
                lo, hi = ref.span.low, ref.span.high
                setattr(self, f"{which}_loop", CurrentLoop4_20((lo, hi), noise * 16.0 / (hi - lo), rng))
        self.plant = ShellPlant(self.cells, s.ambient_c)
        self._losses = sorted(sk.coating_loss, key=lambda e: e.at_s)
        self._next_loss = 0
        if steady:
            self.zone.settle(1.0, 1.0)
            self.plant.set_coating(self.zone.coating_equilibrium())
            self.plant.steady(self.zone.t_drv(self.fuel_ratio))
        self.t_drv = self.zone.t_drv(self.fuel_ratio)
        self.scanner = ShellScanner(self._scanner_params(cfg, sk), np.random.default_rng(rng.integers(2**63)))
        self.t = 0.0

    @staticmethod
    def _scanner_params(cfg: KilndConfig, sk: SimKiln) -> ScannerParams:
        s = cfg.sections
        assert s is not None and s.geometry is not None
        p = sk.scanner
        blocked = tuple(s.hidden_bands())
        return ScannerParams(
            points=p.points,
            start_m=p.start_m,
            end_m=s.length_m if p.end_m is None else p.end_m,
            offset_m=p.offset_m,
            scale=p.scale,
            blocked=blocked,
            noise_c=p.noise_c,
            pattern_c=p.pattern_c,
            spread_c=p.spread_c,
            dust_per_revolution=p.dust_per_revolution,
            dust_flagged_c=p.dust_flagged_c,
            missed_per_revolution=p.missed_per_revolution,
        )

    @property
    def fuel_ratio(self) -> float:
        return self.fuel.flow / self.fuel_nominal if self.fuel_nominal > 0 else 0.0

    @property
    def speed_ratio(self) -> float:
        return self.kiln_rpm / self.speed_nominal if self.speed_nominal > 0 else 1.0

    @property
    def kiln_rpm(self) -> float:
        return self.rotation.rpm

    def advance(self, dt: float) -> ScanImage | None:
        """Advance the wall, the zone and the coating by dt; then the scanner: the image of a
        revolution that ended, if any."""
        if dt > 0.0:
            k = max(1, math.ceil(dt / self.sk.step_s))
            h = dt / k
            for _ in range(k):
                self.fuel.step(self.t, h)
                self.air.step(self.t, h)
                f = self.fuel_ratio
                self.zone.advance(h, f, self.speed_ratio)
                delta = self.zone.coat(self.plant.delta, h)
                while self._next_loss < len(self._losses) and self._losses[self._next_loss].at_s <= self.t + h:
                    e = self._losses[self._next_loss]
                    delta = np.where((self.cells.z >= e.from_m) & (self.cells.z < e.to_m), delta * e.fraction, delta)
                    self._next_loss += 1
                self.plant.set_coating(delta)
                self.t_drv = self.zone.t_drv(f)
                self.plant.step(h, self.t_drv)
                self.rotation.advance(h)
                self.t += h
        return self.scanner.trigger(self.rotation.turns, self.t, self.kiln_rpm, self.surface_at)

    def surface_at(self, z: np.ndarray) -> np.ndarray:
        """The shell surface at kiln positions z: that of the cell each lies in."""
        idx = np.clip(np.searchsorted(self.cells.z + self.cells.ell / 2, z, side="right"), 0, self.cells.n - 1)
        return self.plant.surface()[idx]

    # ------------------------------------------------------------------ truth per section
    def _mean(self, x: np.ndarray) -> np.ndarray:
        return np.bincount(self.section, weights=x * self.cells.ell, minlength=self.n) / np.bincount(
            self.section, weights=self.cells.ell, minlength=self.n
        )

    def section_ti(self) -> np.ndarray:
        """The true T_I per section: the mean refractory hot face."""
        return self._mean(self.plant.hot_face())

    def section_q(self) -> np.ndarray:
        """The heat into each section's lining, W."""
        return np.bincount(self.section, weights=self.plant.q_face(), minlength=self.n)

    def section_ts(self) -> np.ndarray:
        """The mean shell surface per section (all of it, seen or not)."""
        return self._mean(self.plant.surface())

    def section_ts_seen(self) -> np.ndarray:
        """The mean shell surface per section over the cells the scanner sees (NaN: none)."""
        seen = np.ones(self.cells.n, dtype=bool)
        for centre, width in self.scanner.p.blocked:
            seen &= np.abs(self.cells.z - centre) > width / 2
        w = self.cells.ell * seen
        total = np.bincount(self.section, weights=self.plant.surface() * w, minlength=self.n)
        wsum = np.bincount(self.section, weights=w, minlength=self.n)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(wsum > 0, total / np.maximum(wsum, 1e-300), np.nan)


class KilnScannerSource:
    """The production kiln's scanner as a time-driven source for a server of it (the OPC UA
    emulator, the 4-20 mA sector outputs: sim_hardware.scanner_source.ScannerSource):
    ``positions_m`` (kiln metres, increasing) and ``revolution(now)``, the latest revolution
    completed by monotonic time ``now`` (None before the first). Plant time 0 is monotonic time
    ``now`` given here (default: now).

    Who moves the kiln's clock: by default each call advances the kiln to ``now`` (one lock:
    several server threads may ask); with ``advance`` that function does (a wall-clock kiln that
    the other emulators advance too: sim_hardware.wiring.WallClockKiln.sync), and with
    ``advance=no_advance`` nothing does (the in-process backend, whose task advances it); give
    such a kiln's ``lock`` too, so that the source and the kiln's other users take one lock. The kiln
    turns by its rotation: a SpeedProfileRotation, or a drive plant that something else advances."""

    def __init__(
        self,
        kiln: ProductionKiln,
        now: float | None = None,
        wall: Callable[[], float] = time.time,
        mono: Callable[[], float] = time.monotonic,
        advance: Callable[[float], None] | None = None,
        lock: threading.Lock | threading.RLock | None = None,
    ) -> None:
        self.kiln = kiln
        self._order = np.argsort(kiln.scanner.positions_m, kind="stable")
        self.positions_m = kiln.scanner.positions_m[self._order]
        self._t0 = mono() if now is None else float(now)
        self._wall0 = wall() - (mono() - self._t0)
        self._last = self._t0
        self._advance = advance
        self._lock = lock if lock is not None else threading.Lock()  # the kiln's own, with advance
        self._latest: Revolution | None = None

    def revolution(self, now: float) -> Revolution | None:
        with self._lock:
            if self._advance is not None:
                self._advance(now)
            elif now > self._last:
                self.kiln.advance(now - self._last)
                self._last = now
            img = self.kiln.scanner.latest
            if img is not None and (self._latest is None or img.counter != self._latest.counter):
                self._latest = Revolution(
                    self.positions_m, img.mean[self._order], img.counter, self._wall0 + img.time_s, img.lap_time_s
                )
            return self._latest


def no_advance(now: float) -> None:
    """For a KilnScannerSource whose kiln is advanced by its owner only."""
