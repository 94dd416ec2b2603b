"""Ground-truth drive train: PMDC motor, amplifier (current or voltage mode), gear and kiln load.

Armature and mechanics at the motor shaft (thesis eqs 48-51 with errata 6 and 7):

    L_a di/dt   = v - R_a i - k_e w
    J_eq dw/dt  = k_t i - B w - T_load
    J_eq        = J_m + J_kiln / n^2                                     (eq 49, erratum 6)
    F_w         = mu_c m_v g cos(theta_r) sgn(w)                          (eq 51, erratum 7)
    T_brg       = 2 mu_brg (P/2) cos(30 deg) ((l + k)/2) sgn(w)           (eq 50)
    T_load      = (F_w R + T_brg) / n          (+ optional unbalance and burden noise)

with w the motor speed, n the gear reduction, theta_r the burden angle (dynamic angle of repose).

Smooth sign. sgn(w) is replaced by tanh(w / w_eps) with w_eps = `sign_eps_kiln_rpm` at the kiln
(0.001 kiln rpm by default, 1e-3 rad/s at the lab motor). Coulomb friction is set-valued at
standstill (it holds any torque up to T_c); a fixed-step integrator with a hard sgn cannot
represent that: w crosses zero every substep, the torque flips between +T_c and -T_c, the speed
dithers by h T_c / J and the "true" load torque the observers are tested against becomes a
full-amplitude square wave at the substep rate, aliased into the 1 kHz samples. tanh makes the
friction continuous and differentiable (a steep viscous law near zero) so the standstill is
quiet; the price is a creep of about w_eps * atanh(T/T_c) under a torque below breakaway, which
is negligible at w_eps = 0.001 kiln rpm. The steep slope T_c / w_eps is stiff, so the speed
update is linearly implicit in the friction (its derivative enters the denominator), which
is stable for any w_eps and substep.

Integration. `step(dt, command)` holds the command over dt. In general it runs n = ceil(dt /
h_max) substeps (h_max = 50 us: the armature time constant L_a/R_a is 2.1 ms and the amplifier's
current loop crosses over at ~1 kHz; the count is taken with a relative tolerance, so a dt that
is 20 h_max up to rounding is 20 substeps, not 21). Each substep: the amplifier computes v
(current mode: the current PI from `kilnd.algorithms.pi` with back-EMF feedforward, clamped to
+-v_max; voltage mode: the commanded voltage clamped to +-v_max with the amplifier's current
limit), the armature current is advanced exactly for v - k_e w held (i' = a i + (1 - a)/R (v -
k_e w), a = exp(-h R/L)), then the speed with the mid-step current, and the angle by the
trapezoid rule. All coefficients are precomputed per dt; the loop is pure-Python floats.

Exact steps (``discretisation="exact"``, the default). Where the drive runs, the model is linear:
in current mode with the bridge enabled, the amplifier's PI not at its rails and |w| above
w_lin = max(14 w_eps, 5.3 w_s) (where tanh and the Stribeck term are flat to 1e-12), the back-EMF
feedforward cancels k_e w in L di/dt exactly and the Coulomb torque is the constant +-T_c, so
x = (i, I, w, theta) obeys x' = A x + B (i_ref, T_load) with the amplifier's PI continuous. Such a
step is the zero-order-hold map of that model (`kilnd.algorithms.linalg.discretize`): one affine
map instead of 20 substeps, with the load held at its value at the mid-step angle (the eccentric
term moves by ~1e-4 N m per ms; the burden noise is drawn once per step either way). The
amplifier's PI zero cancels the armature pole, so its output moves monotonically over a step and
checking the rails at both ends covers it. A step outside that regime (standstill, start-up and
reversal, a current step that drives the amplifier to its rails, voltage mode, an open bridge, a
step longer than `max_exact_step_s`) runs the substeps instead. The maps are kept per step
length on a 1 us grid (the rest of dt is carried to the next step, so no time is lost), each made
from the map of one grid step by a matrix power (~20 us, once per distinct length), so a jittering
real-time dt never recomputes an exponential in the loop. The exact step is the continuous model
the substeps approximate: against 50 us substeps it differs by their own discretisation error
(about 1e-5 A and 1e-6 rad/s per step; docs/benchmarks.md, benchmarks/plant_discretisation.py).

State. The state, the parameters of the exact step, the burden noise block and the table of
maps live in one vector, `x` (layout: drive_kernels.py), which the attributes below read and
write; the exact step is `drive_kernels.exact_step` on it, compiled by numba where the `jit`
extra is installed, else the same function as Python (x a list then).
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.algorithms.linalg import discretize
from kilnd.algorithms.pi import PI, current_pi_gains
from sim_hardware.plant import drive_kernels as dk
from sim_hardware.plant.drive_params import AmplifierParams, G, KilnLoadParams, MotorParams

__all__ = ["DrivePlant"]

_TWO_PI = 2.0 * math.pi
_RPM = 60.0 / _TWO_PI  # rad/s -> rpm
_GRID_PER_S = dk.GRID_PER_S  # exact maps are kept per step length on a 1 us grid
DISCRETISATIONS = ("exact", "substep")


def _in_x(i: int) -> property:
    """An attribute kept in DrivePlant.x[i], read as a Python float."""

    def get(self: DrivePlant) -> float:
        return float(self.x[i])

    def set_(self: DrivePlant, value: float) -> None:
        self.x[i] = value

    return property(get, set_)


class DrivePlant:
    """PMDC motor + amplifier + gear + kiln; `step(dt, command)` advances by dt.

    Attributes after each step: omega_m (rad/s), theta_m (rad, cumulative), i_a (A), v_a (V, the
    armature voltage at the end of the step: of the last substep when substepped), motor_torque
    (k_t i_a, N m), load_torque (N m at the motor shaft, without B w), j_eq (kg m2), time_s
    (simulated s), burden_kg, command; exact_steps and substepped_steps count the steps each way
    went (see the module docstring). ``enabled = False`` opens the bridge: the current is zero and
    the kiln coasts. ``discretisation="substep"`` always runs the substeps (the reference the exact
    steps are checked against).
    """

    __slots__ = (
        "motor", "kiln", "amplifier", "rng", "j_eq", "current_mode", "current_pi", "_enabled", "command",
        "burden_kg", "w_lin", "substepped_steps", "x",
        "_max_substep_s", "_discretisation", "_w_eps", "_w_s", "_unb", "_inv_n", "_coef",
        "_grid_map", "_imax", "_vmax", "_ke",
    )  # fmt: skip

    def __init__(
        self,
        motor: MotorParams,
        kiln: KilnLoadParams,
        amplifier: AmplifierParams,
        rng: np.random.Generator | None = None,
        *,
        max_substep_s: float = 50e-6,
        omega0: float = 0.0,
        theta0: float = 0.0,
        discretisation: str = "exact",
        max_exact_step_s: float = 2e-3,
    ) -> None:
        if not max_substep_s > 0.0:
            raise ValueError("max_substep_s must be > 0")
        if discretisation not in DISCRETISATIONS:
            raise ValueError(f"discretisation must be one of {DISCRETISATIONS}, got {discretisation!r}")
        if not max_exact_step_s >= 0.0:
            raise ValueError("max_exact_step_s must be >= 0")
        if kiln.load_noise_std_nm > 0.0 and not isinstance(rng, np.random.Generator):
            raise TypeError("load noise needs a numpy.random.Generator")
        self.motor = motor
        self.kiln = kiln
        self.amplifier = amplifier
        self.rng = rng
        # The state and what the exact step needs in one vector (layout: drive_kernels), read
        # and written through the properties below; max_exact_step_s sizes its table of maps.
        self.x = dk.new_vector(dk.MAPS0)
        self.x[dk.NOISE_I] = dk.NOISE_BLOCK  # the noise block is drawn at the first use
        self._max_substep_s = float(max_substep_s)
        self.j_eq = kiln.j_eq(motor.j_m)
        self.current_mode = amplifier.mode == "current"
        kp, ki = current_pi_gains(motor.l_a, motor.r_a, amplifier.current_crossover_hz)
        self.current_pi = PI(kp, ki, -amplifier.v_max, amplifier.v_max)
        self._w_eps = kiln.omega_eps_motor()
        self._w_s = kiln.stribeck_kiln_rpm / _RPM * kiln.gear_ratio
        self._unb = kiln.unbalance_kg_m * G / kiln.gear_ratio
        self._inv_n = 1.0 / kiln.gear_ratio
        self._coef: dict[float, tuple[int, float, float, float]] = {}
        # The exact steps: where they apply (|w| > w_lin: tanh and the Stribeck term are flat to
        # 1e-12 there), and their maps by step length in grid steps (a table, rows made on use).
        self._discretisation = discretisation
        w_lin = 14.0 * self._w_eps
        if kiln.breakaway_ratio != 1.0:
            w_lin = max(w_lin, 5.3 * self._w_s)
        self.w_lin = w_lin
        self._imax, self._vmax, self._ke = amplifier.i_max, amplifier.v_max, motor.k_e
        self._grid_map: np.ndarray | None = None
        x = self.x
        x[dk.UNB], x[dk.INV_N], x[dk.PHASE] = self._unb, self._inv_n, kiln.unbalance_phase_rad
        x[dk.KP], x[dk.KE], x[dk.VMAX], x[dk.IMAX], x[dk.W_LIN] = (
            self.current_pi.kp, self._ke, self._vmax, self._imax, w_lin,
        )  # fmt: skip
        self.max_exact_step_s = max_exact_step_s  # (allocates the table of maps)
        self.substepped_steps = 0
        self._enabled = True
        self._exact_on()
        self.command = 0.0
        self.reset(omega0=omega0, theta0=theta0)
        self._coefficients(1e-3)
        if self.x[dk.EXACT_ON]:
            self._exact_map(round(1e-3 * _GRID_PER_S))
        dk.use_compiled()
        dk.exact_step(self.x, 0.0, 0.0)  # compiled (or loaded from the cache) now, not in the loop

    # ----------------------------------------------------------------------------- state
    def reset(self, *, omega0: float = 0.0, theta0: float = 0.0, i0: float = 0.0) -> None:
        x = self.x
        x[dk.OMEGA] = omega0
        x[dk.THETA] = theta0
        x[dk.I_A] = i0
        x[dk.V_A] = 0.0
        x[dk.TIME] = 0.0
        x[dk.LOAD_NOISE] = 0.0
        x[dk.CARRY] = 0.0  # time the exact steps' grid has not integrated yet (< 0.5 us)
        self.current_pi.reset(0.0)
        x[dk.INTEGRAL] = self.current_pi.integral
        x[dk.BURDEN_FROM], x[dk.BURDEN_UNTIL] = math.inf, -math.inf  # burden_kg holds in between
        self._set_burden(self.kiln.burden_at(0.0))

    # The state, in x
    omega_m = _in_x(dk.OMEGA)
    theta_m = _in_x(dk.THETA)
    i_a = _in_x(dk.I_A)
    v_a = _in_x(dk.V_A)
    time_s = _in_x(dk.TIME)
    load_noise_nm = _in_x(dk.LOAD_NOISE)
    _carry = _in_x(dk.CARRY)
    _tc = _in_x(dk.TC)
    _burden_from = _in_x(dk.BURDEN_FROM)
    _burden_until = _in_x(dk.BURDEN_UNTIL)

    @property
    def pi_integral(self) -> float:
        """The amplifier's current PI integral (V): the exact steps keep it in x."""
        return float(self.x[dk.INTEGRAL])

    @property
    def exact_steps(self) -> int:
        return int(self.x[dk.EXACT_STEPS])

    @property
    def maps_made(self) -> int:
        """How many step lengths have their exact map."""
        x = self.x
        return sum(1 for k in range(int(x[dk.MAP_ROWS])) if x[dk.MAPS0 + k * dk.MAP_SIZE + dk.MAP_MADE])

    @property
    def enabled(self) -> bool:
        return self._enabled

    @enabled.setter
    def enabled(self, on: bool) -> None:
        self._enabled = bool(on)
        self._exact_on()

    @property
    def max_exact_step_s(self) -> float:
        return float(self.x[dk.MAX_EXACT])

    @max_exact_step_s.setter
    def max_exact_step_s(self, s: float) -> None:
        if not s >= 0.0:
            raise ValueError("max_exact_step_s must be >= 0")
        # rows for every k that 0 < dt <= s with a carry below half a grid step rounds to; the
        # maps made so far are dropped
        rows = int(s * _GRID_PER_S) + 2
        x = dk.new_vector(dk.MAPS0 + rows * dk.MAP_SIZE)
        x[: dk.MAPS0] = self.x[: dk.MAPS0]
        x[dk.MAX_EXACT], x[dk.MAP_ROWS] = s, rows
        self.x = x

    def _exact_on(self) -> None:
        on = self.current_mode and self._discretisation == "exact" and self._enabled
        self.x[dk.EXACT_ON] = 1.0 if on else 0.0

    @property
    def discretisation(self) -> str:
        return self._discretisation

    @discretisation.setter
    def discretisation(self, mode: str) -> None:
        if mode not in DISCRETISATIONS:
            raise ValueError(f"discretisation must be one of {DISCRETISATIONS}, got {mode!r}")
        self._discretisation = mode
        self._exact_on()

    @property
    def max_substep_s(self) -> float:
        return self._max_substep_s

    @max_substep_s.setter
    def max_substep_s(self, h: float) -> None:
        if not h > 0.0:
            raise ValueError("max_substep_s must be > 0")
        self._max_substep_s = float(h)
        self._coef.clear()

    @property
    def motor_torque(self) -> float:
        return self.motor.k_t * self.i_a

    @property
    def load_torque(self) -> float:
        """T_load now (burden, noise and angle of the last step), N m at the motor shaft."""
        x = self.x
        return self._load(float(x[dk.OMEGA]), float(x[dk.THETA]))[0]

    def _set_burden(self, m: float) -> None:
        self.burden_kg = m
        self.x[dk.TC] = self.kiln.coulomb_torque_motor_nm(m)

    def _update_burden(self, t: float) -> None:
        """The burden profile's value at t; it is looked up again only once it may change."""
        prof = self.kiln.burden_profile
        x = self.x
        if prof is None:
            x[dk.BURDEN_FROM], x[dk.BURDEN_UNTIL] = -math.inf, math.inf
            return
        m = self.kiln.burden_at(t)
        if m != self.burden_kg:
            self._set_burden(m)
        x[dk.BURDEN_FROM], x[dk.BURDEN_UNTIL] = prof.held_over(t)

    def _load(self, w: float, theta: float) -> tuple[float, float]:
        """(T_load, dT_load/dw clipped at >= 0) with the current burden and noise."""
        x = self.x
        tc = float(x[dk.TC])
        if self.kiln.breakaway_ratio != 1.0:
            tc *= 1.0 + (self.kiln.breakaway_ratio - 1.0) * math.exp(-((w / self._w_s) ** 2))
        th = math.tanh(w / self._w_eps)
        t = tc * th + float(x[dk.LOAD_NOISE])
        if self._unb:
            t += self._unb * math.sin(theta * self._inv_n + self.kiln.unbalance_phase_rad)
        return t, tc * (1.0 - th * th) / self._w_eps

    def _coefficients(self, dt: float) -> tuple[int, float, float, float]:
        c = self._coef.get(dt)
        if c is None:
            # Relative tolerance: on a virtual clock dt is 1e-3 up to rounding (1.00000000009e-3
            # after 100 s), which is 20 substeps of 50 us, not 21.
            n = max(1, math.ceil(dt / self.max_substep_s * (1.0 - 1e-9)))
            h = dt / n
            a = math.exp(-h * self.motor.r_a / self.motor.l_a)
            c = (n, h, a, (1.0 - a) / self.motor.r_a)
            if len(self._coef) > 256:  # measured dt jitters: keep the cache bounded
                self._coef.clear()
            self._coef[dt] = c
        return c

    def _refill_noise(self) -> None:
        block = self.rng.standard_normal(dk.NOISE_BLOCK)  # type: ignore[union-attr]
        self.x[dk.NOISE0 : dk.NOISE0 + dk.NOISE_BLOCK] = block if dk.ENABLED else block.tolist()
        self.x[dk.NOISE_I] = 0.0

    def _noise_step(self, dt: float) -> None:
        k, x = self.kiln, self.x
        if x[dk.NOISE_I] >= dk.NOISE_BLOCK:
            self._refill_noise()
        i = int(x[dk.NOISE_I])
        x[dk.NOISE_I] = i + 1
        a = math.exp(-dt / k.load_noise_tau_s)
        x[dk.LOAD_NOISE] = a * x[dk.LOAD_NOISE] + k.load_noise_std_nm * math.sqrt(1.0 - a * a) * float(x[dk.NOISE0 + i])

    # ----------------------------------------------------------------------------- exact steps
    def _continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of x = (i, I, w, theta), u = (i_ref, T_load) in the linear regime: current mode,
        PI v = kp (i_ref - i) + I + k_e w unsaturated (so L di/dt = kp (i_ref - i) + I - R i),
        I' = ki (i_ref - i), J w' = k_t i - B w - T_load, theta' = w."""
        mot, pi, j = self.motor, self.current_pi, self.j_eq
        la, kp, ki = mot.l_a, pi.kp, pi.ki
        a = np.array(
            [
                [-(kp + mot.r_a) / la, 1.0 / la, 0.0, 0.0],
                [-ki, 0.0, 0.0, 0.0],
                [mot.k_t / j, 0.0, -mot.b / j, 0.0],
                [0.0, 0.0, 1.0, 0.0],
            ]
        )
        b = np.array([[kp / la, 0.0], [ki, 0.0], [0.0, -1.0 / j], [0.0, 0.0]])
        return a, b

    def _exact_map(self, k: int) -> None:
        """Row k of the table, the step of k grid steps (layout: drive_kernels): rows i, I, w,
        delta theta over columns i, I, w, i_ref, T_load, flat, then the burden noise's
        coefficients, the step and its half. The map of one grid step raised to the k-th power
        (the ZOH map of k*dt with the inputs held is the k-th power of that of dt)."""
        at = dk.MAPS0 + k * dk.MAP_SIZE
        if not self.x[at + dk.MAP_MADE]:
            if self._grid_map is None:
                f, g = discretize(*self._continuous(), 1.0 / _GRID_PER_S)
                aug = np.eye(6)
                aug[:4, :4], aug[:4, 4:] = f, g
                self._grid_map = aug
            e = np.linalg.matrix_power(self._grid_map, k)
            kiln, h = self.kiln, k / _GRID_PER_S
            a = math.exp(-h / kiln.load_noise_tau_s)  # the burden noise over the step: a x + b N(0, 1)
            b = kiln.load_noise_std_nm * math.sqrt(1.0 - a * a)
            self.x[at : at + dk.MAP_SIZE] = [*e[:4][:, [0, 1, 2, 4, 5]].ravel().tolist(), a, b, h, 0.5 * h, 1.0]

    # ----------------------------------------------------------------------------- stepping
    def step(self, dt: float, command: float) -> None:
        """Advance by dt (s) with `command` held: armature current reference (A) in current mode,
        armature voltage (V) in voltage mode."""
        command = float(command)
        # An exact step if the drive is in the linear regime (module docstring); where it is not,
        # the kernel has changed nothing and the substeps run.
        code = dk.exact_step(self.x, command, dt)
        while code < 0:
            self.prepare(code, dt)
            code = dk.exact_step(self.x, command, dt)
        if code:
            self.command = command
            return
        self._substeps(dt, command)

    def prepare(self, code: int, dt: float) -> None:
        """What a kernel's NEED_* code asks for before the step of dt is tried again."""
        x = self.x
        if code == dk.NEED_MAP:
            self._exact_map(round((float(x[dk.CARRY]) + dt) * _GRID_PER_S))
        elif code == dk.NEED_BURDEN:
            self._update_burden(float(x[dk.TIME]))
        elif code == dk.NEED_NOISE:
            self._refill_noise()
        else:
            raise ValueError(f"no preparation for code {code}")

    def _substeps(self, dt: float, command: float) -> None:
        if not dt > 0.0:
            if dt == 0.0:
                return
            raise ValueError(f"dt must be >= 0, got {dt}")
        self.command = command
        self.substepped_steps += 1
        n, h, a, bi = self._coefficients(dt)
        self.current_pi.integral = float(self.x[dk.INTEGRAL])  # the exact steps move it in x
        kiln = self.kiln
        t = self.time_s
        if not self._burden_from <= t < self._burden_until:
            self._update_burden(t)
        if kiln.load_noise_std_nm > 0.0:
            self._noise_step(dt)

        mot = self.motor
        ke, kt, b = mot.k_e, mot.k_t, mot.b
        j = self.j_eq
        vmax = self.amplifier.v_max
        imax = self.amplifier.i_max
        w = self.omega_m
        th = self.theta_m
        i = self.i_a
        v = self.v_a
        tanh = math.tanh
        inv_eps = 1.0 / self._w_eps
        tc = self._tc
        tn = self.load_noise_nm
        simple = kiln.breakaway_ratio == 1.0 and not self._unb
        hb = h * b
        half_h = 0.5 * h

        load = None if simple else self._load
        if not self.enabled:
            # open bridge: no current, the terminal voltage is the EMF, the kiln coasts
            self.current_pi.reset(0.0)
            i = 0.0
            for _ in range(n):
                if load is None:
                    s = tanh(w * inv_eps)
                    tl = tc * s + tn
                    dtl = tc * (1.0 - s * s) * inv_eps
                else:
                    tl, dtl = load(w, th)
                w_new = w + h * (-b * w - tl) / (j + hb + h * dtl)
                th += half_h * (w + w_new)
                w = w_new
            v = ke * w
        elif self.current_mode:
            iref = min(max(command, -imax), imax)
            pi_step = self.current_pi.step
            for _ in range(n):
                emf = ke * w
                v = pi_step(iref - i, h, emf)  # current PI with back-EMF feedforward, +-v_max
                i_new = a * i + bi * (v - emf)
                i_mid = 0.5 * (i + i_new)
                i = i_new
                if load is None:
                    s = tanh(w * inv_eps)
                    tl = tc * s + tn
                    dtl = tc * (1.0 - s * s) * inv_eps
                else:
                    tl, dtl = load(w, th)
                w_new = w + h * (kt * i_mid - b * w - tl) / (j + hb + h * dtl)
                th += half_h * (w + w_new)
                w = w_new
        else:
            vcmd = min(max(command, -vmax), vmax)
            inv_bi = 1.0 / bi
            for _ in range(n):
                emf = ke * w
                # current limit: keep the next current within +-i_max, then the voltage rails
                v = vcmd
                lim = emf + (imax - a * i) * inv_bi
                if v > lim:
                    v = lim
                else:
                    lim = emf - (imax + a * i) * inv_bi
                    if v < lim:
                        v = lim
                if v > vmax:
                    v = vmax
                elif v < -vmax:
                    v = -vmax
                i_new = a * i + bi * (v - emf)
                i_mid = 0.5 * (i + i_new)
                i = i_new
                if load is None:
                    s = tanh(w * inv_eps)
                    tl = tc * s + tn
                    dtl = tc * (1.0 - s * s) * inv_eps
                else:
                    tl, dtl = load(w, th)
                w_new = w + h * (kt * i_mid - b * w - tl) / (j + hb + h * dtl)
                th += half_h * (w + w_new)
                w = w_new

        x = self.x
        x[dk.OMEGA] = w
        x[dk.THETA] = th
        x[dk.I_A] = i
        x[dk.V_A] = v
        x[dk.TIME] += dt
        x[dk.INTEGRAL] = self.current_pi.integral

    # ----------------------------------------------------------------------------- outputs
    @property
    def kiln_rpm(self) -> float:
        return self.omega_m / self.kiln.gear_ratio * _RPM

    @property
    def motor_rpm(self) -> float:
        return self.omega_m * _RPM

    @property
    def theta_kiln(self) -> float:
        return self.theta_m / self.kiln.gear_ratio

    def encoder_count(self, counts_per_rev: int) -> int:
        """floor(theta_m * cpr / 2 pi) wrapped to signed 32 bit (like the T7's DIO0_EF_READ_A)."""
        c = math.floor(self.theta_m * counts_per_rev / _TWO_PI)
        return ((c + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000
