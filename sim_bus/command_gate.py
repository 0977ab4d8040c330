"""Which VALVE_CMD the valve takes: the codec's checks, one alive-counter stream, SecOC sessions.

Source rule (one controller, one alive-counter stream): a command is accepted only if its
counter continues the last *accepted* command (``dbc.receiver.counter_status``: delta
1..E2EMaxDeltaCounter), so a second sender on the same ID (``sim_bus.faults`` "rogue") is
rejected as COUNTER_REPEAT/JUMP while the controller's frames keep acting. After a real loss the
gate resynchronises on a new stream only when the codec's Receiver sees it continue itself
(status OK) after ``RESYNC_AFTER`` counter rejections in a row. Limit: a second stream running
1..max-delta counts just ahead of the controller's, or one sending while the controller is
silent, cannot be told apart by counters.

SecOC (a codec with a key, ``[secoc]`` in the config; docs/can.md "Source authentication")
closes that gap: the codec's Receiver passes a VALVE_CMD only when its MAC verifies with the
freshness value rebuilt from the last authenticated one (else ``AUTH_ERROR``, counted in
``rejected`` like every rejection; ``NO_FRESHNESS`` before any sync). A verified SECOC_SYNC is
adopted as the sender's new session only at start (no session yet) or while idle (the node's
valve watchdog has run out: the valve is already at 0 V), and only above the last
authenticated freshness value, and above the one restored after a restart (``store``:
``sim_bus.freshness_store``); periodic syncs of the running session change nothing.
"""

from __future__ import annotations

import can

from dbc.codec import Codec
from dbc.enums import Status
from dbc.receiver import Decoded, counter_status
from sim_bus.freshness_store import FreshnessStore

RESYNC_AFTER = 2  # VALVE_CMD counter rejections in a row before a new stream may take over
_COUNTER_CHECKED = frozenset({Status.OK, Status.COUNTER_REPEAT, Status.COUNTER_JUMP})


class CommandGate:
    """The valve's gate on VALVE_CMD and SECOC_SYNC; ``rx`` decodes every received frame."""

    def __init__(self, codec: Codec, store: FreshnessStore | None = None) -> None:
        self.rx = codec.receiver()
        self.store = store if codec.secured else None  # the FV kept across a restart
        valve = codec.frame("VALVE_CMD")
        self._max_delta = valve.max_delta
        self._limits = valve.limits
        self.secured = self.rx.secured
        self.accepted_counter = -1  # alive counter of the last accepted VALVE_CMD (-1: none)
        self._rejected_in_row = 0
        self.rejected: dict[Status, int] = {}  # VALVE_CMD rejections by status
        self.syncs_adopted = 0  # SecOC: verified SECOC_SYNC taken as a new session
        self.syncs_refused = 0  # verified, idle, but not above the last freshness (a replay)
        self.syncs_rejected = 0  # SECOC_SYNC failing CRC, counter or MAC
        # a freshness value restored after a restart (0: none): a new session starts above it
        self.restored_fv = self.store.restored if self.store is not None else 0

    @property
    def last_fv(self) -> int:
        """The freshness value a new session must start above (VALVE_FV): the last one
        accepted, or the one restored at start (0: none)."""
        fv = self.rx.fv
        return self.restored_fv if fv is None else max(fv, self.restored_fv)

    def decode(self, msg: can.Message) -> Decoded:
        return self.rx.decode(msg)

    def command(self, r: Decoded) -> bool:
        """A decoded VALVE_CMD: True to use it; a rejection is counted by its status."""
        status = self._status(r)
        if status is Status.OK:
            return True
        self.rejected[status] = self.rejected.get(status, 0) + 1
        return False

    def _status(self, r: Decoded) -> Status:
        status = r.status
        if status not in _COUNTER_CHECKED:
            return status  # CRC, length, range or finiteness: the codec's verdict
        last = self.accepted_counter
        if last >= 0:  # the receiver's check, against the last *accepted* command
            verdict = counter_status(r.counter, last, self._max_delta)
            if verdict is not Status.OK:
                if status is not Status.OK or self._rejected_in_row < RESYNC_AFTER:
                    self._rejected_in_row += 1
                    return verdict
            elif status is not Status.OK:  # continues our stream after a foreign frame
                for key, lo, hi in self._limits:  # the codec skipped its range check
                    if not lo <= r.signals[key] <= hi:
                        return Status.OUT_OF_RANGE
        self.accepted_counter = r.counter
        self._rejected_in_row = 0
        if self.store is not None and self.rx.fv is not None:
            self.store.accepted(self.rx.fv)
        return Status.OK

    def sync(self, r: Decoded, idle: bool) -> None:
        """A decoded SECOC_SYNC; ``idle``: no valid command for the watchdog time."""
        if not self.secured:
            return
        if r.status is not Status.OK:
            self.syncs_rejected += 1
            return
        if self.rx.fv is not None and not idle:
            return  # the running session's periodic sync, or another sender's: ignored
        fv_high = int(r.signals["sync_fv_high"])
        if (fv_high << 4) + 15 <= self.restored_fv:  # below what the valve had before a restart
            self.syncs_refused += 1
            return
        if self.rx.adopt(fv_high):
            self.syncs_adopted += 1
            self.accepted_counter = -1  # the new session's first command starts the stream
            self._rejected_in_row = 0
        else:
            self.syncs_refused += 1
