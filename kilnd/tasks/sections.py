"""The production kiln's thermal task: a shell scanner's profile in, one revolution at a time;
per section the scanner's mean shell temperature, the inner temperature T_I hat and the heat
rate q hat out, by the network of RISE observers or the network Kalman filter
(``sections.method``), with the hottest section as the burning-zone estimate.

It runs at ``loop.thermal.rate_hz`` and does the work when the scanner has a new revolution
(the profile's counter moved): the profile is reduced to sections (kilnd.algorithms.
scan_reduction: sections, coverage, the dust and stuck-image gate), the observers step with
dt = the time between the revolutions (a missed revolution makes it longer), and everything is
published once per revolution: per section ``thermal/section/{n}/ts``, ``ti_hat``, ``q_hat``
(with ``std`` from the Kalman filter), ``thermal/bzt_hat`` (with ``position_m`` and
``section``), the profiles ``thermal/profile/ti_hat`` and ``shell/profile``
(kilnd.signals.profiles), and ``status/scanner``.

Bad data, as for the lab's slices: a section without a usable mean this revolution keeps its
last good one - its signals UNCERTAIN, BAD once held for longer than ``sections.max_hold_s`` -
and the Kalman filter predicts it only (its std grows). A section with partial coverage is
UNCERTAIN; one the scanner has never seen is BAD (and its neighbours' observers get a value
interpolated along the kiln); a stuck image (the same as the last) holds every section; no
revolution for ``scanner.timeout_s`` marks the scanner lost and the held values age the same
way. Estimates are UNCERTAIN for ``settle_s`` after a section's first good mean, and in tyre
sections (``tyre_quality``: a tyre hides part of the shell the observer's model assumes seen),
beside a section the scanner cannot see, and where the Kalman filter's std exceeds
``sections.kalman.uncertain_std_c``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from kilnd.algorithms.scan_reduction import ScanGate, SectionMap, reduce_profile
from kilnd.config.parts import SectionsPart
from kilnd.io.hardware import Hardware, TruthSignal
from kilnd.io.image import PROFILE_KIND, IOImage
from kilnd.io.validity import InputValidator
from kilnd.operator.alarm_sets import AlarmOutput, thermal_alarms
from kilnd.operator.alarms import AlarmBoard
from kilnd.operator.commands import CommandLog, CommandQueue, apply_ack_or_tune
from kilnd.signals.names import (
    BURNER_FUEL,
    BURNER_HEAT,
    BZT_HAT,
    SCANNER_STATUS,
    TI_PROFILE,
    section_key,
)
from kilnd.signals.names import truth as truth_key
from kilnd.signals.profiles import Decimals
from kilnd.signals.publisher import Publisher
from kilnd.signals.quality import LABELS, Quality
from kilnd.tasks.section_observers import section_observers

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
# Decimals of the profiles on the bus (positions, values): the scanner's mm and 0.1 K; the
# section centres to the mm and T_I hat with every digit (the per-section keys carry them too).
SHELL_DECIMALS: Decimals = (3, 1)
TI_DECIMALS: Decimals = (3, None)


def fill_gaps(values: np.ndarray, have: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = values where `have`, else linear interpolation along x between the nearest
    sections that have one (held flat beyond the ends)."""
    out[:] = values
    if have.all():
        return
    out[~have] = np.interp(x[~have], x[have], values[have])


