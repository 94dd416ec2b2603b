"""The drive's operating mode and safe state. Pure: fed each cycle's facts, it says what the
drive should do; the drive task does it.

Modes: auto (the configured speed program), manual (the operator's setpoint), creep
(``safe_state.creep_rpm``), stop (ramp to zero and hold standstill under the speed loop: an
eccentric kiln left without torque rolls back).

The safe state is entered when the encoder or the armature current has been BAD for
``safe_state.stale_s``, or when the drive task has overrun every cycle for ``max_overrun_s``. It latches with
its reason. While it holds, the drive creeps if the kiln is hot (or its temperature unknown) and
stops if it is cold; an operator may still command stop or creep. It is left only by an
operator's auto or manual once the cause is gone. Creep needs the encoder: without it the drive
coasts to rest (see ``observe``) and creeps once the encoder is back.
"""

from __future__ import annotations

import math

from kilnd.config.safety import SafeState

AUTO, MANUAL, CREEP, STOP = "auto", "manual", "creep", "stop"


class DriveModes:
    def __init__(self, safe: SafeState) -> None:
        self.cfg = safe
        self.creep_rpm = safe.creep_rpm
        self.mode = safe.initial_mode
        self.safe_reason: str | None = None
        self.operator_stop = False  # an explicit stop, which a hot kiln's safe state obeys
        self.changed = True
        self._encoder_bad_since: float | None = None
        self._current_bad_since: float | None = None
        self._cause: str | None = None  # the cause now, latched or not
        self._encoder_seen = False
        self._current_seen = False

    # -- per cycle ------------------------------------------------------------------------
    def observe(self, t: float, encoder_bad: bool, current_bad: bool, overrun_s: float, hot: bool) -> None:
        """``overrun_s``: how long the task has overrun every cycle (consecutive overruns x period)."""
        s = self.cfg
        # An input counts as lost only once it has been good: a device still connecting at
        # start-up is not a failure of a running drive (which has not started without it).
        self._encoder_seen |= not encoder_bad
        self._current_seen |= not current_bad
        encoder_bad &= self._encoder_seen
        current_bad &= self._current_seen
        self._encoder_bad_since = (self._encoder_bad_since if self._encoder_bad_since is not None else t) if encoder_bad else None
        self._current_bad_since = (self._current_bad_since if self._current_bad_since is not None else t) if current_bad else None
        cause = None
        if self._encoder_bad_since is not None and t - self._encoder_bad_since >= s.stale_s:
            cause = "encoder bad"
        elif self._current_bad_since is not None and t - self._current_bad_since >= s.stale_s:
            cause = "armature current bad"
        elif overrun_s >= s.max_overrun_s:
            cause = f"overrunning for {overrun_s:.2f} s"
        self._cause = cause
        if cause is not None and self.safe_reason is None:
            self.safe_reason = cause
            self.operator_stop = False
            self.changed = True
        if self.safe_reason is not None and not self.operator_stop:
            # Creep needs a speed measurement: blind, neither a held current (the lab kiln's
            # friction falls with speed: it runs away) nor the drive model (its eccentric load
            # stalls it) is safe, so a kiln without its encoder coasts to rest, hot or not.
            blind = self._encoder_bad_since is not None
            want = CREEP if hot and not blind else STOP
            if want != self.mode:
                self.mode = want
                self.changed = True

    # -- operator -------------------------------------------------------------------------
    def refuse_mode(self, mode: str) -> str | None:
        """Why ``mode`` cannot be entered now, or None."""
        if self.safe_reason is not None and mode in (AUTO, MANUAL) and self._cause is not None:
            return (f"the drive is in its safe state ({self.safe_reason}) and the cause is still "
                    f"present ({self._cause}); only creep or stop are possible")
        return None

    def set_mode(self, mode: str) -> str | None:
        why = self.refuse_mode(mode)
        if why is not None:
            return why
        if mode in (AUTO, MANUAL):
            self.safe_reason = None
        self.operator_stop = mode == STOP
        if mode != self.mode:
            self.mode = mode
        self.changed = True
        return None

    def refuse_speed(self, pending_mode: str | None = None) -> str | None:
        """A speed setpoint is taken in auto (it switches to manual) and manual only.
        ``pending_mode``: a mode command accepted but not applied yet (the intake's view)."""
        if pending_mode is not None and self.refuse_mode(pending_mode) is None:
            mode, safe = pending_mode, None if pending_mode in (AUTO, MANUAL) else self.safe_reason
        else:
            mode, safe = self.mode, self.safe_reason
        if safe is not None:
            return f"the drive is in its safe state ({safe}); send cmd/drive/mode manual first"
        if mode not in (AUTO, MANUAL):
            return f"the drive is in mode {mode}; send cmd/drive/mode manual first"
        return None


def kiln_is_hot(temperature_c: float, hot_above_c: float) -> bool:
    """Unknown (NaN) counts as hot: creeping a cold kiln costs little, stopping a hot one bends it."""
    return not (math.isfinite(temperature_c) and temperature_c <= hot_above_c)
