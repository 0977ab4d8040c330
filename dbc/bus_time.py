"""Bus time of the control loop's frames, from the DBC's frame lengths and priorities.

Each tick the sensors queue their 1 kHz feedback frames at the sample instant; they go out
back to back, so the controller has the whole sample when the last of them ends (listed in
arbitration order; with authenticated feedback PRES_FB goes first and POS_FB, tagged over it,
right after: the same sum). Its command frames then cross the bus the same way. A frame's
time is its bits over the bit rate: ``worst`` counts the most stuff bits a frame can carry
(``dbc.busload.frame_bits``: 135 bits for 8 bytes, docs/can.md), ``nominal`` none (47 + 8*DLC
bits with an 11-bit ID: 111 for 8 bytes). Not counted: a lower-priority frame already on
the wire when a loop frame is queued (at most one frame, 135 us at 1 Mbit/s), and the
SECOC_SYNC before every 100th command (135 us more on that tick).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

from dbc.busload import frame_bits
from dbc.codec import Codec
from dbc.frames import FrameSpec

Stuffing = Literal["worst", "nominal"]
STUFFING: tuple[Stuffing, ...] = ("worst", "nominal")
CONTROLLER = "CONTROLLER"


def bits(dlc: int, stuffing: str = "worst", extended: bool = False) -> int:
    """Bits of one classic data frame with its 3-bit interframe space: ``worst`` or ``nominal``
    stuffing."""
    if stuffing == "worst":
        return frame_bits(dlc, extended)
    if stuffing == "nominal":
        return (54 if extended else 34) + 8 * dlc + 13
    raise ValueError(f"stuffing must be one of {STUFFING}, not {stuffing!r}")


def frame_time(spec: FrameSpec, bitrate: float, stuffing: str = "worst") -> float:
    """Time one frame takes on the bus [s]."""
    if not bitrate > 0.0:
        raise ValueError(f"bitrate must be > 0, not {bitrate}")
    return bits(spec.length, stuffing, spec.message.is_extended_frame) / bitrate


class LoopBusTimes(NamedTuple):
    """The control loop's frames and their bus times [s]."""

    feedback: tuple[str, ...]  # the controller's per-tick input frames, in arbitration order
    command: tuple[str, ...]  # its per-tick output frames, in arbitration order
    feedback_s: float  # sample instant (frames queued) to the last feedback frame's end
    command_s: float  # command queued to the last command frame's end


def loop_bus_times(codec: Codec, dt: float, bitrate: float,
                   stuffing: str = "worst") -> LoopBusTimes:
    """Bus times of the frames the controller receives and sends every tick (cycle ``dt``)."""
    per_tick = sorted((f for f in codec.by_id.values() if abs(f.cycle_time - dt) < 1e-9),
                      key=lambda f: f.frame_id)
    fb = [f for f in per_tick if CONTROLLER in f.receivers and CONTROLLER not in f.senders]
    cmd = [f for f in per_tick if CONTROLLER in f.senders]
    return LoopBusTimes(
        tuple(f.name for f in fb), tuple(f.name for f in cmd),
        sum(frame_time(f, bitrate, stuffing) for f in fb),
        sum(frame_time(f, bitrate, stuffing) for f in cmd),
    )
