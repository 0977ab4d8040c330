"""Run a command inside a private network namespace that holds only loopback.

Loopback is brought up with multicast on and 224.0.0.0/4 routed to it, so ``udp_multicast``
frames stay inside the namespace. Tried in order: ``unshare -rn`` (no root needed, nothing to
clean up), then ``ip netns add`` as root. Every child process of the command shares the
namespace. ``require_netns()`` skips the calling test with the reason when neither works.
"""

from __future__ import annotations

import functools
import itertools
import os
import shutil
import subprocess
from collections.abc import Mapping, Sequence

import pytest

SETUP = (
    "ip link set lo up",
    "ip link set lo multicast on",
    "ip route add 224.0.0.0/4 dev lo",
)
_names = itertools.count()


def _unshare_argv(argv: Sequence[str]) -> list[str]:
    script = " && ".join(SETUP) + ' && exec "$@"'
    return ["unshare", "-rn", "sh", "-c", script, "sh", *argv]


def _run(argv: Sequence[str], timeout: float, **kwargs: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        list(argv), capture_output=True, text=True, timeout=timeout, check=False, **kwargs
    )


def _run_ip_netns(
    argv: Sequence[str], timeout: float, **kwargs: object
) -> subprocess.CompletedProcess[str]:
    name = f"racbench{os.getpid()}n{next(_names)}"
    added = _run(["ip", "netns", "add", name], 10)
    if added.returncode != 0:
        return added
    try:
        for step in SETUP:
            done = _run(["ip", "-n", name, *step.split()[1:]], 10)
            if done.returncode != 0:
                return done
        return _run(["ip", "netns", "exec", name, *argv], timeout, **kwargs)
    finally:
        _run(["ip", "netns", "del", name], 10)


@functools.cache
def _method() -> tuple[str | None, str]:
    """("unshare" | "ip-netns" | None, why the others failed)."""
    reasons = []
    if shutil.which("ip") is None:
        return None, "iproute2's `ip` is not installed"
    if shutil.which("unshare") is not None:
        probe = _run(_unshare_argv(["true"]), 10)
        if probe.returncode == 0:
            return "unshare", ""
        reasons.append(f"`unshare -rn` failed: {probe.stderr.strip() or probe.returncode}")
    else:
        reasons.append("`unshare` is not installed")
    if os.geteuid() == 0:
        probe = _run_ip_netns(["true"], 10)
        if probe.returncode == 0:
            return "ip-netns", ""
        reasons.append(f"`ip netns add` failed: {probe.stderr.strip() or probe.returncode}")
    else:
        reasons.append("not root, so no `ip netns add`")
    return None, "no private network namespace: " + "; ".join(reasons)


def netns_unavailable() -> str | None:
    """None if a private network namespace can be made here, else the reason."""
    method, reason = _method()
    return None if method else reason


def require_netns() -> None:
    """Skip the calling test, with the reason, when no namespace can be made."""
    reason = netns_unavailable()
    if reason:
        pytest.skip(reason)


def run_in_netns(
    argv: Sequence[str],
    *,
    timeout: float = 30.0,
    env: Mapping[str, str] | None = None,
    cwd: str | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run ``argv`` in a fresh private namespace; stdout/stderr captured as text."""
    require_netns()
    method, _ = _method()
    kwargs: dict[str, object] = {"env": dict(env) if env is not None else None, "cwd": cwd}
    if method == "unshare":
        return _run(_unshare_argv(argv), timeout, **kwargs)
    return _run_ip_netns(argv, timeout, **kwargs)
