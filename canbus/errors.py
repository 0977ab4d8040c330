"""The project's exception hierarchy: one base, so the CLI can tell our errors from bugs.

Here, below ``bench`` and ``sim_bus``, so the bus factory can raise them; ``bench.errors``
is where the bench imports them from.
"""


class BenchError(Exception):
    """Base of every error the bench raises on purpose."""


class ConfigError(BenchError):
    """A configuration file or value is wrong; the message names the key."""


class BusError(BenchError):
    """The CAN interface cannot be opened or has failed."""
