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
import time

import numpy as np

from kilnd.algorithms import jit, kalman_kernels, rise_kernels, slice_kernels
from kilnd.config.parts import ThermalPart
from kilnd.io.hardware import Hardware, TruthSignal
from kilnd.io.image import IOImage
from kilnd.io.validity import FAULTS, InputValidator
from kilnd.operator.alarm_sets import AlarmOutput, thermal_alarms
from kilnd.operator.alarms import AlarmBoard
from kilnd.operator.commands import CommandLog, CommandQueue, apply_ack_or_tune
from kilnd.signals.names import BURNER_FUEL, BURNER_HEAT, slice_key
from kilnd.signals.names import truth as truth_key
from kilnd.signals.publisher import Publisher
from kilnd.signals.quality import LABELS, Quality
from kilnd.tasks import thermal_kernels
from kilnd.tasks.estimation import PARAMS, OnlineEstimation
from kilnd.tasks.slice_observers import RiseSlices, slice_observers

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
log = logging.getLogger(__name__)
_LABELS = np.array(LABELS, dtype=object)  # quality code -> label, for whole arrays at once
_FAULTS = np.array(FAULTS, dtype=object)


def _as_index(idx: np.ndarray) -> slice | np.ndarray:
    """Indices into the image as a slice where they are evenly spaced (a view, no gather)."""
    if idx.size > 1 and np.all(np.diff(idx) == idx[1] - idx[0]) and idx[1] > idx[0]:
        return slice(int(idx[0]), int(idx[-1]) + 1, int(idx[1] - idx[0]))
    return idx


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
        self.image = IOImage(part.inputs, [], arrays=True)
        self.validator = InputValidator(self.image, part.signals, self.period, digital_devices=part.digital_devices)
        idx = self.image.index
        # Alarms, and the kiln's hottest temperature for the drive's safe state (read from the
        # drive thread: a float attribute, replaced whole).
        self.alarms = AlarmBoard(thermal_alarms(part.alarms, self.image.inputs), part.alarms.republish_s)
        self._bzt = self.alarms.alarms.get("bzt_high")
        self._shell = self.alarms.alarms.get("shell_high")
        pairs = [
            (self.alarms.alarms[f"sensor/{p.signal}"], i)
            for i, p in enumerate(self.image.inputs)
            if f"sensor/{p.signal}" in self.alarms.alarms
        ]
        # The sensor alarms as a bank: which input each watches, and which are watching (active
        # or in their on-delay); a cycle updates only those with something to do.
        self._sensor_alarms = [a for a, _ in pairs]
        self._sensor_idx = np.array([i for _, i in pairs], dtype=np.intp)
        self._sensor_watching = np.zeros(len(pairs), dtype=bool)
        self._sensor_all = np.array_equal(self._sensor_idx, np.arange(len(self.image.inputs)))
        self._shell_idx = np.array(
            [idx(slice_key(i + 1, "t4")) for i, sl in enumerate(th.slices) if sl.t4 is not None], dtype=int
        )
        self._tc_idx = np.array(
            [i for i, p in enumerate(self.image.inputs) if p.kind == "thermocouple" and not p.signal.endswith("/t1")],
            dtype=int,
        )
        self._tc_mask = np.zeros(len(self.image.inputs), dtype=bool)  # the same as masks
        self._tc_mask[self._tc_idx] = True
        self._shell_mask = np.zeros(len(self.image.inputs), dtype=bool)
        self._shell_mask[self._shell_idx] = True
        # Each input bad, and usable (not bad and finite), and the image's maxima of the compiled
        # image scan (thermal_kernels), once a cycle
        self._bad = np.zeros(len(self.image.inputs), dtype=bool)
        self._usable = np.zeros(len(self.image.inputs), dtype=bool)
        self._scan = (-math.inf, -math.inf, False, False, False)
        self.hottest_c = math.nan
        self.commands = commands
        self.command_log = command_log
        # The per-slice step in numpy or compiled kernels (thermal.kernels; compiled or loaded
        # from numba's cache at start(), not in a cycle).
        self.kernels, self.kernels_line = jit.choose(th.kernels, n)
        self.warm_up_s = 0.0
        if self.kernels:
            jit.compile_kernels(
                slice_kernels.__name__, rise_kernels.__name__, kalman_kernels.__name__, thermal_kernels.__name__
            )
        self.obs = slice_observers(self.rc, th, self.period, self.kernels)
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
        self._node_idx = {
            node: _as_index(np.array([idx(slice_key(i, node)) for i in range(1, n + 1)])) for node in self.nodes
        }
        # Last good value of each observer input and when it was good (-inf: never): rows of one
        # array each (the image scan keeps them); for the scan, each input's node and slice.
        self._held = np.full((len(self.nodes), n), np.nan)
        self._last_good = np.full((len(self.nodes), n), -np.inf)
        self.held = {node: self._held[j] for j, node in enumerate(self.nodes)}
        self.last_good = {node: self._last_good[j] for j, node in enumerate(self.nodes)}
        # (the narrowest types: the scan reads them for every input of the image each cycle)
        self._node_of = np.full(len(self.image.inputs), -1, dtype=np.int8)
        self._slice_of = np.zeros(len(self.image.inputs), dtype=np.int32)
        for j, node in enumerate(self.nodes):
            self._node_of[self._node_idx[node]] = j
            self._slice_of[self._node_idx[node]] = np.arange(n)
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
        # Once every slice has had its inputs and runs it stays so: the cycles after that, with
        # every input good, skip the masks (the same results, without the masking work).
        self._all_running = False
        self._every = np.ones(n, dtype=bool)
        self._q_in = np.zeros(n, dtype=np.int8)  # the all-good path's worst input quality per slice
        with_t1 = [i for i, sl in enumerate(th.slices) if sl.t1 is not None]
        self.estimation = (
            OnlineEstimation(th.estimator, th.slices, part.burner, self.rc, with_t1, self.kernels)
            if th.estimator.enabled and with_t1
            else None
        )
        if self.estimation is not None:
            self._est_idx = {
                node: _as_index(np.array([idx(slice_key(i + 1, node)) for i in with_t1])) for node in ("t1", "t2", "t3")
            }
            self._fuel_idx = idx(BURNER_FUEL)
        self._cycle = 0

    def start(self, t: float) -> None:
        pub = self.pub
        spec = []
        for i in range(1, self.n + 1):
            spec += [(slice_key(i, "t1_hat"), "degC"), (slice_key(i, "q_hat"), "W")]
        self._virtual_handles = np.array([pub.declare(s, u) for s, u in spec]).reshape(self.n, 2)
        self._input_handles = [pub.declare(p.signal, p.unit) for p in self.image.inputs]
        self._heat_handle = pub.declare(BURNER_HEAT, "W")
        self._param_handles = (
            []
            if self.estimation is None
            else [
                [pub.declare(slice_key(int(i) + 1, name), unit) for name, unit in PARAMS] for i in self.estimation.idx
            ]
        )
        truth: list[TruthSignal] = self.hw.truth if self.publish_truth else []
        self._truth = [(pub.declare(truth_key(ts.signal), ts.unit), ts.read) for ts in truth]
        self._alarm_out = AlarmOutput(self.alarms, pub)
        self._plan_publish()
        self._warm_up()
        self.hw.open()

    def _warm_up(self) -> None:
        """The compiled kernels compiled, or loaded from the cache, before the first cycle."""
        if not self.kernels:
            log.info("%s", self.kernels_line)
            return
        t0 = time.perf_counter()
        self._warm_up_bookkeeping()
        self.obs.warm_up()
        if self.estimation is not None:
            self.estimation.warm_up()
        self.warm_up_s = time.perf_counter() - t0
        log.info("%s; compiled or loaded from the cache in %.2f s", self.kernels_line, self.warm_up_s)

    def _warm_up_bookkeeping(self) -> None:
        """thermal_kernels' two, on scratch arrays of the types a cycle hands them."""
        n_in, n = len(self.image.inputs), self.n
        scratch = (np.zeros(n_in, dtype=bool), np.zeros(n_in, dtype=bool), self._held.copy(), self._last_good.copy())
        thermal_kernels.image_scan(
            np.zeros(n_in), np.zeros(n_in, np.int8), self._tc_mask, self._shell_mask, self._node_of, self._slice_of,
            0.0, *scratch, self._q_in.copy(),
        )  # fmt: skip
        q, no = np.zeros(n, np.int8), np.zeros(n, dtype=bool)
        gf = np.zeros(n)
        thermal_kernels.slice_qualities(0.0, q, gf, gf, no, no, True, no, np.zeros(n), q.copy(), q.copy())

    def _plan_publish(self) -> None:
        """What publish() puts, once: the handles the publisher keeps (a replay's keep only its
        outputs), as index arrays into the task's arrays."""
        wants = self.pub.wants
        self._pub_inputs = np.array([k for k, h in enumerate(self._input_handles) if wants(h)], dtype=np.intp)
        self._pub_input_handles = [self._input_handles[k] for k in self._pub_inputs.tolist()]
        vh = self._virtual_handles
        self._pub_slices = {
            col: np.array([i for i in range(self.n) if wants(int(vh[i, col]))], dtype=np.intp) for col in (0, 1)
        }
        self._pub_virtual = {col: [int(vh[i, col]) for i in self._pub_slices[col].tolist()] for col in (0, 1)}
        self._pub_params = [
            (row, col, h) for row, hs in enumerate(self._param_handles) for col, h in enumerate(hs) if wants(h)
        ]
        self._pub_heat = wants(self._heat_handle)
        self._truth = [(h, read) for h, read in self._truth if wants(h)]
        self._truth_handles = [h for h, _ in self._truth]
        self._truth_good = ["good"] * len(self._truth)
        # A sim backend can give every truth value at once, in the order of hw.truth.
        truth_values = getattr(self.hw, "truth_values", None)
        all_truth = self.publish_truth and len(self._truth) == len(getattr(self.hw, "truth", ()))
        self._truth_values = truth_values if all_truth else None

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
        if self.kernels:
            self._scan = thermal_kernels.image_scan(
                value, quality, self._tc_mask, self._shell_mask, self._node_of, self._slice_of, t, self._bad,
                self._usable, self._held, self._last_good, self._q_in,
            )  # fmt: skip
        self._measured_alarms(t, value, quality)
        if self._all_running and self._step_all_good(t, dt, value, quality):
            return
        q_in = np.full(self.n, GOOD, dtype=np.int8)
        fresh = np.ones(self.n, dtype=bool)
        ok_nodes = {}
        for node in self.nodes:
            idx = self._node_idx[node]
            q = quality[idx]
            ok_nodes[node] = ok = q != BAD
            fresh &= ok
            if not self.kernels:  # (else the image scan has kept them)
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
        self._all_running = bool(self._running.all())

    def _step_all_good(self, t: float, dt: float, value: np.ndarray, quality: np.ndarray) -> bool:
        """compute() once every slice runs, when no observer input is bad: what the general
        path does then, without its masks (every slice fresh and moving, none new). False
        (nothing done) when an input is bad."""
        q_in = self._q_in
        if self.kernels:  # the image scan's: no input bad, each slice's worst, the held inputs
            if self._scan[3]:
                return False
        else:
            first, *rest = (quality[self._node_idx[node]] for node in self.nodes)
            np.copyto(q_in, first)
            for q in rest:
                np.maximum(q_in, q, out=q_in)
            if (q_in == BAD).any():  # (BAD is the worst quality: some input is BAD)
                return False
            np.maximum(q_in, GOOD, out=q_in)
            for node in self.nodes:
                np.copyto(self.held[node], value[self._node_idx[node]])
            self._last_good.fill(t)
        gap = t - self._last_fresh
        self._last_fresh.fill(t)
        every = self._every
        t1_hat, q_hat = self.obs.step(self.held, dt, {node: every for node in self.nodes})
        self.t1_hat = t1_hat.copy()
        self.q_hat = q_hat.copy()
        if self.kernels:
            self._quality_and_maxima(t, q_in, gap > self.max_hold_s)
        else:
            self._quality(t, q_in, gap > self.max_hold_s)
            self._hottest(value, quality)
            if self._bzt is not None:
                usable = self.q_virtual != BAD
                if usable.any():
                    self._bzt.update_value(float(np.max(self.t1_hat[usable])), t)
        if self.estimation is not None:
            self._estimate(t, dt, value, quality)
        return True

    def _quality_and_maxima(self, t: float, q_in: np.ndarray, back: np.ndarray) -> None:
        """_quality, _hottest and the BZT alarm's value of the all-good path, in one compiled
        pass over the slices (every slice runs)."""
        self._settle_after_gaps(t, back)
        conv = self.obs.converged()
        c1, c2 = (self._every, self._every) if conv is None else conv
        any_bad, hot, bzt, usable = thermal_kernels.slice_qualities(
            t, q_in, self._good_from_t1, self._good_from_q, c1, c2, conv is not None, self._running, self.t1_hat,
            self.q_virtual, self.q_virtual_q,
        )  # fmt: skip
        if any_bad:
            self.hottest_c = math.nan
        else:
            hot = max(self._scan[0], hot)
            self.hottest_c = hot if hot > -math.inf else math.nan
        if self._bzt is not None and usable:
            self._bzt.update_value(float(bzt), t)

    def _quality(self, t: float, q_in: np.ndarray, back: np.ndarray) -> None:
        """Each slice's T1 hat and q hat quality: its inputs' (held: uncertain, held too long:
        bad), uncertain until it has converged: settle_s after its start; after a slice was
        blind for longer than max_hold_s, the RISE observers' convergence time (derived from
        their gains) from its return; a Kalman filter's estimate while its std is above normal."""
        self._settle_after_gaps(t, back)
        conv = self.obs.converged()
        for out, good_from, i in ((self.q_virtual, self._good_from_t1, 0), (self.q_virtual_q, self._good_from_q, 1)):
            settled = t >= good_from
            if conv is not None:
                settled &= conv[i]
            q_v = np.maximum(q_in, np.where(settled, GOOD, UNCERTAIN))
            out[:] = np.where(self._running, q_v, BAD)

    def _settle_after_gaps(self, t: float, back: np.ndarray) -> None:
        """A RISE slice back after a long gap (or restarted) is good again after its observers'
        convergence time."""
        obs = self.obs
        if isinstance(obs, RiseSlices):
            back = back | obs.restarted
            if back.any():
                np.maximum(self._good_from_t1, np.where(back, t + obs.convergence_t1, -np.inf), out=self._good_from_t1)
                np.maximum(self._good_from_q, np.where(back, t + obs.convergence_q, -np.inf), out=self._good_from_q)

    def _measured_alarms(self, t: float, value: np.ndarray, quality: np.ndarray) -> None:
        # an idle alarm with a good input would not change: none to update when no input is
        # bad (the image scan says) and none is watching
        if not self.kernels or self._scan[4] or self._sensor_watching.any():
            bad = self._bad if self.kernels else quality == BAD
            if not self._sensor_all:
                bad = bad[self._sensor_idx]
            for k in np.flatnonzero(bad | self._sensor_watching).tolist():
                alarm = self._sensor_alarms[k]
                alarm.update_condition(bool(bad[k]), t)
                self._sensor_watching[k] = alarm.watching
        if self.kernels:
            _, shell, any_shell, _, _ = self._scan
            if self._shell is not None and self._shell_idx.size and any_shell:
                self._shell.update_value(float(shell), t)
        elif self._shell is not None and self._shell_idx.size:
            good = self._shell_mask & (quality != BAD)
            if good.any():  # (np.where, then max: a max with where= is slower by far)
                self._shell.update_value(float(np.where(good, value, -math.inf).max()), t)

    def _hottest(self, value: np.ndarray, quality: np.ndarray) -> None:
        """The hottest good reading or estimate; NaN (unknown, which the drive takes as hot)
        once a running slice's estimate is bad: the hottest slice may be the one lost."""
        if (self._running & (self.q_virtual == BAD)).any():
            self.hottest_c = math.nan
            return
        good = self._tc_mask & (quality != BAD)
        good &= np.isfinite(value)
        hot = float(np.where(good, value, -math.inf).max())
        if self._running.any():
            ok = (self.q_virtual != BAD) & np.isfinite(self.t1_hat)
            hot = max(hot, float(np.where(ok, self.t1_hat, -math.inf).max()))
        self.hottest_c = hot if hot > -math.inf else math.nan

    def _apply(self, cmd: object) -> None:
        apply_ack_or_tune(cmd, self.alarms, self._tune, self.command_log)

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
        usable = self._usable
        if not self.kernels:  # (else the image scan's)
            np.not_equal(quality, BAD, out=usable)
            usable &= np.isfinite(value)
        t1, t2, t3 = value[idx["t1"]], value[idx["t2"]], value[idx["t3"]]
        both = usable[idx["t1"]] & usable[idx["t2"]]
        fuel = float(value[self._fuel_idx])
        fuel_ok = not estimation.needs_fuel or bool(usable[self._fuel_idx])
        estimation.step(t, t1, t2, t3, fuel, both if fuel_ok else np.zeros_like(both), both & usable[idx["t3"]])

    def write(self, t: float, dt: float) -> None:
        pass  # the thermal task has no outputs yet (burner control is the DCS's)

    def publish(self, t: float, wall: float) -> None:
        """A cycle's samples, one ``put_many`` per kind (they share ``wall`` as their time), and
        the alarms due. No Python loop over the slices but the publisher's own."""
        self._cycle += 1
        if (self._cycle - 1) % self.publish_every:
            return
        pub = self.pub
        img = self.image
        value, quality = np.asarray(img.value), np.asarray(img.quality)
        k = self._pub_inputs
        if k.size:
            codes = self.validator.fault_code[k]
            extras = {"fault": _FAULTS[codes].tolist()} if codes.any() else None
            pub.put_many(self._pub_input_handles, value[k].tolist(), _LABELS[quality[k]].tolist(), wall, extras)
        t1_std, q_std = self.obs.t1_std, self.obs.q_std
        for col, values, std, codes in (
            (0, self.t1_hat, t1_std, self.q_virtual),
            (1, self.q_hat, q_std, self.q_virtual_q),
        ):
            sel = self._pub_slices[col]
            if sel.size:
                labels = _LABELS[codes[sel]].tolist()
                extra = None if std is None else {"std": std[sel].tolist()}  # the Kalman filter says how sure it is
                pub.put_many(self._pub_virtual[col], values[sel].tolist(), labels, wall, extra)
        if self._pub_params:
            est = self.estimation
            assert est is not None
            rows = [r for r, _, _ in self._pub_params]
            cols = [c for _, c, _ in self._pub_params]
            values = est.values[rows, cols]
            n = len(rows)
            pub.put_many(
                [h for _, _, h in self._pub_params],
                values.tolist(),
                _LABELS[np.where(np.isfinite(values), GOOD, BAD)].tolist(),
                wall,
                {"excitation": est.info[rows, cols].tolist(), "q_source": [est.q_source] * n},
            )
        if self._pub_heat:
            fuel_i = img.index(BURNER_FUEL)
            q = int(quality[fuel_i])
            pub.put(self._heat_handle, float(value[fuel_i]) * self.heating_value, LABELS[q], wall)
        if self._truth:
            truth = self._truth_values() if self._truth_values is not None else [read() for _, read in self._truth]
            pub.put_many(self._truth_handles, truth, self._truth_good, wall)
        self._alarm_out.publish(t, wall)
