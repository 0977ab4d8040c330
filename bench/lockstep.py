"""The controller node's lockstep driver: one step per simulator tick, in virtual time.

The tick is the one after the last, unless a SIM_STATUS came before the pair: then it is its
sim_time (on the status cycle, and on every re-send). The first tick is a pair that follows a
SIM_STATUS. A re-send of the tick already stepped is answered with the same command, without
stepping (docs/architecture.md), after a SECOC_SYNC (SecOC on: the valve may adopt the session
now); re-sends of it for longer than ``lockstep_timeout_s`` end the run in FAULT
SESSION_REFUSED: the valve does not take this controller's commands. A command is sent only
once nothing more is queued: it answers the newest burst. A backlog of re-sends (a controller
that started, or stalled, after 16 or more of them) would otherwise be answered burst by burst,
and with a 4-bit alive counter some of those answers carry the counter of a later tick's
POS_FB, which the simulator would step on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dbc.enums import ControllerState, FaultCode

if TYPE_CHECKING:
    from bench.loop import ControllerNode


def run_lockstep(node: ControllerNode) -> None:
    """Run ``node`` in lockstep with the simulator for its duration (or until it goes)."""
    node.wait_first_feedback()
    intake = node.intake
    sup = node.sup
    t_first: float | None = None
    last_time: float | None = None
    # The first pair stepped is one that follows a SIM_STATUS here: what the wait read may
    # mix two bursts (a PRES_FB of one re-send with the POS_FB of the next), and stepping on
    # it would pair every later POS_FB with the PRES_FB of the tick before. The simulator
    # re-sends its first tick, SIM_STATUS first, until it is answered.
    pending: float | None = None  # the time a SIM_STATUS gave the pair that follows it
    got_pos = got_pres = False
    k = 0
    node.next_status = node.clock()
    timeout = node.opts.lockstep_timeout_s
    spin = node.lockstep_spin
    dt = node.dt
    owe = False  # the newest burst's command is still to be sent
    resent_since: float | None = None  # since when the simulator re-sends the tick stepped
    last_pair = node.clock()  # when the last valid POS_FB and PRES_FB pair came
    while k < node.n_ticks:
        if got_pos and got_pres:
            got_pos = got_pres = False
            if pending is None and last_time is not None:
                pending = last_time + dt
            if pending is None:  # the first pair without its SIM_STATUS: wait for a re-send
                continue
            if last_time is not None and abs(pending - last_time) < 0.5 * dt:
                # the simulator re-sent a tick: answer, don't step
                sup.apply_pending(node.k, node.k * dt)  # faults in the burst
                if sup.state is not ControllerState.RUNNING:
                    node.u = sup.safe_command
                node.used_counter = node.fb.pos_counter  # the same sample, already used
                if node.session is not None:  # our command was not taken: sync again with it
                    node.session.resync = True
                now = node.clock()
                if resent_since is None:
                    resent_since = now
                elif now - resent_since > timeout:  # it keeps refusing: end, and say why
                    _refused(node, now - resent_since)
                    return
            else:
                if t_first is None:
                    t_first = pending
                # virtual time: the feedback is as fresh as the simulator's tick
                node.fb.t_pos = node.fb.t_pres = node.clock()
                node._tick(round((pending - t_first) / dt), 0.0, send=False)
                last_time = pending
                resent_since = None
                k += 1
            owe = True
            pending = None
            node.maybe_status()
            continue
        msg = intake.recv(0.0) if owe else None  # a backlog: the command waits for its end
        if msg is None:
            if owe:
                node.send_command(node.u)
                owe = False
            msg = intake.recv(timeout, spin)
        if msg is None:  # a bus error (FAULT), or the simulator is gone (SAFE): no clock
            t = node.k * dt
            sup.apply_pending(node.k, t)
            sup.trip(node.k, t, FaultCode.RX_TIMEOUT,
                     f"lockstep: no frame from the simulator for {timeout:g} s", latch=False)
            node.result.reason = sup.message
            node.events()
            return
        now = node.clock()
        r = intake.frame(msg, now)
        if r is None or not r.ok:  # an own echo, another sender's frame, a bad frame
            if now - last_pair > timeout:  # frames, but no valid pair: it will not step
                _no_pair(node, now - last_pair)
                return
            continue
        if (r.name == "POS_FB" and got_pres) or (r.name == "PRES_FB" and got_pos):
            last_pair = now
        if r.name == "SIM_STATUS":
            pending, got_pos, got_pres = intake.sim_time, False, False
        elif r.name == "POS_FB":
            got_pos = True
        elif r.name == "PRES_FB":
            got_pres = True
    if owe:
        node.send_command(node.u)


def _refused(node: ControllerNode, for_s: float) -> None:
    """The simulator re-sends the tick already stepped for longer than the lockstep timeout:
    the valve does not take this controller's commands. FAULT SESSION_REFUSED (unless a fault
    is latched already, which then says why), and the run ends."""
    sup = node.sup
    t = node.k * node.dt
    sup.apply_pending(node.k, t)
    why = ("its SecOC session is refused (another controller's, or a key that differs)"
           if node.session is not None else "another controller's counter stream holds it")
    sup.trip(node.k, t, FaultCode.SESSION_REFUSED,
             f"lockstep: the simulator has re-sent tick {node.k} for {for_s:.1f} s: the valve "
             f"does not take this controller's commands: {why}")
    node.result.reason = sup.message
    node.events()


def _no_pair(node: ControllerNode, for_s: float) -> None:
    """Frames keep coming but no valid POS_FB and PRES_FB pair (corrupted feedback): the
    simulator cannot be answered, so lockstep cannot go on. SAFE RX_TIMEOUT (a fault latched
    by the bad frames stays), and the run ends."""
    sup = node.sup
    t = node.k * node.dt
    sup.apply_pending(node.k, t)
    sup.trip(node.k, t, FaultCode.RX_TIMEOUT,
             f"lockstep: no valid POS_FB and PRES_FB from the simulator for {for_s:.1f} s",
             latch=False)
    node.result.reason = sup.message
    node.events()
