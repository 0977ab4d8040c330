"""The controller node's real-time driver: a 1 kHz ``FixedRate`` clock, phase-locked.

After the first feedback, ``lock_in_s`` of ticks with the valve disabled lock the tick grid to
the sensor frames (``bench.phase_lock``); then each tick drains the bus, waits (up to the next
deadline's margin) for a sample that is late, and runs the node's tick.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from bench.phase_lock import phase_step, sample_offset
from canbus.rate import FixedRate

if TYPE_CHECKING:
    from bench.loop import ControllerNode


def run_realtime(node: ControllerNode) -> None:
    """Run ``node`` in real time for its duration."""
    opts = node.opts
    node.wait_first_feedback()
    rate = FixedRate(node.dt, clock=node.clock, sleep=node.sleep, spin_s=opts.spin_s)
    if opts.sync_to_feedback:
        _lock_in(node, rate)
    node.next_status = node.clock()
    while True:
        k = rate.wait()
        if k >= node.n_ticks:  # ticks skipped past the end are not the run's overruns
            node.result.overruns = rate.overruns - (k - node.n_ticks)
            break
        node.result.overruns = rate.overruns
        if node.peer is not None:
            node.peer(node.clock())
        node._drain()
        if opts.sync_to_feedback:
            node.sample_ahead = 0
            if _new_sample(node):  # in at wake-up: maybe the next one, or an older one
                node.sample_ahead = sample_offset(node.wall() - node.fb.pos_stamp,
                                                  node.clock() - rate.deadline(k), node.dt,
                                                  opts.sync_offset_s)
            else:  # awaited: this tick's own, late
                _await_sample(node, rate.deadline() - opts.sync_wait_margin_s)
        node.fb_age = node.wall() - node.fb.pos_stamp  # by the frame's receive timestamp
        if opts.sync_to_feedback:
            _phase_lock(node, rate)
        node._tick(k, rate.lateness)
        node.maybe_status()


def _lock_in(node: ControllerNode, rate: FixedRate) -> None:
    """READY: phase-lock to the sensor frames for lock_in_s, valve disabled, before the
    first control tick; then restart the tick count at 0."""
    for _ in range(round(node.opts.lock_in_s / node.dt)):
        rate.wait()
        if node.peer is not None:
            node.peer(node.clock())
        node._drain()
        node.fb_age = node.wall() - node.fb.pos_stamp
        _phase_lock(node, rate)
        node.send_valve(node.cfg.loop.safe_command, False)
    rate.restart()  # the next deadline is control tick 0


def _new_sample(node: ControllerNode) -> bool:
    """POS_FB and PRES_FB of a sample not used yet are in."""
    fb = node.fb
    return fb.pos_counter != node.used_counter and fb.t_pres >= fb.t_pos - 5e-4


def _await_sample(node: ControllerNode, until: float) -> None:
    """A late sample: wait for it (until the next deadline's margin) rather than control
    on the old one; the command would otherwise act a tick later than predicted."""
    intake = node.intake
    while (left := until - node.clock()) > 0.0:
        msg = intake.recv(left)
        if msg is None:
            return
        intake.frame(msg, node.clock())
        if _new_sample(node):
            return


def _phase_lock(node: ControllerNode, rate: FixedRate) -> None:
    """Shift the tick grid toward sync_offset_s after the newest POS_FB's arrival."""
    o = node.opts
    step = phase_step(node.fb_age, node.dt, o.sync_offset_s, o.sync_gain, o.sync_max_step_s)
    if step is not None:
        rate.shift(step)
