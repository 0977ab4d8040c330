"""The bench's errors: the project's hierarchy (``canbus.errors``), one base for the CLI."""

from canbus.errors import BenchError, BusError, ConfigError

__all__ = ["BenchError", "BusError", "ConfigError"]
