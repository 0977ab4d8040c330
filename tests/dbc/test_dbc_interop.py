"""The DBC through a second tool (issue 12, item 11): canmatrix reads it, writes it back as DBC
and as SYM, and every frame, signal, layout, scaling, range and value table survives.

canmatrix is the `interop` extra (`pip install -e '.[interop]'`); without it these skip. The
unique-name rule is checked without it.
"""

from __future__ import annotations

import collections
from decimal import Decimal

import cantools
import pytest

from dbc.codec import DEFAULT_DBC
from dbc.frames import CODEC_SIGNALS

DB = cantools.database.load_file(str(DEFAULT_DBC), database_format="dbc", strict=True)


def test_signal_names_are_unique_across_the_database_but_the_codec_fields() -> None:
    """A value table keyed by signal name (canmatrix's SYM export) must not mix two frames'
    signals: each payload name is one frame's; crc, counter and mac are the codec's fields, the
    same role and no value table in every frame."""
    names = collections.Counter(s.name for m in DB.messages for s in m.signals
                                if s.name not in CODEC_SIGNALS)
    assert [n for n, c in names.items() if c > 1] == []
    for m in DB.messages:
        for s in m.signals:
            if s.name in CODEC_SIGNALS:
                assert not s.choices, f"{m.name}.{s.name}"


def _canmatrix():
    return pytest.importorskip("canmatrix.formats", reason="the interop extra: "
                               "pip install -e '.[interop]'")


def _signals(db) -> dict[tuple[str, str], dict]:
    """(frame, signal) -> what must survive, from a canmatrix database."""
    out = {}
    for f in db.frames:
        for s in f.signals:
            out[(f.name, s.name)] = {
                "size": s.size, "little_endian": bool(s.is_little_endian),
                "signed": bool(s.is_signed), "factor": Decimal(str(s.factor)),
                "offset": Decimal(str(s.offset)), "min": Decimal(str(s.min)),
                "max": Decimal(str(s.max)),
                "values": {int(k): str(v) for k, v in s.values.items()},
            }
    return out


def _cantools_signals(db) -> dict[tuple[str, str], dict]:
    return {(m.name, s.name): {
        "start": s.start, "length": s.length, "byte_order": s.byte_order, "signed": s.is_signed,
        "scale": s.conversion.scale, "offset": s.conversion.offset, "minimum": s.minimum,
        "maximum": s.maximum,
        "choices": {int(k): str(v) for k, v in (s.choices or {}).items()}}
        for m in db.messages for s in m.signals}


def test_canmatrix_round_trips_the_dbc(tmp_path) -> None:
    formats = _canmatrix()
    db = formats.loadp_flat(str(DEFAULT_DBC))
    assert {f.name for f in db.frames} == {m.name for m in DB.messages}
    out = tmp_path / "again.dbc"
    formats.dumpp({"": db}, str(out))
    again = cantools.database.load_file(str(out), database_format="dbc", strict=True)
    assert {m.name: (m.frame_id, m.length, m.cycle_time) for m in again.messages} == {
        m.name: (m.frame_id, m.length, m.cycle_time) for m in DB.messages}
    assert _cantools_signals(again) == _cantools_signals(DB)


def test_canmatrix_sym_export_keeps_each_signals_own_value_table(tmp_path) -> None:
    """The probe: SYM export gave VALVE_CMD.mode SIM_STATUS's enum (both were called mode)."""
    formats = _canmatrix()
    db = formats.loadp_flat(str(DEFAULT_DBC))
    out = tmp_path / "bench.sym"
    formats.dumpp({"": db}, str(out))
    back = formats.loadp_flat(str(out))
    want, got = _signals(db), _signals(back)
    assert set(got) == set(want)
    for key, w in want.items():
        g = got[key]
        assert g["values"] == w["values"], key
        for field in ("size", "signed", "factor", "offset"):
            assert g[field] == w[field], (key, field)
