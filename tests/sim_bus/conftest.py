"""Shared fixtures of the sim_bus tests."""

from collections.abc import Iterator

import pytest

from tests.support.vbus import close_all


@pytest.fixture(autouse=True)
def _shutdown_buses() -> Iterator[None]:
    yield
    close_all()
