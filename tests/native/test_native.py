"""The native build (rac_native): when it is used, and that it gives the same numbers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import rac_native
from rac_native import MANIFEST, check, source_hashes

MODULES = ("pkg.fast", "pkg.other")


def _tree(tmp_path: Path, tag: str | None = None, modules: tuple[str, ...] = MODULES) -> Path:
    """A source tree with two modules and a build of them whose manifest matches."""
    (tmp_path / "pkg").mkdir()
    for m in MODULES:
        (tmp_path / (m.replace(".", "/") + ".py")).write_text(f"NAME = {m!r}\n")
    build = tmp_path / "build"
    build.mkdir()
    (build / MANIFEST).write_text(json.dumps({
        "cache_tag": tag or sys.implementation.cache_tag,
        "modules": source_hashes(modules, tmp_path),
    }))
    return build


def test_a_build_of_the_sources_as_they_are_is_used(tmp_path) -> None:
    s = check(_tree(tmp_path), tmp_path, MODULES, env="")
    assert s.active and s.reason == "native (mypyc, 2 modules)"


def test_an_edited_source_makes_the_build_stale_and_names_the_file(tmp_path) -> None:
    build = _tree(tmp_path)
    (tmp_path / "pkg" / "other.py").write_text("NAME = 'edited'\n")
    s = check(build, tmp_path, MODULES, env="")
    assert not s.active and s.warn and "stale" in s.reason and "pkg/other.py" in s.reason
    assert "pkg/fast.py" not in s.reason


@pytest.mark.parametrize(("make", "env", "says", "warn"), [
    (lambda p: _tree(p), "0", "RAC_NATIVE=0", False),
    (lambda p: p / "nothing-built", "", "no native build", False),
    (lambda p: _tree(p, tag="cpython-299"), "", "is for cpython-299", True),
    (lambda p: _tree(p, modules=MODULES[:1]), "", "another module list", True),
])
def test_pure_python_otherwise_and_why(tmp_path, make, env, says, warn) -> None:
    s = check(make(tmp_path), tmp_path, MODULES, env=env)
    assert not s.active and s.reason.startswith("pure Python") and says in s.reason
    assert s.warn is warn  # a build that is there but unusable is said aloud


def test_a_build_whose_source_is_gone_is_pure_python(tmp_path) -> None:
    build = _tree(tmp_path)
    (tmp_path / "pkg" / "fast.py").unlink()
    s = check(build, tmp_path, MODULES, env="")
    assert not s.active and s.warn and "missing sources" in s.reason


def test_a_build_that_does_not_load_is_pure_python(monkeypatch, tmp_path) -> None:
    fresh = check(_tree(tmp_path), tmp_path, MODULES, env="")

    def broken(build_dir: Path) -> None:
        raise ImportError("undefined symbol: CPyStatic_x")  # as a broken .so would

    monkeypatch.setattr(rac_native, "check", lambda: fresh)
    monkeypatch.setattr(rac_native, "_load_group", broken)
    monkeypatch.setattr(rac_native, "_state", None)
    monkeypatch.delenv("RAC_NATIVE", raising=False)
    with pytest.warns(RuntimeWarning, match="does not load"):
        assert not rac_native.state().active
    assert rac_native.activate("pkg", ["src/pkg"]) == ["src/pkg"]


def test_an_unreadable_manifest_is_pure_python(tmp_path) -> None:
    build = _tree(tmp_path)
    (build / MANIFEST).write_text("{not json")
    s = check(build, tmp_path, MODULES, env="")
    assert not s.active and "unreadable" in s.reason


def test_a_stale_build_warns_and_a_required_one_raises(monkeypatch, tmp_path) -> None:
    stale = check(_tree(tmp_path, tag="cpython-299"), tmp_path, MODULES, env="")
    monkeypatch.setattr(rac_native, "check", lambda: stale)
    monkeypatch.setattr(rac_native, "_state", None)
    monkeypatch.setenv("RAC_NATIVE", "1")
    with pytest.raises(ImportError, match="RAC_NATIVE=1 but pure Python"):
        rac_native.state()
    monkeypatch.setattr(rac_native, "_state", None)
    monkeypatch.delenv("RAC_NATIVE")
    with pytest.warns(RuntimeWarning, match="is for cpython-299"):
        assert not rac_native.state().active


def test_a_missing_build_is_silent(monkeypatch, tmp_path) -> None:
    missing = check(tmp_path / "nothing-built", tmp_path, MODULES, env="")
    monkeypatch.setattr(rac_native, "check", lambda: missing)
    monkeypatch.setattr(rac_native, "_state", None)
    monkeypatch.delenv("RAC_NATIVE", raising=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not rac_native.state().active


def test_the_modules_loaded_are_the_build_the_process_chose() -> None:
    import bench.control_step
    import dbc.codec
    import rac_core.arc
    import rac_core.predictor
    import sim_bus.integrator

    native = rac_native.state().active
    for module in (rac_core.predictor, rac_core.arc, sim_bus.integrator, bench.control_step,
                   dbc.codec):
        assert module.__file__ is not None
        assert module.__file__.endswith(".py") is not native, module.__file__
    assert rac_native.describe() == rac_native.state().reason


def _offline_log(build: str, out: Path, controller: str = "rac") -> bytes:
    env = {**os.environ, "RAC_NATIVE": build}
    subprocess.run([sys.executable, "-m", "bench.cli.main", "simulate", "--plant", "full",
                    "--state", "estimated", "--duration", "1.5", "--seed", "3", "--out",
                    str(out), "--no-plots", "--controller", controller], check=True, env=env,
                   capture_output=True, cwd=rac_native.ROOT, timeout=300)
    return (out / "log.csv").read_bytes()


needs_build = pytest.mark.skipif(not check(env="").active,
                                 reason="no fresh native build (`make native`)")


@needs_build
@pytest.mark.parametrize("controller", ["rac", "arc"])
def test_native_and_pure_python_runs_are_bit_identical(tmp_path, controller) -> None:
    """The full plant, the estimator and the RAC (ARC) over 1.5 s: every logged digit the same."""
    pure = _offline_log("0", tmp_path / "pure", controller)
    native = _offline_log("1", tmp_path / "native", controller)
    assert len(pure) > 100_000 and native == pure


_HINTS = """
import dataclasses
from bench.config import BenchConfig
from rac_native.hints import type_hints
seen, todo = set(), [BenchConfig]
while todo:
    cls = todo.pop()
    if cls not in seen:
        seen.add(cls)
        hints = type_hints(cls)
        print(cls.__module__, cls.__qualname__, sorted((k, repr(v)) for k, v in hints.items()))
        todo += [v for v in hints.values() if dataclasses.is_dataclass(v)]
"""


@needs_build
def test_config_dataclasses_read_the_same_type_hints_compiled_and_pure() -> None:
    """mypyc keeps ``tuple[float, float]`` as ``type``: rac_native.hints reads the source."""
    def hints(build: str) -> list[str]:
        out = subprocess.run([sys.executable, "-c", _HINTS], check=True, text=True,
                             env={**os.environ, "RAC_NATIVE": build}, capture_output=True,
                             cwd=rac_native.ROOT, timeout=120).stdout
        return sorted(out.splitlines())

    pure, native = hints("0"), hints("1")
    assert any(line.startswith("rac_core.arc ArcBounds") and "tuple[float, float]" in line
               for line in native)
    assert len(pure) > 20 and native == pure
