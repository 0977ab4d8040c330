"""The optional native build: the 1 kHz path's pure-Python modules compiled with mypyc.

Same source, same numbers (``tests/native/test_native.py`` holds a closed-loop run
bit-identical across the two builds), several times less interpreter time per call.
``make native`` builds it into ``build/native/`` with a manifest of the sources' hashes.
Each package's ``__init__`` calls :func:`activate`, which puts the compiled modules ahead of
the sources on the package's ``__path__`` only when every one of them was built from the
sources as they are now, for this interpreter: an edited module is never silently replaced
by a stale build (pure Python then runs, with a warning saying why).

``RAC_NATIVE=0``: pure Python. ``RAC_NATIVE=1``: the native build or ImportError (CI, the
benchmarks' native runs). Unset: native when it is there and fresh.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

#: the modules compiled: the 1 kHz path's plain-float math and physics (docs/benchmarks.md)
MODULES = (
    "rac_core.model",
    "rac_core.predictor",
    "rac_core.rac",
    "rac_core.estimator",
    "rac_core.baselines",
    "rac_core.arc",
    "bench.control_step",
    "bench.feedback",
    "bench.tick_record",
    "bench.supervisor",
    "sim_bus.integrator",
    "sim_bus.control_model",
    "sim_bus.full_model",
    "sim_bus.sensors",
    "dbc.enums",
    "dbc.frames",
    "dbc.receiver",
    "dbc.codec",
    "dbc.e2e",
    "dbc.secoc",
)
ROOT = Path(__file__).resolve().parents[1]
BUILD_DIR = ROOT / "build" / "native"
MANIFEST = "manifest.json"
GROUP = "rac_compiled"  # mypyc's shared library: rac_compiled__mypyc
ENV = "RAC_NATIVE"


@dataclass(frozen=True)
class NativeState:
    """Whether the native build is in use, and why (or why not)."""

    active: bool
    reason: str
    build_dir: Path
    warn: bool = False  # a build is there but cannot be used: say so (stale, other Python)


def source_path(module: str, root: Path = ROOT) -> Path:
    return root.joinpath(*module.split(".")).with_suffix(".py")


def source_hashes(modules: tuple[str, ...] = MODULES, root: Path = ROOT) -> dict[str, str]:
    """sha256 of each module's source file."""
    import hashlib

    return {m: hashlib.sha256(source_path(m, root).read_bytes()).hexdigest() for m in modules}


def check(build_dir: Path = BUILD_DIR, root: Path = ROOT,
          modules: tuple[str, ...] = MODULES, env: str | None = None) -> NativeState:
    """Decide, without importing anything, whether the build in ``build_dir`` may be used."""
    mode = os.environ.get(ENV, "") if env is None else env
    if mode == "0":
        return NativeState(False, f"pure Python ({ENV}=0)", build_dir)
    path = build_dir / MANIFEST
    if not path.is_file():
        return NativeState(False, "pure Python (no native build: `make native`)", build_dir)
    import json  # only where a build exists: no build, no cost beyond one stat

    try:
        manifest = json.loads(path.read_text())
        built = manifest["modules"]
        tag = manifest["cache_tag"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return NativeState(False, f"pure Python (unreadable {path}: {exc})", build_dir, True)
    if tag != sys.implementation.cache_tag:
        return NativeState(False, f"pure Python (native build is for {tag}, this is "
                           f"{sys.implementation.cache_tag}: `make native`)", build_dir, True)
    if sorted(built) != sorted(modules):
        return NativeState(False, "pure Python (native build of another module list: "
                           "`make native`)", build_dir, True)
    try:
        now = source_hashes(modules, root)
    except OSError as exc:  # a compiled module's source is gone
        return NativeState(False, f"pure Python (native build of missing sources: {exc})",
                           build_dir, True)
    stale = [m for m in modules if built[m] != now[m]]
    if stale:
        names = ", ".join(str(source_path(m, root).relative_to(root)) for m in stale)
        return NativeState(False, f"pure Python (native build is stale: {names} changed since "
                           "`make native`)", build_dir, True)
    return NativeState(True, f"native (mypyc, {len(modules)} modules)", build_dir)


_state: NativeState | None = None


def state() -> NativeState:
    """This process's decision, made once (at the first package import)."""
    global _state
    if _state is None:
        s = check()
        if s.active:
            try:
                _load_group(s.build_dir)
            except ImportError as exc:  # a broken build: the sources still run
                s = NativeState(False, f"pure Python (native build does not load: {exc})",
                                s.build_dir, True)
        if not s.active:
            if os.environ.get(ENV) == "1":
                raise ImportError(f"{ENV}=1 but {s.reason}")
            if s.warn:
                import warnings

                warnings.warn(s.reason, RuntimeWarning, stacklevel=3)
        _state = s
    return _state


def _load_group(build_dir: Path) -> None:
    """Import mypyc's shared library (a top-level module the compiled modules import) from
    ``build_dir`` without putting it on sys.path: its package folders there hold no
    ``__init__``, and on sys.path they would shadow the real packages as namespaces."""
    import importlib.util

    name = f"{GROUP}__mypyc"
    if name in sys.modules:
        return
    found = sorted(build_dir.glob(f"{name}.*"))
    if not found:
        raise ImportError(f"native build in {build_dir} has no {name}: `make native`")
    spec = importlib.util.spec_from_file_location(name, found[0])
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)


def activate(package: str, path: list[str]) -> list[str]:
    """A package's ``__path__``: the compiled modules' directory first when native is on."""
    s = state()
    compiled = s.build_dir.joinpath(*package.split("."))
    if not s.active or not compiled.is_dir():
        return path
    return [str(compiled), *path]


def describe() -> str:
    """One line: which build runs (for banners, benchmark headers and run metadata)."""
    return state().reason