class SectionTask:
    name = "thermal"

    def __init__(
        self,
        part: SectionsPart,
        hardware: Hardware,
        publisher: Publisher,
        commands: CommandQueue | None = None,
        command_log: CommandLog | None = None,
    ) -> None:
        s = part.sections
        self.cfg = s
        self.period = 1.0 / part.rate.rate_hz
        self.publish_every = part.rate.publish_every
        self.hw = hardware
        self.pub = publisher
        self.publish_truth = part.publish_truth
        self.rc = part.rc
        self.n = n = self.rc.n
        self.heating_value = part.burner.heating_value_w_per_unit
        self.ambient = s.ambient_c
        self.settle_s = s.settle_s
        self.max_hold_s = s.max_hold_s
        self.timeout_s = s.scanner.timeout_s
        self.image = IOImage(part.inputs, [])
        self.validator = InputValidator(self.image, part.signals, self.period)
        # The scanner device's profile point (kilnd.config.scanner.scanner_points): its signal is
        # the device's (shell/profile by default), and the task republishes it on the kiln.
        self._prof_i = next(i for i, p in enumerate(self.image.inputs) if p.kind == PROFILE_KIND)
        self.profile_signal = self.image.inputs[self._prof_i].signal
        self.profile = self.image.profiles[self.profile_signal]
        self._scalars = [i for i, p in enumerate(self.image.inputs) if i != self._prof_i]
        self.centres = s.centres()
        sc = s.scanner
        self.smap = SectionMap(s.edges())
        self.gate = ScanGate(n, sc.max_jump_c, sc.persist)
        self.min_coverage, self.min_points = sc.min_coverage, sc.min_points
        # A section the scanner sees less of than min_coverage (under a tyre, the girth gear) is
        # no measurement for the Kalman filter: it is estimated through its neighbours. Checked
        # again with the scanner's points at the first revolution (see _measurable).
        self.measured = (1.0 - s.blocked_fraction()) >= sc.min_coverage
        self.tyre = s.tyre_sections() if s.tyre_quality == "uncertain" else np.zeros(n, dtype=bool)
        self._revolution_s = part.revolution_s
        self.obs = section_observers(self.rc, s, part.revolution_s, self.measured)
        self._doubtful = self._beside_unmeasured()
        self.uncertain_std = s.kalman.uncertain_std_c
        self.alarms = AlarmBoard(thermal_alarms(part.alarms, self.image.inputs), part.alarms.republish_s)
        self._bzt_alarm = self.alarms.alarms.get("bzt_high")
        self._shell_alarm = self.alarms.alarms.get("shell_high")
        self._sensor_alarms = [
            (self.alarms.alarms[f"sensor/{p.signal}"], i)
            for i, p in enumerate(self.image.inputs)
            if f"sensor/{p.signal}" in self.alarms.alarms
        ]
        self.commands = commands
        self.command_log = command_log
        # per section: the last good mean and when (task clock); the first good one
        self.held = np.full(n, np.nan)
        self.last_good = np.full(n, -np.inf)
        self.first_good = np.full(n, np.inf)
        self.ts = np.full(n, np.nan)  # what is published as ts (held or interpolated)
        self.q_ts = np.full(n, BAD, dtype=np.int8)
        self.q_est = np.full(n, BAD, dtype=np.int8)
        self.ti_hat = np.full(n, np.nan)
        self.q_hat = np.full(n, np.nan)
        self._obs_in = np.zeros(n)
        self._running = False
        self.hottest_c = math.nan
        self.bzt = (math.nan, math.nan, 0, BAD)  # value, position, section (1-based), quality
        # the scanner's revolutions
        self._rev = -1
        self._rev_ts = math.nan  # scanner time of the last revolution
        self._rev_t = -math.inf  # task time of the last revolution
        self._rev_wall_offset = 0.0  # the revolution's time - the cycle's (task clock)
        self.revolutions = 0
        self.missed = 0
        self.timeouts = 0
        self.lost = False
        self._new = False
        self._republish_t = -math.inf
        self._shell_values: np.ndarray = np.zeros(0)
        self._shell_positions: np.ndarray = np.zeros(0)
        self._shell_quality = np.zeros(0, dtype=np.int8)
        self._shell_max = math.nan
        self._cycle = 0
        # Called with the task after each revolution's estimates (recording runs, tests); step_dt
        # (0 at the observers' start) and fresh (the sections with a usable mean) say what they got.
        self.on_revolution: Callable[[SectionTask], None] | None = None
        self.step_dt = 0.0
        self.fresh = np.zeros(n, dtype=bool)

    # ------------------------------------------------------------------ lifecycle
    def start(self, t: float) -> None:
        put = self.pub.declare
        self._section_handles = [
            (
                put(section_key(i, "ts"), "degC"),
                put(section_key(i, "ti_hat"), "degC"),
                put(section_key(i, "q_hat"), "W"),
            )
            for i in range(1, self.n + 1)
        ]
        self._input_handles = [(i, put(self.image.inputs[i].signal, self.image.inputs[i].unit)) for i in self._scalars]
        self._heat_handle = put(BURNER_HEAT, "W")
        self._bzt_handle = put(BZT_HAT, "degC")
        self._ti_profile_handle = put(TI_PROFILE, "degC")
        self._shell_profile_handle = put(self.profile_signal, self.image.inputs[self._prof_i].unit)
        self._status_handle = put(SCANNER_STATUS, "")
        truth: list[TruthSignal] = self.hw.truth if self.publish_truth else []
        self._truth = [(put(truth_key(ts.signal), ts.unit), ts.read) for ts in truth]
        self._alarm_out = AlarmOutput(self.alarms, self.pub)
        self._rev_t = t  # the scanner is lost if no revolution comes within timeout_s of the start
        self.hw.open()

    def stop(self) -> None:
        self.hw.close()

    def hottest_temperature(self) -> float:
        """The hottest good scanner point or usable T_I estimate (degC); NaN when the scanner is
        lost or nothing is usable (the drive's safe state then takes the kiln as hot)."""
        return self.hottest_c

    # ------------------------------------------------------------------ cycle
    def read(self, t: float, dt: float) -> None:
        self.hw.read(t, dt, self.image)
        self.validator.apply(t)

    def compute(self, t: float, dt: float) -> None:
        if self.commands is not None and len(self.commands):
            for cmd in self.commands.drain(8):
                self._apply(cmd)
        quality = self.image.quality
        for alarm, i in self._sensor_alarms:
            alarm.update_condition(quality[i] == BAD, t)
        prof = self.profile
        self._new = False
        if prof.revolution >= 0 and prof.revolution != self._rev:
            self._revolution(t)
        elif t - self._rev_t > self.timeout_s:
            if not self.lost:
                self.lost = True
                self.timeouts += 1
            self._age(t)
        if self._bzt_alarm is not None and self.bzt[3] != BAD:
            self._bzt_alarm.update_value(self.bzt[0], t)

    def _revolution(self, t: float) -> None:
        prof = self.profile
        rev, ts_scan = prof.revolution, prof.ts
        stamp = self.image.stamp[self._prof_i]
        t_rev = stamp if math.isfinite(stamp) else t
        dt = ts_scan - self._rev_ts if math.isfinite(self._rev_ts) else math.nan
        if not dt > 0.0:
            dt = t_rev - self._rev_t
        if self._rev >= 0 and rev > self._rev + 1:
            self.missed += rev - self._rev - 1
        self._rev, self._rev_ts, self._rev_t = rev, ts_scan, t_rev
        self._rev_wall_offset = t_rev - t
        self.revolutions += 1
        self.lost = False
        self._new = True
        positions, values, pq = prof.view()
        if self.smap.update(positions) and not self._running:
            self._measurable()
        whole = self.image.quality[self._prof_i]
        if whole == BAD:
            pq = np.full(pq.shape, BAD, dtype=np.int8)
        mean, q, _ = reduce_profile(self.smap, values, pq, self.min_coverage, self.min_points)
        self.gate.apply(values, mean, q)
        if whole == UNCERTAIN:
            np.maximum(q, UNCERTAIN, out=q)
        self._shell(values, pq, whole)
        ok = q != BAD
        self.held[ok] = mean[ok]
        self.last_good[ok] = t_rev
        self.first_good[ok & ~np.isfinite(self.first_good)] = t_rev
        stale = (t_rev - self.last_good) > self.max_hold_s
        self.q_ts = np.where(ok, q, np.where(stale, BAD, UNCERTAIN)).astype(np.int8)
        have = np.isfinite(self.held)
        if not have.any():
            self._hottest()
            return
        fill_gaps(self.held, have, self.centres, self._obs_in)
        self.ts = self._obs_in.copy()
        self.q_ts[~have] = BAD
        self.fresh = ok
        if not self._running:
            self.obs.reset(self._obs_in, self.ambient)
            self._running = True
            self.step_dt = 0.0
        elif dt > 0.0:
            self.obs.step(self._obs_in, self.ambient, dt, ok)
            self.step_dt = dt
        else:
            return
        self._estimates(t_rev)
        if self.on_revolution is not None:
            self.on_revolution(self)

    def _measurable(self) -> None:
        """With the scanner's points known: a section is a measurement if at least min_points of
        them, and min_coverage of its points, lie outside the tyres and hidden bands. If that
        differs from the estimate from the geometry alone, the observers are built again (once,
        before they start: sections finer than the scanner's points near a tyre)."""
        z, sec = self.smap.z, self.smap.section
        seen = sec >= 0
        for centre, width in self.cfg.hidden_bands():
            seen &= np.abs(z - centre) > width / 2
        visible = np.bincount(sec[seen], minlength=self.n).astype(float)
        measured = (visible >= self.min_points) & (visible >= self.min_coverage * np.maximum(self.smap.expected, 1.0))
        if measured.any() and not np.array_equal(measured, self.measured):
            self.measured = measured
            self.obs = section_observers(self.rc, self.cfg, self._revolution_s, measured)
            self._doubtful = self._beside_unmeasured()

    def _beside_unmeasured(self) -> np.ndarray:
        """Tyre sections (tyre_quality), and sections beside one the scanner cannot see: the heat
        their shell exchanges with it is not known (RISE: an interpolated neighbour)."""
        um = ~self.measured
        beside = np.zeros(self.n, dtype=bool)
        beside[1:] |= um[:-1]
        beside[:-1] |= um[1:]
        return self.tyre | (beside & self.measured)

    def _age(self, t: float) -> None:
        """No revolution for timeout_s: the held means (and the estimates on them) age."""
        stale = (t - self.last_good) > self.max_hold_s
        self.q_ts = np.where(stale, BAD, np.maximum(self.q_ts, UNCERTAIN)).astype(np.int8)
        self.q_ts[~np.isfinite(self.held)] = BAD
        self._estimates(t)
        if t - self._republish_t >= self.timeout_s:
            self._republish_t = t
            self._new = True  # publish the degraded qualities
            self._rev_wall_offset = 0.0

    def _estimates(self, t: float) -> None:
        self.ti_hat = self.obs.ti_hat.copy()
        self.q_hat = self.obs.q_hat.copy()
        settling = (t - self.first_good) < self.settle_s
        doubt = settling | self._doubtful
        std = self.obs.ti_std
        if std is not None:  # the Kalman filter itself says it does not know
            doubt |= std > self.uncertain_std
        q = np.maximum(self.q_ts, np.where(doubt, UNCERTAIN, GOOD))
        q[~np.isfinite(self.first_good)] = BAD
        self.q_est = q.astype(np.int8)
        usable = self.q_est != BAD
        if usable.any():
            i = int(np.flatnonzero(usable)[np.argmax(self.ti_hat[usable])])
            self.bzt = (float(self.ti_hat[i]), float(self.centres[i]), i + 1, int(self.q_est[i]))
        else:
            self.bzt = (math.nan, math.nan, 0, BAD)
        self._hottest()

    def _shell(self, values: np.ndarray, pq: np.ndarray, whole: int) -> None:
        """The scanner's own profile on the kiln (increasing positions), each point's quality no
        better than the revolution's (so a recording of it carries that: kilnd replay), and the
        shell alarm on its hottest valid point: a hot spot narrower than a section must not be
        averaged away."""
        # rounded on the bus to mm and 0.1 K (SHELL_DECIMALS: a scanner resolves neither finer)
        self._shell_positions = self.smap.z
        self._shell_values = np.where(pq == BAD, np.nan, values)
        self._shell_quality = np.maximum(pq, whole).astype(np.int8)
        good = np.isfinite(self._shell_values)
        self._shell_max = float(np.max(self._shell_values[good])) if good.any() else math.nan
        if self._shell_alarm is not None and good.any():
            self._shell_alarm.update_value(self._shell_max, self._rev_t)

    def _hottest(self) -> None:
        usable = self.q_est != BAD
        if self.lost or not usable.any():
            self.hottest_c = math.nan
            return
        best = float(np.max(self.ti_hat[usable]))
        self.hottest_c = best if math.isnan(self._shell_max) else max(best, self._shell_max)

    # ------------------------------------------------------------------ commands
    def _apply(self, cmd: object) -> None:
        apply_ack_or_tune(cmd, self.alarms, self._tune, self.command_log)

    def _tune(self, name: str, value: float) -> str | None:
        if name == "thermal.max_hold_s":
            self.max_hold_s = value
        elif name == "alarms.bzt_high.limit" and self._bzt_alarm is not None:
            self._bzt_alarm.limit = value
        elif name == "alarms.shell_high.limit" and self._shell_alarm is not None:
            self._shell_alarm.limit = value
        else:
            return f"{name} is not a thermal tunable of a production kiln"
        return None

    # ------------------------------------------------------------------ output
    def write(self, t: float, dt: float) -> None:
        pass

    def publish(self, t: float, wall: float) -> None:
        self._cycle += 1
        if (self._cycle - 1) % self.publish_every == 0:
            put = self.pub.put
            img = self.image
            for i, h in self._input_handles:
                why = self.validator.fault[i]
                if why is None:
                    put(h, img.value[i], LABELS[img.quality[i]], wall)
                else:
                    put(h, img.value[i], LABELS[img.quality[i]], wall, fault=why)
            fuel_i = img.index(BURNER_FUEL)
            put(self._heat_handle, img.value[fuel_i] * self.heating_value, LABELS[img.quality[fuel_i]], wall)
        if self._new:
            self._publish_revolution(wall + self._rev_wall_offset)
        self._alarm_out.publish(t, wall)

    def _publish_revolution(self, wall: float) -> None:
        put, pub = self.pub.put, self.pub
        ti_std, q_std = self.obs.ti_std, self.obs.q_std
        ts, ti, qh, q_ts, q_est = self.ts, self.ti_hat, self.q_hat, self.q_ts, self.q_est
        for i, (h_ts, h_ti, h_q) in enumerate(self._section_handles):
            put(h_ts, float(ts[i]), LABELS[q_ts[i]], wall)
            label = LABELS[q_est[i]]
            if ti_std is None or q_std is None:
                put(h_ti, float(ti[i]), label, wall)
                put(h_q, float(qh[i]), label, wall)
            else:  # the Kalman filter says how sure it is
                put(h_ti, float(ti[i]), label, wall, std=float(ti_std[i]))
                put(h_q, float(qh[i]), label, wall, std=float(q_std[i]))
        value, position, section, q = self.bzt
        put(self._bzt_handle, value, LABELS[q], wall, position_m=position, section=section)
        rev = self._rev
        pub.put_profile(self._ti_profile_handle, self.centres, ti, q_est, wall, rev, TI_DECIMALS)
        if self._shell_positions.size:
            pub.put_profile(
                self._shell_profile_handle,
                self._shell_positions,
                self._shell_values,
                self._shell_quality,
                wall,
                rev,
                SHELL_DECIMALS,
            )
        pub.put_json(
            self._status_handle,
            {
                "revolution": rev,
                "revolutions": self.revolutions,
                "missed": self.missed,
                "stuck": self.gate.stuck,
                "rejected": self.gate.rejected,
                "timeouts": self.timeouts,
                "lost": self.lost,
                "ts": wall,
            },
        )
        for handle, read in self._truth:
            put(handle, read(), "good", wall)
