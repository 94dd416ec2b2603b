"""The simulated kiln assembled from a kilnd config: thermal slices, burner, pyrometers, flows,
and the drive train, with the sensors that see them.

The thermal part and the drive part are stepped by different tasks' threads, so each has its own
random generator (numpy Generators are not thread-safe) and they share no mutable state.
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.algorithms.profile import Profile
from kilnd.config.root import KilndConfig
from sim_hardware.plant.burner import Burner, MassFlowController
from sim_hardware.plant.drive import DrivePlant
from sim_hardware.plant.drive_params import AmplifierParams, KilnLoadParams, MotorParams
from sim_hardware.plant.sensors import CurrentLoop4_20, CurrentSensor, Pyrometer, Thermocouple
from sim_hardware.plant.thermal import ThermalPlant


class SimThermal:
    """Slices, burner, pyrometers and flow transmitters, advanced by the thermal task."""

    def __init__(self, cfg: KilndConfig, rng: np.random.Generator) -> None:
        sim = cfg.sim
        b = cfg.burner
        self.rc = rc = cfg.slice_rc()
        steady = sim.start == "steady"
        fuel_p, air_p = Profile(list(sim.fuel_profile)), Profile(list(sim.air_profile))
        fuel = MassFlowController(
            fuel_p, sim.mfc_time_constant_s, b.fuel.span.high, initial_flow=fuel_p.value(0.0) if steady else 0.0
        )
        air = MassFlowController(
            air_p, sim.mfc_time_constant_s, b.air.span.high, initial_flow=air_p.value(0.0) if steady else 0.0
        )
        shares = np.array([s.heat_share for s in cfg.thermal.slices])
        self.burner = Burner(fuel, air, b.heating_value_w_per_unit, b.wall_fraction, shares)
        ambient = cfg.thermal.ambient_c
        if steady:
            t1, t2, t3, _ = rc.steady_state(self.burner.heat_to_slices(), ambient)
            t_init = np.stack([t1, t2, t3], axis=1)
        else:
            t_init = ambient
        self.plant = ThermalPlant(rc, ambient, t_init)
        self.tc = Thermocouple(sim.tc_noise_c, rng)
        self.pyrometers = [
            Pyrometer(
                (p.input.span.low, p.input.span.high),
                sim.pyrometer_noise_c,
                rng,
                dropout_rate_per_h=sim.dropout_rate_per_h,
                dropout_duration_s=sim.dropout_duration_s,
                dropout_ma=sim.dropout_ma,
            )
            for p in cfg.pyrometers
        ]
        self.pyrometer_slice = [p.slice - 1 for p in cfg.pyrometers]
        self.fuel_loop = CurrentLoop4_20((b.fuel.span.low, b.fuel.span.high), sim.flow_noise_ma, rng)
        self.air_loop = CurrentLoop4_20((b.air.span.low, b.air.span.high), sim.flow_noise_ma, rng)
        self.t = 0.0

    def advance(self, dt: float) -> None:
        """Step the burner and slices by dt with the heat input held (zero-order hold)."""
        if dt <= 0.0:
            return
        self.burner.step(self.t, dt)
        self.plant.step(dt, self.burner.heat_to_slices())
        for p in self.pyrometers:
            p.step(self.t, dt)
        self.t += dt


class SimDrive:
    """The PMDC motor, its amplifier, gear and kiln load, advanced by the drive task."""

    def __init__(self, cfg: KilndConfig, rng: np.random.Generator) -> None:
        d, sim = cfg.drive, cfg.sim
        bur = sim.burden
        m = d.motor
        profile = Profile(list(bur.burden_profile)) if bur.burden_profile else None
        load = KilnLoadParams(
            gear_ratio=d.gear_ratio,
            j_kiln=d.j_kiln,
            radius_m=bur.radius_m,
            burden_mass_kg=bur.burden_mass_kg,
            mu_c=bur.mu_c,
            burden_angle_rad=math.radians(bur.burden_angle_deg),
            kiln_weight_n=bur.kiln_weight_n,
            mu_brg=bur.mu_brg,
            bearing_arm_l=bur.bearing_arm_l_m,
            bearing_arm_k=bur.bearing_arm_k_m,
            burden_profile=profile,
            unbalance_kg_m=bur.unbalance_kg_m,
            load_noise_std_nm=bur.load_noise_std_nm,
            load_noise_tau_s=bur.load_noise_tau_s,
            breakaway_ratio=bur.breakaway_ratio,
        )
        amp = AmplifierParams(
            mode="current" if d.current_loop == "drive" else "voltage",
            v_max=sim.drive_amplifier_v_max,
            i_max=d.current_limit_a,
            current_crossover_hz=d.current_crossover_hz,
        )
        motor = MotorParams(j_m=m.j_m, b=m.b, l_a=m.l_a, r_a=m.r_a, k_e=m.k_e, k_t=m.k_t)
        self.plant = DrivePlant(motor, load, amp, rng)
        self.current_sensor = CurrentSensor(sim.current_noise_a, rng)
        self.command = 0.0  # held between writes, in the amplifier's units (A or V)

    def advance(self, dt: float) -> None:
        if dt > 0.0:
            self.plant.step(dt, self.command)
