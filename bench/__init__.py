"""The bench: the 1 kHz loop, its supervisor, logs, reports and the command line."""

from rac_native import activate

__path__ = activate(__name__, __path__)
