"""Plausibility of inputs after their device read: out of physical range, frozen.

The drivers already mark what the device says is wrong (an open thermocouple's -9999, a
4-20 mA loop outside NAMUR NE 43, NaN, a device that does not answer). These checks catch what a
device cannot see: a reading that is physically impossible, or a value that no longer moves (a hung
register, a frozen transmitter). Each sets the point's quality to BAD and records why in
``fault`` (published next to the value). A stale sample is the device layer's: every driver
returns a fresh reading or fails its read (BAD, 'device') within its timeout.

Pure and allocation-free per cycle on a list image (the drive's handful of inputs: a loop over
the checked points); on an array image (``IOImage(arrays=True)``, the thermal task) the same
checks are array operations over all inputs, and the reasons are codes in ``fault_code``
(index into ``FAULTS``), from which ``fault`` is read as a list.
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.config.safety import InputChecks
from kilnd.io.image import IOImage
from kilnd.signals.quality import Quality

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)

# The range each thermocouple type covers (degC, NIST ITS-90 tables; C per ASTM E988).
TC_RANGE = {
    "B": (0.0, 1820.0),
    "C": (0.0, 2320.0),
    "E": (-270.0, 1000.0),
    "J": (-210.0, 1200.0),
    "K": (-270.0, 1372.0),
    "N": (-270.0, 1300.0),
    "R": (-50.0, 1768.0),
    "S": (-50.0, 1768.0),
    "T": (-270.0, 400.0),
}

# Why a point is not good; None when it is good or uncertain for the driver's own reason.
DEVICE, OUT_OF_RANGE, FROZEN = "device", "out_of_range", "frozen"
FAULTS = (None, DEVICE, OUT_OF_RANGE, FROZEN)  # fault_code -> fault


class InputValidator:
    def __init__(
        self,
        image: IOImage,
        checks: InputChecks,
        period: float,
        frozen_s: float | None = None,
        digital_devices: frozenset[str] = frozenset(),
    ) -> None:
        """``digital_devices``: devices that send values over a serial line (an Alicat MFC), already
        rounded: a steady flow may repeat exactly, so they are exempt from the frozen check."""
        self.image = image
        n = len(image.inputs)
        self.low = [-math.inf] * n
        self.high = [math.inf] * n
        self.frozen_s = [0.0] * n  # 0: not checked
        frozen = checks.frozen_s if frozen_s is None else frozen_s
        for i, p in enumerate(image.inputs):
            if p.kind == "thermocouple":
                lo, hi = (
                    TC_RANGE.get(p.params.get("tc", ""), (-math.inf, math.inf))
                    if checks.tc_type_range
                    else (-math.inf, math.inf)
                )
                self.low[i] = max(lo, checks.thermocouple.low)
                self.high[i] = min(hi, checks.thermocouple.high)
                self.frozen_s[i] = frozen
            elif p.kind == "current_4_20":
                self.frozen_s[i] = frozen  # range: NAMUR NE 43 in the scaling
            if p.device in digital_devices:
                self.frozen_s[i] = 0.0
            elif p.kind == "analog" and p.signal == "drive/armature_current":
                self.low[i], self.high[i] = checks.armature_current.low, checks.armature_current.high
                self.frozen_s[i] = frozen
        self._arrays = bool(getattr(image, "arrays", False))
        if self._arrays:
            self._low, self._high = np.array(self.low), np.array(self.high)
            self._frozen = np.array(self.frozen_s)
            self._checked = self._frozen > 0.0
            self._last_a = np.full(n, math.nan)
            self._since_a = np.full(n, math.inf)
            self.fault_code = np.zeros(n, dtype=np.int8)
        else:
            # (index, low, high, frozen_s) of every input: an input without a check has the range
            # (-inf, inf), which only NaN is outside, and no frozen check (0)
            self._checks = list(zip(range(n), self.low, self.high, self.frozen_s))
            self._last = [math.nan] * n
            self._since = [math.inf] * n  # when the value last changed
            self._fault: list[str | None] = [None] * n

    @property
    def fault(self) -> list[str | None]:
        """Why each input is bad (None: no fault found): a list, indexed like the image."""
        if self._arrays:
            return [FAULTS[c] for c in self.fault_code.tolist()]
        return self._fault

    def apply(self, t: float) -> None:
        if self._arrays:
            self._apply_arrays(t)
            return
        img = self.image
        value, quality = img.value, img.quality
        last, since, fault = self._last, self._since, self._fault
        inf = math.inf
        for i, lo, hi, f in self._checks:
            if quality[i] == BAD:
                fault[i] = DEVICE
                since[i] = inf  # a fault breaks a frozen run
                continue
            v = value[i]
            if not lo <= v <= hi:  # NaN too
                quality[i] = BAD
                fault[i] = OUT_OF_RANGE
                since[i] = inf
                continue
            if f > 0.0:
                if v != last[i] or since[i] == inf:
                    last[i] = v
                    since[i] = t
                elif t - since[i] >= f:
                    quality[i] = BAD
                    fault[i] = FROZEN
                    continue
            fault[i] = None

    def _apply_arrays(self, t: float) -> None:
        """The loop above as array operations (the same outcome input by input)."""
        img = self.image
        v, q = img.value, img.quality
        assert isinstance(v, np.ndarray) and isinstance(q, np.ndarray)
        last, since, code = self._last_a, self._since_a, self.fault_code
        device = q == BAD
        with np.errstate(invalid="ignore"):
            in_range = (self._low <= v) & (v <= self._high)  # NaN: out of range
        out = ~device & ~in_range
        checked = ~device & in_range & self._checked
        moved = checked & ((v != last) | (since == math.inf))
        last[moved] = v[moved]
        since[moved] = t
        frozen = checked & ~moved & (t - since >= self._frozen)
        since[device | out] = math.inf
        q[out | frozen] = BAD
        code[:] = 0
        code[device] = 1
        code[out] = 2
        code[frozen] = 3
