"""Bus load from the DBC's cycle times, and the tables ``docs/can.md`` embeds.

``python -m dbc.busload`` prints the frame, signal and bus-load tables of ``docs/can.md``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, NamedTuple

from cantools.database.can import Database

from dbc.codec import Codec
from dbc.frames import E2E_SIGNALS, DatabaseError

DEFAULT_BITRATE = 1_000_000


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits of one classic CAN data frame, stuffing and 3-bit interframe space in.

    Stuffing applies from SOF to the end of the CRC field (34 + 8*dlc bits for an 11-bit ID,
    54 + 8*dlc for 29-bit), at most one stuff bit per 4 bits after the first; then 13 fixed
    bits: CRC delimiter, ACK slot and delimiter, 7 EOF, 3 IFS. ``frame_bits(8) == 135``.
    """
    stuffed = (54 if extended else 34) + 8 * dlc
    return stuffed + 13 + (stuffed - 1) // 4


class LoadRow(NamedTuple):
    """One frame's share of the bus."""

    name: str
    frame_id: int
    dlc: int
    period: float  # [s]
    bits: int  # worst case per frame
    load: float  # fraction of the bit rate


class BusLoad(NamedTuple):
    """Worst-case bus load of every cyclic frame at its GenMsgCycleTime."""

    bitrate: int
    rows: tuple[LoadRow, ...]
    total: float  # fraction of the bit rate


def bus_load(database: Database, bitrate: int | None = None) -> BusLoad:
    """Worst-case load from the DBC's cycle times; ``bitrate`` defaults to its Baudrate."""
    if bitrate is None:
        bus_rates = [b.baudrate for b in database.buses if b.baudrate]
        bitrate = bus_rates[0] if bus_rates else DEFAULT_BITRATE
    rows = []
    for m in sorted(database.messages, key=lambda m: m.frame_id):
        if not m.cycle_time:
            raise DatabaseError(f"{m.name}: no GenMsgCycleTime")
        bits = frame_bits(m.length, m.is_extended_frame)
        period = m.cycle_time / 1000.0
        rows.append(LoadRow(m.name, m.frame_id, m.length, period, bits, bits / period / bitrate))
    return BusLoad(bitrate, tuple(rows), sum(r.load for r in rows))


def _names(nodes: Iterable[str]) -> str:
    return ", ".join(sorted(nodes))


def _signal_type(signal: Any) -> str:
    if signal.conversion.is_float:
        return f"float{signal.length}"
    return f"{'s' if signal.is_signed else 'u'}{signal.length}"


def markdown_tables(codec: Codec) -> str:
    """Frame, signal and bus-load tables (Markdown), as embedded in ``docs/can.md``."""
    database = codec.database
    messages = sorted(database.messages, key=lambda m: m.frame_id)
    lines = [
        "| ID | Frame | DLC | Period | E2E data ID | Max counter delta | Senders | Receivers |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in messages:
        spec = codec.by_id[m.frame_id]
        lines.append(
            f"| 0x{m.frame_id:03X} | {m.name} | {m.length} | {m.cycle_time} ms "
            f"| 0x{spec.data_id:04X} | {spec.max_delta} | {_names(m.senders)} "
            f"| {_names(m.receivers)} |"
        )
    lines += [
        "",
        "| Frame | Signal | Start bit | Type | Scale | Offset | Min | Max | Unit | Meaning |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in messages:
        for s in m.signals:
            if s.name in E2E_SIGNALS:
                continue
            c = s.conversion
            meaning = s.comment or ""
            if s.choices:
                meaning += " " + ", ".join(f"{int(k)} {v}" for k, v in s.choices.items())
            lines.append(
                f"| {m.name} | {s.name} | {s.start} | {_signal_type(s)} | {c.scale:.10g} "
                f"| {c.offset:.10g} | {s.minimum:.10g} | {s.maximum:.10g} | {s.unit or ''} "
                f"| {meaning.strip()} |"
            )
    load = bus_load(database)
    lines += [
        "",
        f"| ID | Frame | DLC | Period | Worst-case bits | Load at {load.bitrate / 1e6:g} Mbit/s |",
        "|---|---|---|---|---|---|",
    ]
    for r in load.rows:
        lines.append(
            f"| 0x{r.frame_id:03X} | {r.name} | {r.dlc} | {r.period * 1e3:g} ms | {r.bits} "
            f"| {100 * r.load:.2f} % |"
        )
    lines.append(f"| | **total** | | | | **{100 * load.total:.2f} %** |")
    return "\n".join(lines) + "\n"


def main() -> None:
    """Print the tables of ``docs/can.md`` for the packaged DBC."""
    print(markdown_tables(Codec.load()), end="")


if __name__ == "__main__":
    main()
