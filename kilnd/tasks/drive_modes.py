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


ENCODER_BAD, CURRENT_BAD, OVERRUN, OVERSPEED = "encoder bad", "armature current bad", "overrunning", "overspeed"
HOT_HYSTERESIS_C = 20.0  # cold only this far below hot_above_c: no creep/stop chatter


class DriveModes:
    def __init__(self, safe: SafeState, startup_grace_s: float = 10.0) -> None:
        self.cfg = safe
        self.creep_rpm = safe.creep_rpm
        self.mode: str = safe.initial_mode
        self.safe_reason: str | None = None
        # The operator's creep or stop, which the safe state obeys (except creep when blind).
        self.operator_choice: str | None = None
        self.changed = True
        self.hot = True  # until a temperature says otherwise
        self.startup_grace_s = startup_grace_s
        self._t_first: float | None = None
        self._encoder_bad_since: float | None = None
        self._current_bad_since: float | None = None
        self._overspeed_since: float | None = None
        self._cause: str | None = None  # the cause now, latched or not
        self._encoder_seen = False
        self._current_seen = False
        self._quiet = False  # the last observe found nothing to watch (see observe; after the first)
        self._hot_for = math.nan  # the temperature `hot` was last decided for

    # -- per cycle ------------------------------------------------------------------------
    def observe(
        self,
        t: float,
        encoder_bad: bool,
        current_bad: bool,
        overrun_s: float,
        temperature_c: float,
        overspeed: bool = False,
    ) -> None:
        """``overrun_s``: how long the task has overrun every cycle (since its last on-time
        cycle); ``temperature_c``: the kiln's hottest temperature, NaN if unknown."""
        s = self.cfg
        if self._quiet and not (encoder_bad or current_bad or overspeed) and overrun_s < s.max_overrun_s:
            # The usual cycle (both inputs good and seen, nothing pending, no safe state): what the
            # general path below would do comes down to this (and the temperature, which comes
            # once a second, changes it only when it changes).
            if temperature_c != self._hot_for:
                self.hot = kiln_is_hot(temperature_c, s.hot_above_c, self.hot)
                self._hot_for = temperature_c
            self._cause = None
            return
        if self._t_first is None:
            self._t_first = t
        self.hot = kiln_is_hot(temperature_c, s.hot_above_c, self.hot)
        self._hot_for = temperature_c
        # An input counts as lost only once it has been good, or after the start-up grace: a
        # device still connecting at start-up is not a failure of a running drive.
        grace_over = t - self._t_first >= self.startup_grace_s
        self._encoder_seen |= (not encoder_bad) or grace_over
        self._current_seen |= (not current_bad) or grace_over
        encoder_bad &= self._encoder_seen
        current_bad &= self._current_seen
        self._encoder_bad_since = (
            (self._encoder_bad_since if self._encoder_bad_since is not None else t) if encoder_bad else None
        )
        self._current_bad_since = (
            (self._current_bad_since if self._current_bad_since is not None else t) if current_bad else None
        )
        # Overspeed held for stale_s: one estimator transient (a count that jumped) is not one.
        self._overspeed_since = (
            (self._overspeed_since if self._overspeed_since is not None else t) if overspeed else None
        )
        self._quiet = (
            self._encoder_seen
            and self._current_seen
            and self._encoder_bad_since is None
            and self._current_bad_since is None
            and self._overspeed_since is None
        )
        cause = None
        if self._encoder_bad_since is not None and t - self._encoder_bad_since >= s.stale_s:
            cause = ENCODER_BAD
        elif self._current_bad_since is not None and t - self._current_bad_since >= s.stale_s:
            cause = CURRENT_BAD
        elif overrun_s >= s.max_overrun_s:
            cause = OVERRUN
        elif self._overspeed_since is not None and t - self._overspeed_since >= s.stale_s:
            cause = OVERSPEED
        self._cause = cause
        if cause is not None and self.safe_reason is None:
            self.safe_reason = cause
            self.changed = True
        self._quiet = self._quiet and cause is None and self.safe_reason is None
        if self.safe_reason is not None:
            # Creep needs a speed measurement: blind, neither a held current (the lab kiln's
            # friction falls with speed: it runs away) nor the drive model (its eccentric load
            # stalls it) is safe, so a kiln without its encoder coasts to rest, hot or not.
            if self._encoder_bad_since is not None:
                want = STOP
            elif self.operator_choice is not None:
                want = self.operator_choice
            else:
                want = CREEP if self.hot else STOP
            if want != self.mode:
                self.mode = want
                self.changed = True

    # -- operator -------------------------------------------------------------------------
    def refuse_mode(self, mode: str) -> str | None:
        """Why ``mode`` cannot be entered now, or None."""
        reason, cause = self.safe_reason, self._cause
        if reason is not None and cause is not None and mode in (AUTO, MANUAL):
            return (
                f"the drive is in its safe state ({reason}) and the cause is still "
                f"present ({cause}); only creep or stop are possible"
            )
        return None

    def set_mode(self, mode: str) -> str | None:
        why = self.refuse_mode(mode)
        if why is not None:
            return why
        if mode in (AUTO, MANUAL):
            self.safe_reason = None
            self.operator_choice = None
        else:
            self.operator_choice = mode
        self.mode = mode
        self.changed = True
        return None

    @property
    def operator_stop(self) -> bool:
        return self.operator_choice == STOP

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


def kiln_is_hot(temperature_c: float, hot_above_c: float, was_hot: bool = True) -> bool:
    """Hot above ``hot_above_c``, cold below it minus HOT_HYSTERESIS_C, as before in between.
    Unknown (NaN) counts as hot: creeping a cold kiln costs little, stopping a hot one bends it."""
    if not math.isfinite(temperature_c) or temperature_c > hot_above_c:
        return True
    if temperature_c < hot_above_c - HOT_HYSTERESIS_C:
        return False
    return was_hot
