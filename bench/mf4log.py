"""``log.mf4``: a run's log as ASAM MDF 4.10 (asammdf), for asammdf's GUI, CANape and the like.

One channel group ``rac_log`` holds every log column as a channel on the time master (the
log's ``t``; asammdf names it ``time``), each
with its unit and a comment (``CHANNELS``); the file's header holds the run's meta
(``meta.json``: controller, plant, config, latency, ...) as common properties, the whole of it
under ``meta.json``; the raw CAN trace of a run, where it has one (`rac run --trace`), follows
as a bus-logging group (``CAN_DataFrame``, ASAM MDF bus logging, as python-can's ``MF4Writer``
writes it) with the DBC attached, so ``MDF.extract_bus_logging`` decodes it with our DBC.
``read_mf4`` gives the log back as ``bench.logfile.Log``, the meta as a dict.

asammdf is imported only here (``pip install -e '.[mf4]'``); the loop never loads it: the
log is converted after the run, from the array it wrote.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np

from bench.errors import BenchError
from bench.logfile import Log, StrPath

EXTRA = "pip install -e '.[mf4]'"
GROUP = "rac_log"  # the per-tick channel group's acquisition name
LOG_FORMATS = ("csv", "mf4", "both")

#: column -> (unit, comment). Units SI as in the log; "" where a value has none.
CHANNELS: dict[str, tuple[str, str]] = {
    "t": ("s", "sample time of the tick"),
    "y_d": ("m", "reference position"),
    "y": ("m", "position the controller used (estimate, or truth in full-state mode)"),
    "v_d": ("m/s", "reference velocity"),
    "v": ("m/s", "velocity the controller used"),
    "a_d": ("m/s^2", "reference acceleration"),
    "a": ("m/s^2", "acceleration the controller used"),
    "u": ("V", "valve command sent"),
    "p1": ("Pa", "chamber 1 pressure the controller used, absolute"),
    "p2": ("Pa", "chamber 2 pressure the controller used, absolute"),
    "ps": ("Pa", "supply pressure, absolute"),
    "pt": ("Pa", "tank pressure, absolute"),
    "sigma": ("m/s^2", "sliding variable, eq. (11) (the ARC: its velocity error eps, m/s)"),
    "theta1_hat": ("m^3*sqrt(Pa)/(s*V*kg)", "estimate of theta1 = beta*eta/M (eq. 9)"),
    "theta2_hat": ("m^3*Pa/kg", "estimate of theta2 = V0*beta/M (eq. 9)"),
    "theta3_hat": ("1/s", "estimate of theta3 = b/M (eq. 9)"),
    "eta_hat": ("m^3/(s*V*sqrt(Pa))", "flow gain estimate eta"),
    "beta_hat": ("Pa", "bulk modulus estimate beta"),
    "b_hat": ("N*s/m", "viscous friction estimate b"),
    "block_hat": ("1", "the ARC's block resistance scale"),
    "fc_hat": ("N", "the ARC's Coulomb friction estimate"),
    "d_hat": ("m^3/s", "the ARC's lumped flow disturbance"),
    "lag_hat": ("s", "the ARC's valve lag estimate"),
    "y_true": ("m", "true position (simulated plant)"),
    "v_true": ("m/s", "true velocity (simulated plant)"),
    "a_true": ("m/s^2", "true acceleration (simulated plant)"),
    "tick_late_s": ("s", "how late the tick started"),
    "compute_s": ("s", "feedback in to command queued"),
    "fb_age_s": ("s", "age of the feedback the tick used"),
    "state": ("1", "supervisor state (dbc.enums.ControllerState)"),
    "fault": ("1", "supervisor fault code (dbc.enums.FaultCode)"),
}


#: One CAN data frame of an ASAM MDF bus-logging group (the layout python-can's MF4Writer
#: writes and asammdf's ``extract_bus_logging`` reads).
CAN_FRAME_DTYPE = np.dtype([
    ("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"),
    ("CAN_DataFrame.IDE", "<u1"), ("CAN_DataFrame.DLC", "<u1"),
    ("CAN_DataFrame.DataLength", "<u1"), ("CAN_DataFrame.DataBytes", "(64,)u1"),
    ("CAN_DataFrame.Dir", "<u1"), ("CAN_DataFrame.EDL", "<u1"), ("CAN_DataFrame.BRS", "<u1"),
    ("CAN_DataFrame.ESI", "<u1"),
])


class Mf4Error(BenchError):
    """asammdf is missing, or a log.mf4 that cannot be read (the message says why)."""


def _asammdf() -> Any:
    try:
        import asammdf
    except ImportError:
        raise Mf4Error(f"MF4 logs need asammdf: {EXTRA}") from None
    return asammdf


def require_for(fmt: str) -> None:
    """Before a run whose log format is ``fmt``: Mf4Error now if it needs asammdf and there
    is none (not after the run)."""
    if fmt != "csv":
        _asammdf()


def channel_info(name: str, controller: str | None = None) -> tuple[str, str]:
    """(unit, comment) of a log column; an unknown column has neither."""
    unit, comment = CHANNELS.get(name, ("", ""))
    if name == "sigma" and controller == "arc":
        unit = "m/s"
    return unit, comment


def header_comment(meta: Mapping[str, Any]) -> str:
    """The HDcomment XML: a line of text, each scalar of the meta's ``extra`` and ``truth`` as
    a common property, and the whole meta as JSON under ``meta.json``."""
    root = ElementTree.Element("HDcomment")
    extra = dict(meta.get("extra") or {})
    ElementTree.SubElement(root, "TX").text = (
        f"rac-bench run: {extra.get('controller', '?')} on {extra.get('plant', '?')}")
    props = ElementTree.SubElement(root, "common_properties")
    flat = {**{f"truth.{k}": v for k, v in (meta.get("truth") or {}).items()}, **extra}
    for key, value in flat.items():
        if value is None or isinstance(value, str | int | float | bool):
            ElementTree.SubElement(props, "e", name=str(key)).text = str(value)
    ElementTree.SubElement(props, "e", name="meta.json").text = json.dumps(
        meta, allow_nan=True, default=str)
    return ElementTree.tostring(root, encoding="unicode")


def write_mf4(path: StrPath, columns: Sequence[str], data: np.ndarray,
              meta: Mapping[str, Any] | None = None, trace: StrPath | None = None,
              dbc: StrPath | None = None, start: float | None = None) -> Path:
    """Write ``log.mf4``: the columns on the ``t`` master, the meta as header, the CAN trace
    (any python-can log file) as a bus-logging group with ``dbc`` attached."""
    _asammdf()
    from asammdf import MDF, Signal

    meta = dict(meta or {})
    cols = list(columns)
    data = np.asarray(data, dtype=float).reshape(-1, len(cols))
    if "t" not in cols:
        raise ValueError("a log for MF4 needs its 't' column (the master)")
    t = np.ascontiguousarray(data[:, cols.index("t")])
    controller = (meta.get("extra") or {}).get("controller")
    mdf = MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(start if start is not None else 0.0, UTC)
    mdf.header.comment = header_comment(meta)
    signals = []
    for i, name in enumerate(cols):
        if name == "t":
            continue
        unit, comment = channel_info(name, controller)
        signals.append(Signal(np.ascontiguousarray(data[:, i]), t, name=name, unit=unit,
                              comment=comment))
    mdf.append(signals, acq_name=GROUP, comment="the per-tick log (bench.logfile)")
    if trace is not None:
        _append_trace(mdf, Path(trace), dbc)
    out = Path(path)
    mdf.save(out, overwrite=True, compression=2)
    mdf.close()
    return out


def _append_trace(mdf: Any, trace: Path, dbc: StrPath | None) -> None:
    """The trace's data frames as one ``CAN_DataFrame`` bus-logging group (ASAM bus logging,
    the layout of python-can's MF4Writer), timestamps from the trace's first frame."""
    import can
    from asammdf import Signal
    from asammdf.blocks.source_utils import Source
    frames = [m for m in can.LogReader(str(trace))
              if not (m.is_error_frame or m.is_remote_frame)]
    rows = np.zeros(len(frames), dtype=CAN_FRAME_DTYPE)
    stamps = np.zeros(len(frames))
    t0 = frames[0].timestamp if frames else 0.0
    for i, m in enumerate(frames):
        row = rows[i]
        row["CAN_DataFrame.BusChannel"] = 1
        row["CAN_DataFrame.ID"] = m.arbitration_id | (0x80000000 if m.is_extended_id else 0)
        row["CAN_DataFrame.IDE"] = int(m.is_extended_id)
        row["CAN_DataFrame.DLC"] = m.dlc
        row["CAN_DataFrame.DataLength"] = len(m.data)
        row["CAN_DataFrame.DataBytes"][: len(m.data)] = list(m.data)
        row["CAN_DataFrame.Dir"] = 0 if m.is_rx else 1
        stamps[i] = m.timestamp - t0
    attachment = None
    if dbc is not None:
        data = Path(dbc).read_bytes()
        import hashlib

        attachment = (data, Path(dbc).name, hashlib.md5(data).digest())
    source = Source(name="CAN", path="CAN", comment="raw CAN trace of the run",
                    source_type=Source.SOURCE_BUS, bus_type=Source.BUS_TYPE_CAN)
    mdf.append(Signal(rows, stamps, name="CAN_DataFrame", source=source,
                      attachment=attachment), acq_name="CAN", acq_source=source,
               comment=f"raw CAN trace ({trace.name})")


def read_mf4(path: StrPath) -> tuple[Log, dict[str, Any]]:
    """The per-tick log of a ``log.mf4`` as a ``Log`` (columns in file order, ``t`` first)
    and its meta (``{}`` when the header has none)."""
    _asammdf()
    from asammdf import MDF

    path = Path(path)
    try:
        mdf = MDF(str(path))
    except Exception as exc:  # asammdf raises many kinds on a bad file
        raise Mf4Error(f"{path}: not a readable MF4 file: {exc}") from None
    try:
        index = next((i for i, g in enumerate(mdf.groups)
                      if g.channel_group.acq_name == GROUP), None)
        if index is None:
            raise Mf4Error(f"{path}: no '{GROUP}' channel group (not a rac log)")
        master = mdf.masters_db.get(index)
        names = [ch.name for i, ch in enumerate(mdf.groups[index].channels) if i != master]
        sigs = mdf.select([(n, index, None) for n in names])
        t = sigs[0].timestamps if sigs else np.empty(0)
        columns = ["t", *(s.name for s in sigs)]
        data = np.column_stack([t, *(s.samples.astype(float) for s in sigs)]) if sigs \
            else np.empty((0, 1))
        meta = meta_from_header(mdf.header.comment)
    finally:
        mdf.close()
    return Log(columns, data), meta


def meta_from_header(comment: str) -> dict[str, Any]:
    """The meta written by ``header_comment`` ({} when there is none)."""
    try:
        root = ElementTree.fromstring(comment)
    except ElementTree.ParseError:
        return {}
    for e in root.iter("e"):
        if e.get("name") == "meta.json" and e.text:
            return json.loads(e.text)
    return {}


def units(path: StrPath) -> dict[str, str]:
    """channel -> unit of the log group of a ``log.mf4``, as asammdf reads them."""
    _asammdf()
    from asammdf import MDF

    with MDF(str(path)) as mdf:
        index = next(i for i, g in enumerate(mdf.groups) if g.channel_group.acq_name == GROUP)
        return {ch.name: mdf.get_channel_unit(ch.name, index) for ch in mdf.groups[index].channels}


def decode_trace(path: StrPath, dbc: StrPath) -> Iterable[str]:
    """The signal names asammdf decodes from the file's bus-logging group with ``dbc``."""
    _asammdf()
    from asammdf import MDF

    with MDF(str(path)) as mdf:
        decoded = mdf.extract_bus_logging({"CAN": [(str(dbc), 0)]})
        names = sorted(decoded.channels_db)
        decoded.close()
    return names


