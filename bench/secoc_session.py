"""The controller's SecOC session as the valve sees it, from the valve's ``VALVE_FV`` frames.

The valve announces (every 100 ms, and with each lockstep re-send) the last VALVE_CMD
freshness value it accepted, or the one it restored after a restart, as ``fv_high`` (its bits
4 and up). Before this controller's first SECOC_SYNC, a session below it is moved above it
(``Codec.start_above``), so the valve can adopt it: a second session against a valve that
stayed up (a lockstep run sends faster than the wall clock that seeds a session's freshness)
is adopted at once instead of climbing at the re-send rate. Once the session's sync is out,
a valve whose freshness stays below the session's first value for ``REFUSED_AFTER``
announcements, counted once a command of it has gone out (a sync sent while the controller
waits for its first authenticated feedback is not yet a refusal), has not taken it (the valve
is not idle, or keeps refusing): FAULT
SESSION_REFUSED, with why; so is a VALVE_FV that does not verify with the key (the keys
differ) ``REFUSED_AFTER`` times in a row. A valve beyond this session's freshness accepted
someone else's: the session moves above it and syncs again (another controller is reported by
``bench.intake`` as SECOND_CONTROLLER).
"""

from __future__ import annotations

from bench.supervisor import Supervisor
from dbc import secoc
from dbc.codec import Codec
from dbc.enums import FaultCode

REFUSED_AFTER = 3  # VALVE_FV announcements in a row that show the session not taken


class SecocSession:
    """Follows the valve's VALVE_FV for ``codec``'s session; ``resync`` asks for a sync."""

    def __init__(self, codec: Codec, sup: Supervisor) -> None:
        self.codec = codec
        self.sup = sup
        self.base: int | None = None  # first FV of the session's last sync (None: none sent)
        self.valve_fv_high: int | None = None  # the valve's last announcement
        self.resync = False  # a SECOC_SYNC must go out before the next VALVE_CMD
        self._below = 0
        self._fv_at_sync = -1  # the codec's freshness when the last sync went out
        self.unverified_fv = 0  # VALVE_FV in a row that did not verify

    def synced(self, fv: int) -> None:
        """A SECOC_SYNC went out announcing ``fv`` (the next VALVE_CMD's freshness)."""
        self.base = fv >> secoc.COUNTER_BITS << secoc.COUNTER_BITS
        self._fv_at_sync = fv
        self.resync = False

    def valve_fv(self, fv_high: int) -> None:
        """A verified VALVE_FV."""
        self.valve_fv_high = fv_high
        self.unverified_fv = 0
        ours_last = (self.codec.freshness - 1) >> secoc.COUNTER_BITS  # block of our last sent
        if self.base is None or fv_high > ours_last:  # not started, or beyond us: move above
            if self.codec.start_above(fv_high) and self.base is not None:
                self.resync = True
            return
        if self.codec.freshness == self._fv_at_sync:
            return  # no command since the sync (waiting for feedback): nothing to take yet
        if fv_high < self.base >> secoc.COUNTER_BITS:  # the valve has not taken this session
            self._below += 1
            if self._below >= REFUSED_AFTER:
                self.sup.report(FaultCode.SESSION_REFUSED, (
                    f"the valve has not taken this controller's SecOC session for "
                    f"{self._below} VALVE_FV frames (its freshness {fv_high << 4} is below the "
                    f"session's {self.base}): another session holds it, or it refuses ours"))
        else:
            self._below = 0

    def unverified(self) -> None:
        """A VALVE_FV whose MAC does not verify with this controller's key."""
        self.unverified_fv += 1
        if self.unverified_fv >= REFUSED_AFTER:
            self.sup.report(FaultCode.SESSION_REFUSED, (
                f"{self.unverified_fv} VALVE_FV frames in a row do not verify with this "
                "controller's SecOC key: the valve's key differs, it will refuse every command"))
