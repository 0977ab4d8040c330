"""Worst-case bus load from the DBC, and the tables in docs/can.md kept in sync with it."""

from __future__ import annotations

from pathlib import Path

import pytest

from dbc.busload import bus_load, frame_bits, markdown_tables
from dbc.codec import Codec

DOC = Path(__file__).resolve().parents[2] / "docs" / "can.md"


@pytest.mark.parametrize(
    ("dlc", "extended", "bits"),
    [(0, False, 55), (1, False, 65), (4, False, 95), (8, False, 135), (8, True, 160)],
)
def test_frame_bits_worst_case(dlc: int, extended: bool, bits: int) -> None:
    assert frame_bits(dlc, extended) == bits


def test_bus_load_stays_under_half_of_1_mbit() -> None:
    load = bus_load(Codec.load().database)
    assert load.bitrate == 1_000_000
    assert load.total < 0.5
    assert load.total == pytest.approx(sum(r.bits / r.period for r in load.rows) / 1e6)
    assert {r.name for r in load.rows} == set(Codec.load().frames)


def test_bus_load_scales_with_bitrate() -> None:
    db = Codec.load().database
    assert bus_load(db, 500_000).total == pytest.approx(2 * bus_load(db).total)


def test_docs_embed_the_generated_tables() -> None:
    assert markdown_tables(Codec.load()) in DOC.read_text(), (
        "docs/can.md is out of date: paste the output of `python -m dbc.busload`"
    )