def apply_log_format(run_dir: StrPath, fmt: str, trace: StrPath | None = None) -> Path | None:
    """After a run wrote ``log.csv`` and ``meta.json``: ``log.mf4`` beside it ("both") or in
    its place ("mf4"), with the trace, if any, as the bus-logging group and our DBC attached;
    the mf4's path (None for "csv")."""
    if fmt not in LOG_FORMATS:
        raise ValueError(f"log format must be one of {LOG_FORMATS}, not {fmt!r}")
    if fmt == "csv":
        return None
    from bench.logfile import read_csv
    from bench.report import read_meta
    from dbc.codec import DEFAULT_DBC

    d = Path(run_dir)
    log = read_csv(d / "log.csv")
    meta = read_meta(d)
    rec = d / "run.json"
    start = None
    if rec.is_file():
        with open(rec, encoding="utf-8") as f:
            start = json.load(f).get("started_unix")
    out = write_mf4(d / "log.mf4", log.columns, log.data, meta,
                    trace=trace if trace is not None and Path(trace).is_file() else None,
                    dbc=DEFAULT_DBC, start=start)
    if fmt == "mf4":
        (d / "log.csv").unlink()
    return out


def convert_trace(trace: StrPath, out: StrPath, dbc: StrPath | None = None,
                  raw: bool = False) -> tuple[Path, int]:
    """A python-can trace (.blf, .asc, .log, ...) as an MF4: its frames decoded with the DBC
    into physical signals (``CAN1.POS_FB.position`` ... with the DBC's units), or with
    ``raw`` the bus-logging group itself (the DBC attached). Returns (path, channels)."""
    _asammdf()
    from asammdf import MDF

    from dbc.codec import DEFAULT_DBC

    dbc = Path(dbc or DEFAULT_DBC)
    trace = Path(trace)
    if not trace.is_file():
        raise Mf4Error(f"{trace}: no such trace file")
    mdf = MDF(version="4.10")
    mdf.header.comment = header_comment({"extra": {"trace": str(trace), "dbc": dbc.name}})
    try:
        _append_trace(mdf, trace, dbc)
    except (ValueError, OSError, EOFError) as exc:
        raise Mf4Error(f"{trace}: not a CAN trace python-can reads: {exc}") from None
    result = mdf if raw else mdf.extract_bus_logging({"CAN": [(str(dbc), 0)]})
    channels = sum(len(g.channels) for g in result.groups)
    path = Path(out)
    result.save(path, overwrite=True, compression=2)
    if result is not mdf:
        result.close()
    mdf.close()
    return path, channels
