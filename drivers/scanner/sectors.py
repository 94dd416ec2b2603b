"""A shell scanner's 4-20 mA sector outputs as a coarse profile (``scanner-sectors``).

Scanners also drive one current loop per sector and statistic (min, max, mean over the sector for
the last revolution). Those loops are ordinary points (``shell/sector/{k}/mean``, ...) on the
analog-input devices they are wired to (an NI 9203, a T7 AIN with a shunt), read and scaled by
those devices' drivers with NAMUR NE 43. This driver owns no device: it is *derived*
(the composite hardware reads it after the real devices of the same cycle) and assembles the
sector means into the task's ``shell_profile`` point, at the sector centres, with each sector's
loop quality.

There is no revolution counter on a current loop. The outputs hold between revolutions, so a
change of any sector mean by more than ``checks.change_c`` (or of any sector's quality) is a new
revolution: the point's value counts them. No change for ``checks.max_lap_s``: stuck or stopped,
BAD. A sector whose max (the mean if no max is wired) reaches ``checks.hot_spot_c``: UNCERTAIN.
More than ``checks.max_dropout`` of the sectors BAD: the profile UNCERTAIN; all of them: BAD.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from drivers.base import DeviceError
from drivers.scanner.quality import BAD, GOOD, UNCERTAIN
from kilnd.config.scanner import ScannerSectors
from kilnd.io.image import PROFILE_KIND, IOImage
from kilnd.signals.names import sector_key
from kilnd.signals.points import Point
from kilnd.signals.profiles import AxialProfile


class ScannerSectorsDriver:
    derived = True  # reads other devices' points: after them, in the same cycle

    def __init__(
        self,
        name: str,
        settings: ScannerSectors,
        inputs: list[Point],
        outputs: list[Point],
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        """``clock`` times the revolutions (max_lap_s), ``wall`` stamps them (the profile's ts):
        a simulation on virtual time gives its own."""
        if outputs:
            raise ValueError(f"device '{name}': a scanner has no outputs ({', '.join(p.signal for p in outputs)})")
        if len(inputs) != 1 or inputs[0].kind != PROFILE_KIND:
            raise ValueError(
                f"device '{name}': a scanner-sectors gives one {PROFILE_KIND} point, its profile; got "
                + ", ".join(f"{p.signal} ({p.kind})" for p in inputs)
            )
        self.name = name
        self.settings = settings
        self.inputs = inputs
        self.outputs = outputs
        self._clock, self._wall = clock, wall
        secs = settings.sectors
        n = len(secs)
        self._centres = np.array([s.centre_m for s in secs])
        self._means = [sector_key(k, "mean") for k in range(1, n + 1)]
        self._hots = [
            sector_key(k, "max") if s.max is not None else sector_key(k, "mean") for k, s in enumerate(secs, 1)
        ]
        self._own = AxialProfile(n, settings.unit)
        self._profile = self._own
        self._mean_idx: list[int] | None = None
        self._hot_idx: list[int] = []
        self._iv: list[float] = []
        self._iq: list[int] = []
        self._v = np.full(n, np.nan)
        self._q = np.full(n, BAD, dtype=np.int8)
        self._last_v = np.full(n, np.nan)
        self._last_q = np.full(n, -1, dtype=np.int8)
        self._revolution = 0
        self._changed_at = -math.inf
        self._quality = BAD
        self.status = "no revolution yet"

    def bind_image(self, image: IOImage) -> None:
        try:
            self._mean_idx = [image.index(s) for s in self._means]
            self._hot_idx = [image.index(s) for s in self._hots]
        except KeyError as exc:
            self._mean_idx = None
            self.status = f"the task does not read the sector loop {exc.args[0]}"
            return
        self._profile = image.profiles.get(self.inputs[0].signal, self._own)
        self._iv, self._iq = image.value, image.quality

    # -- DeviceDriver ------------------------------------------------------------------------
    def open(self) -> None:
        """Nothing to connect: the loops' own devices are opened (and reopened) by themselves."""

    def read(self, values: list[float], quality: list[int]) -> None:
        idx = self._mean_idx
        if idx is None:  # a task that reads the profile without its loops: a wiring mistake
            values[0], quality[0] = math.nan, BAD
            return
        c = self.settings.checks
        v, q, iv, iq = self._v, self._q, self._iv, self._iq
        for k, i in enumerate(idx):
            v[k] = iv[i]
            q[k] = iq[i]
        if c.hot_spot_c is not None:
            for k, i in enumerate(self._hot_idx):
                if iq[i] != BAD and iv[i] >= c.hot_spot_c and q[k] == GOOD:
                    q[k] = UNCERTAIN
        v[q == BAD] = np.nan
        now = self._clock()
        with np.errstate(invalid="ignore"):
            moved = np.abs(v - self._last_v) > c.change_c
        changed = bool(np.any(moved | (np.isfinite(v) != np.isfinite(self._last_v)) | (q != self._last_q)))
        if changed:
            self._revolution += 1
            self._changed_at = now
            self._last_v[:] = v
            self._last_q[:] = q
            self._profile.set(self._centres, v, q, self._revolution, self._wall())
            bad = int(np.count_nonzero(q == BAD))
            if bad == len(q):
                self._quality, self.status = BAD, "every sector loop is bad"
            elif bad > c.max_dropout * len(q):
                self._quality, self.status = UNCERTAIN, f"{bad} of {len(q)} sector loops bad"
            else:
                self._quality, self.status = GOOD, "ok"
        values[0] = float(self._revolution) if self._revolution else math.nan
        if not self._revolution or now - self._changed_at > c.max_lap_s:
            quality[0] = BAD
        else:
            quality[0] = self._quality

    def write(self, values: list[float]) -> None:
        if values:
            raise DeviceError(f"{self.name}: a scanner has no outputs")

    def close(self) -> None:
        pass
