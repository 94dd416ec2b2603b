"""The thermal task: slice thermocouples, pyrometers and burner flows in; the inner-tube
temperature T1 hat (the burning-zone temperature) and the wall heat rate q_w hat per slice out,
by the RISE observers or a Kalman filter (`thermal.method`), vectorised over the slices.

Bad inputs (docs/safety.md, "Lost inputs"): the RISE observers use T2 and T3, the Kalman filter
also T4. While an input of a slice is bad its RISE observers are frozen and, when it is back,
integrated over the time they were blind (kilnd.algorithms.rise_slices); its Kalman filter
predicts only (its std grows). The virtual signals of the slice are UNCERTAIN while an input is
held and BAD once it has been held for longer than `thermal.max_hold_s`; until T2 and T3 of a
slice have been good once, they are BAD.

When they are good: UNCERTAIN for the first `thermal.settle_s` seconds after their slice starts
(the config's: how far from its start profile a slice is depends on how the kiln was started,
which the task cannot know). After a slice was blind for longer than `max_hold_s` it has lost
track: its RISE T1 hat is UNCERTAIN for the T1 observer's convergence time after the return and
q hat for both observers' (derived from the gains, rise.convergence_time: 2.6 h and 7.9 h with
the lab kiln's). A Kalman estimate is UNCERTAIN while its std is above sqrt(1.25) times the
steady-state std (what is left of a start or a gap more than half its normal error), at the start
and after a gap alike.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from kilnd.config.parts import ThermalPart
from kilnd.io.hardware import Hardware, TruthSignal
from kilnd.io.image import IOImage
from kilnd.io.validity import InputValidator
from kilnd.operator.alarm_sets import AlarmOutput, thermal_alarms
from kilnd.operator.alarms import AlarmBoard
from kilnd.operator.commands import AlarmAck, CommandLog, CommandQueue, TuneCommand
from kilnd.signals.names import BURNER_FUEL, BURNER_HEAT, slice_key
from kilnd.signals.names import truth as truth_key
from kilnd.signals.publisher import Publisher
from kilnd.signals.quality import LABELS, Quality
from kilnd.tasks.estimation import PARAMS, OnlineEstimation
from kilnd.tasks.slice_observers import RiseSlices, slice_observers

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
log = logging.getLogger(__name__)


class ThermalTask:
    name = "thermal"

    def __init__(
        self,
        part: ThermalPart,
        hardware: Hardware,
        publisher: Publisher,
        commands: CommandQueue | None = None,
        command_log: CommandLog | None = None,
    ) -> None:
        th = part.thermal
        self.period = 1.0 / part.rate.rate_hz
        self.publish_every = part.rate.publish_every
        self.hw = hardware
        self.publish_truth = part.publish_truth
        self.pub = publisher
        self.rc = part.rc
        self.n = n = self.rc.n
        self.settle_s = th.settle_s
        self.heating_value = part.burner.heating_value_w_per_unit
        self.image = IOImage(part.inputs, [])
        self.validator = InputValidator(self.image, part.signals, self.period, digital_devices=part.digital_devices)
        idx = self.image.index
        # Alarms, and the kiln's hottest temperature for the drive's safe state (read from the
        # drive thread: a float attribute, replaced whole).
        self.alarms = AlarmBoard(thermal_alarms(part.alarms, self.image.inputs), part.alarms.republish_s)
        self._bzt = self.alarms.alarms.get("bzt_high")
        self._shell = self.alarms.alarms.get("shell_high")
        self._sensor_alarms = [
            (self.alarms.alarms[f"sensor/{p.signal}"], i)
            for i, p in enumerate(self.image.inputs)
            if f"sensor/{p.signal}" in self.alarms.alarms
        ]
        self._shell_idx = np.array(
            [idx(slice_key(i + 1, "t4")) for i, sl in enumerate(th.slices) if sl.t4 is not None], dtype=int
        )
        self._tc_idx = np.array(
            [i for i, p in enumerate(self.image.inputs) if p.kind == "thermocouple" and not p.signal.endswith("/t1")],
            dtype=int,
        )
        self.hottest_c = math.nan
        self.commands = commands
        self.command_log = command_log
        self.obs = slice_observers(self.rc, th, self.period)
        if isinstance(self.obs, RiseSlices) and self.settle_s < float(np.max(self.obs.convergence_t1)):
            log.info(
                "thermal: settle_s %.0f s is shorter than the RISE observers' convergence time "
                "(T1 hat %.0f s, q hat %.0f s): after a start away from a steady state their "
                "estimates are published good before they have converged",
                self.settle_s,
                float(np.max(self.obs.convergence_t1)),
                float(np.max(self.obs.convergence_q)),
            )
        self.nodes = self.obs.inputs  # T2, T3 (and T4 for the Kalman filter); T1 is validation only
        self._node_idx = {node: np.array([idx(slice_key(i, node)) for i in range(1, n + 1)]) for node in self.nodes}
        # Last good value of each observer input and when it was good (-inf: never).
        self.held = {node: np.full(n, np.nan) for node in self.nodes}
        self.last_good = {node: np.full(n, -np.inf) for node in self.nodes}
        self.max_hold_s = th.max_hold_s
        # When each slice's T1 hat and q hat may be good again: settle_s after its start, the
        # observer's own convergence time after a long gap (RISE; a Kalman filter's std says).
        self._good_from_t1 = np.full(n, np.inf)
        self._good_from_q = np.full(n, np.inf)
        self._last_fresh = np.full(n, -np.inf)  # the last cycle with every observer input good
        self.q_virtual = np.full(n, BAD, dtype=np.int8)  # T1 hat's quality
        self.q_virtual_q = np.full(n, BAD, dtype=np.int8)  # q hat's
        self.t1_hat = np.full(n, np.nan)
        self.q_hat = np.full(n, np.nan)
        self._running = np.zeros(n, dtype=bool)
        with_t1 = [i for i, sl in enumerate(th.slices) if sl.t1 is not None]
        self.estimation = (
            OnlineEstimation(th.estimator, th.slices, part.burner, self.rc, with_t1)
            if th.estimator.enabled and with_t1
            else None
        )
        if self.estimation is not None:
            self._est_idx = {
                node: np.array([idx(slice_key(i + 1, node)) for i in with_t1]) for node in ("t1", "t2", "t3")
            }
            self._fuel_idx = idx(BURNER_FUEL)
        self._cycle = 0

    def start(self, t: float) -> None:
        spec = []
        for i in range(1, self.n + 1):
            spec += [(slice_key(i, "t1_hat"), "degC"), (slice_key(i, "q_hat"), "W")]
        self._virtual_handles = np.array([self.pub.declare(s, u) for s, u in spec]).reshape(self.n, 2)
        self._input_handles = [self.pub.declare(p.signal, p.unit) for p in self.image.inputs]
        self._heat_handle = self.pub.declare(BURNER_HEAT, "W")
        self._param_handles = (
            []
            if self.estimation is None
            else [
                [self.pub.declare(slice_key(int(i) + 1, name), unit) for name, unit in PARAMS]
                for i in self.estimation.idx
            ]
        )
        truth: list[TruthSignal] = self.hw.truth if self.publish_truth else []
        self._truth = [(self.pub.declare(truth_key(ts.signal), ts.unit), ts.read) for ts in truth]
        self._alarm_out = AlarmOutput(self.alarms, self.pub)
        self.hw.open()

    def hottest_temperature(self) -> float:
        """The hottest good reading or estimate of the kiln (degC); NaN when none is good."""
        return self.hottest_c

    def stop(self) -> None:
        self.hw.close()

    def read(self, t: float, dt: float) -> None:
        self.hw.read(t, dt, self.image)
        self.validator.apply(t)

    def compute(self, t: float, dt: float) -> None:
        if self.commands is not None and len(self.commands):
            for cmd in self.commands.drain(8):
                self._apply(cmd)
        value = np.asarray(self.image.value)
        quality = np.asarray(self.image.quality, dtype=np.int8)
        self._measured_alarms(t, value, quality)
        q_in = np.full(self.n, GOOD, dtype=np.int8)
        fresh = np.ones(self.n, dtype=bool)
        ok_nodes = {}
        for node in self.nodes:
            idx = self._node_idx[node]
            q = quality[idx]
            ok_nodes[node] = ok = q != BAD
            fresh &= ok
            self.held[node][ok] = value[idx][ok]
            self.last_good[node][ok] = t
            # A held input makes the slice uncertain; held past max_hold_s, bad.
            stale = (t - self.last_good[node]) > self.max_hold_s
            q_in = np.maximum(q_in, np.where(ok, q, np.where(stale, BAD, UNCERTAIN)).astype(np.int8))
        ready = np.logical_and.reduce([np.isfinite(self.last_good[node]) for node in self.nodes])
        new = ready & ~self._running
        gap = t - self._last_fresh  # how long each slice fresh now was without its inputs
        self._last_fresh[fresh] = t
        # The observers run vectorised over all slices; a slice not yet running is fed zeros and
        # its output is discarded (NaN, BAD) until its own reset.
        x = {node: np.where(ready, self.held[node], 0.0) for node in self.nodes}
        if new.any():
            self.obs.reset(x, mask=new)
            self._good_from_t1[new] = self._good_from_q[new] = t + self.settle_s
            self._running |= new
        if not self._running.any():
            self.q_virtual[:] = self.q_virtual_q[:] = BAD
            self._hottest(value, quality)
            return
        moving = fresh & self._running
        t1_hat, q_hat = self.obs.step(x, dt, {node: ok & self._running for node, ok in ok_nodes.items()})
        self.t1_hat = np.where(self._running, t1_hat, np.nan)
        self.q_hat = np.where(self._running, q_hat, np.nan)
        self._quality(t, q_in, moving & ~new & (gap > self.max_hold_s))
        self._hottest(value, quality)
        if self._bzt is not None:
            usable = self.q_virtual != BAD
            if usable.any():
                self._bzt.update_value(float(np.max(self.t1_hat[usable])), t)
        if self.estimation is not None:
            self._estimate(t, dt, value, quality)

    def _quality(self, t: float, q_in: np.ndarray, back: np.ndarray) -> None:
        """Each slice's T1 hat and q hat quality: its inputs' (held: uncertain, held too long:
        bad), uncertain until it has converged: settle_s after its start; after a slice was
        blind for longer than max_hold_s, the RISE observers' convergence time (derived from
        their gains) from its return; a Kalman filter's estimate while its std is above normal."""
        obs = self.obs
        if isinstance(obs, RiseSlices):
            back = back | obs.restarted
            if back.any():
                np.maximum(self._good_from_t1, np.where(back, t + obs.convergence_t1, -np.inf), out=self._good_from_t1)
                np.maximum(self._good_from_q, np.where(back, t + obs.convergence_q, -np.inf), out=self._good_from_q)
        conv = obs.converged()
        for out, good_from, i in ((self.q_virtual, self._good_from_t1, 0), (self.q_virtual_q, self._good_from_q, 1)):
            settled = t >= good_from
            if conv is not None:
                settled &= conv[i]
            q_v = np.maximum(q_in, np.where(settled, GOOD, UNCERTAIN))
            out[:] = np.where(self._running, q_v, BAD)

    def _measured_alarms(self, t: float, value: np.ndarray, quality: np.ndarray) -> None:
        for alarm, i in self._sensor_alarms:
            alarm.update_condition(bool(quality[i] == BAD), t)
        if self._shell is not None and self._shell_idx.size:
            good = quality[self._shell_idx] != BAD
            if good.any():
                self._shell.update_value(float(np.max(value[self._shell_idx][good])), t)

    def _hottest(self, value: np.ndarray, quality: np.ndarray) -> None:
        """The hottest good reading or estimate; NaN (unknown, which the drive takes as hot)
        once a running slice's estimate is bad: the hottest slice may be the one lost."""
        if (self._running & (self.q_virtual == BAD)).any():
            self.hottest_c = math.nan
            return
        tc = self._tc_idx
        cands = [value[tc][quality[tc] != BAD]]
        if self._running.any():
            cands.append(self.t1_hat[self.q_virtual != BAD])
        both = np.concatenate(cands)
        both = both[np.isfinite(both)]
        self.hottest_c = float(both.max()) if both.size else math.nan

    def _apply(self, cmd: object) -> None:
        why = None
        if isinstance(cmd, AlarmAck):
            self.alarms.ack(cmd.alarm)
            if cmd.alarm == "all":
                return  # the drive task logs an ack of all
        elif isinstance(cmd, TuneCommand):
            why = self._tune(cmd.name, cmd.value)
        else:
            return
        if self.command_log is not None:
            self.command_log.record(cmd, why)

    def _tune(self, name: str, value: float) -> str | None:
        if name == "thermal.max_hold_s":
            self.max_hold_s = value
        elif name == "alarms.bzt_high.limit" and self._bzt is not None:
            self._bzt.limit = value
        elif name == "alarms.shell_high.limit" and self._shell is not None:
            self._shell.limit = value
        elif name.startswith("thermal.") and name.endswith((".k1", ".k2")) and isinstance(self.obs, RiseSlices):
            obs, gain = name.split(".")[1:]
            self.obs.set_gains("t1" if obs == "t1_observer" else "q", **{gain: value})
        else:
            return f"{name} is not a thermal tunable"
        return None

    def _estimate(self, t: float, dt: float, value: np.ndarray, quality: np.ndarray) -> None:
        """Every cycle, with which slices have the inputs of each estimator usable: least
        squares never reads a held value as data (the pipeline's rule, tasks/estimation.py)."""
        idx = self._est_idx
        estimation = self.estimation
        assert estimation is not None
        full = {k: np.zeros(self.n) for k in idx}
        ok = {k: np.zeros(self.n, dtype=bool) for k in idx}
        for k in idx:
            full[k][estimation.idx] = value[idx[k]]
            ok[k][estimation.idx] = (quality[idx[k]] != BAD) & np.isfinite(value[idx[k]])
        fuel = float(value[self._fuel_idx])
        fuel_ok = not estimation.needs_fuel or (quality[self._fuel_idx] != BAD and math.isfinite(fuel))
        both = ok["t1"] & ok["t2"]
        estimation.step(t, full["t1"], full["t2"], full["t3"], fuel, both & fuel_ok, both & ok["t3"])

    def write(self, t: float, dt: float) -> None:
        pass  # the thermal task has no outputs yet (burner control is the DCS's)

    def publish(self, t: float, wall: float) -> None:
        self._cycle += 1
        if (self._cycle - 1) % self.publish_every:
            return
        put = self.pub.put
        img = self.image
        for handle, v, q, why in zip(self._input_handles, img.value, img.quality, self.validator.fault):
            if why is None:
                put(handle, v, LABELS[q], wall)
            else:
                put(handle, v, LABELS[q], wall, fault=why)
        t1_std, q_std = self.obs.t1_std, self.obs.q_std
        for i in range(self.n):
            h_t1, h_q = self._virtual_handles[i]
            label, label_q = LABELS[self.q_virtual[i]], LABELS[self.q_virtual_q[i]]
            if t1_std is None or q_std is None:
                put(int(h_t1), float(self.t1_hat[i]), label, wall)
                put(int(h_q), float(self.q_hat[i]), label_q, wall)
            else:  # the Kalman filter says how sure it is
                put(int(h_t1), float(self.t1_hat[i]), label, wall, std=float(t1_std[i]))
                put(int(h_q), float(self.q_hat[i]), label_q, wall, std=float(q_std[i]))
        if self.estimation is not None:
            est = self.estimation
            for row, handles in enumerate(self._param_handles):
                for col, h in enumerate(handles):
                    v = float(est.values[row, col])
                    put(
                        h,
                        v,
                        "good" if v == v else "bad",
                        wall,
                        excitation=float(est.info[row, col]),
                        q_source=est.q_source,
                    )
        fuel_i = img.index(BURNER_FUEL)
        put(self._heat_handle, img.value[fuel_i] * self.heating_value, LABELS[img.quality[fuel_i]], wall)
        for handle, read in self._truth:
            put(handle, read(), "good", wall)
        self._alarm_out.publish(t, wall)
