"""Fuzzing the config loader: whatever the file holds, a BenchConfig or a ConfigError."""

import tomllib

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.config import BenchConfig, config_from_table, default_toml, merge_tables
from bench.errors import ConfigError

DEFAULTS = tomllib.loads(default_toml())

scalars = st.one_of(
    st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
    st.text(max_size=8), st.none(),
)
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6)


def _paths(table, prefix=()):
    for key, value in table.items():
        yield (*prefix, key)
        if isinstance(value, dict):
            yield from _paths(value, (*prefix, key))


KNOWN_PATHS = list(_paths(DEFAULTS))


@st.composite
def overrides(draw):
    """Change known keys (often), add unknown ones (sometimes), with values of any type."""
    out: dict = {}
    for _ in range(draw(st.integers(1, 4))):
        if draw(st.booleans()):
            path = draw(st.sampled_from(KNOWN_PATHS))
        else:
            path = tuple(draw(st.lists(st.text(max_size=6), min_size=1, max_size=3)))
        node = out
        for key in path[:-1]:
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                break
        else:
            node[path[-1]] = draw(values)
    return out


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(over=overrides())
def test_no_exception_but_config_error_escapes(over) -> None:
    try:
        cfg = config_from_table(merge_tables(DEFAULTS, over), "<fuzz>")
    except ConfigError as exc:
        assert str(exc)  # a clear message, naming what is wrong
    else:
        assert isinstance(cfg, BenchConfig)
