"""The bench panel: a live view and the operator's controls in the browser (docs/panel.md).

Needs the ``panel`` extra (aiohttp): :func:`require` says so in one line. Nothing here is
imported by the 1 kHz path; ``rac demo --panel`` runs the web server in a process of its own.
"""

from __future__ import annotations

from bench.errors import BenchError

EXTRA = "pip install -e '.[panel]'"
HOST = "127.0.0.1"  # the panel serves on loopback only


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the kernel's choice)."""
    import socket

    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def require() -> None:
    """BenchError naming the extra when the panel's web server cannot be imported."""
    import importlib.util

    if importlib.util.find_spec("aiohttp") is None:  # found, not imported: the demo's process
        raise BenchError(f"the panel needs aiohttp (not installed): {EXTRA}")
