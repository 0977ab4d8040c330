"""Run directories: where a run writes, what it records to be repeated, space and retention.

``--log``/``--out`` name either a new directory (one that does not exist yet), an existing run
directory (refused unless ``--overwrite``), or a parent (an existing directory that is not a
run, or any path ending in ``/``) in which each run gets its own ``YYYYmmddTHHMMSSZ-NNNN/``
directory (UTC start, sequence number) and ``latest`` links to the newest. Every run directory
holds ``run.json``: what is needed to repeat the run, ``"complete": false`` until the run has
written everything (a killed run stays incomplete; ``rac report DIR`` recovers it).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import importlib.metadata
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rac_native
from bench.errors import BenchError

RUN_FILE = "run.json"
LATEST = "latest"
#: Files that make a directory a run's: one of them there, and it is not a parent.
RUN_FILES = (RUN_FILE, "meta.json", "log.csv", "log.mf4", "log.bin", "summary.json", "compare.md")
RUN_NAME = re.compile(r"^\d{8}T\d{6}Z-\d{4,}$")
FORMAT = 1
#: The log's bytes per tick and column: log.bin 8 (float64), log.csv at most 18 ('%.10g' is
#: at most 17 characters, '-1.234567891e-100', plus the comma).
BIN_BYTES_PER_VALUE = 8
CSV_BYTES_PER_VALUE = 18
SPACE_MARGIN = 1.25  # on top of the log's worst case
#: summary.json, meta.json, run.json and the ten figures, with room: measured 0.48 MB after a
#: 1 s `rac demo` and 0.69 MB after a 10 s `rac simulate` (docs/safety.md, "Run records").
REPORT_BYTES = 4 << 20


class RecordError(BenchError):
    """A run directory that cannot be used (exists, is a file, cannot be created)."""

    exit_code = 2


class NoSpaceError(BenchError):
    """Not enough free space for the run's record: nothing ran."""

    exit_code = 7


class RecordWriteError(BenchError):
    """Writing a run's record failed (disk full, I/O error): what was written is kept."""

    exit_code = 6


def is_run_dir(path: Path) -> bool:
    return path.is_dir() and any((path / f).exists() for f in RUN_FILES)


@dataclass(frozen=True, slots=True)
class Target:
    """Where a run goes, checked but not created yet: ``arg`` itself (a new directory, or the
    run it ``replaces`` with --overwrite), or a new run directory in it (``parent``)."""

    arg: Path
    parent: bool = False
    replaces: bool = False

    def exists_above(self) -> Path:
        """The nearest existing directory at or above ``arg`` (for the free-space check)."""
        q = self.arg
        while not q.exists():
            q = q.parent
        return q

    def create(self) -> Path:
        """Make the run directory (a live run writes in place); the old run, on --overwrite,
        goes entirely first."""
        if self.parent:
            _mkdir(self.arg, parents=True)
            return new_run_dir(self.arg)
        if self.replaces:
            aside = _aside(self.arg, "old")
            try:
                os.rename(self.arg, aside)
            except OSError as exc:
                raise RecordError(f"{self.arg}: cannot be replaced: {exc.strerror or exc}"
                                  ) from exc
            shutil.rmtree(aside, ignore_errors=True)
        _mkdir(self.arg, parents=True)
        return self.arg


def choose(arg: str | Path, overwrite: bool = False) -> Target:
    """The run directory ``--log``/``--out`` names, refused (RecordError) before anything runs:
    a file, a run without --overwrite, a place that cannot be created. Creates nothing."""
    p = Path(arg)
    if p.is_symlink():  # `latest`: the run it points at
        p = p.resolve()
    if p.exists() and not p.is_dir():
        raise RecordError(f"{p}: exists and is not a directory")
    if is_run_dir(p):
        if not overwrite:
            raise RecordError(f"{p} holds a run already: name a new directory or a parent "
                              "directory, or pass --overwrite to replace it")
        p = p.resolve()  # `.` too: the run is renamed aside, by its own name
        _check_creatable(p)
        return Target(p, replaces=True)
    parent = p.is_dir() or str(arg).endswith(("/", os.sep))
    _check_creatable(p / "x" if p.is_dir() else p)
    return Target(p, parent=parent)


def _mkdir(p: Path, parents: bool = False) -> None:
    try:
        p.mkdir(parents=parents, exist_ok=True)
    except OSError as exc:
        raise RecordError(f"cannot create {p}: {exc.strerror or exc}") from exc


def _check_creatable(p: Path) -> None:
    """A directory can be made where ``p`` goes: tried in its nearest existing ancestor."""
    q = p.parent
    while not q.exists():
        q = q.parent
    if not q.is_dir():
        raise RecordError(f"cannot create {p}: {q} is not a directory")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".rac-probe-", dir=q))
    except OSError as exc:
        raise RecordError(f"cannot create {p}: {q}: {exc.strerror or exc}") from exc


def new_run_dir(parent: Path, now: float | None = None) -> Path:
    """Create ``parent/YYYYmmddTHHMMSSZ-NNNN`` (the next sequence number) and point ``latest``
    at it."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if now is None else now))
    seq = 1 + max((int(c.name.rsplit("-", 1)[1]) for c in _children(parent)), default=0)
    while True:
        child = parent / f"{stamp}-{seq:04d}"
        try:
            child.mkdir()
        except FileExistsError:
            seq += 1
            continue
        except OSError as exc:
            raise RecordError(f"cannot create {child}: {exc.strerror or exc}") from exc
        break
    link_latest(parent, child.name)
    return child


def link_latest(parent: Path, name: str) -> None:
    tmp = parent / f".{LATEST}.{os.getpid()}"
    with contextlib.suppress(OSError):  # a file system without symlinks: no link
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(name, target_is_directory=True)
        os.replace(tmp, parent / LATEST)


def _children(parent: Path) -> Iterator[Path]:
    """The run directories the parent form made in ``parent``, any order."""
    try:
        entries = list(parent.iterdir())
    except OSError:
        return
    for c in entries:
        if RUN_NAME.match(c.name) and c.is_dir() and not c.is_symlink():
            yield c


def _aside(path: Path, what: str) -> Path:
    return path.with_name(f".{path.name}.{what}-{os.getpid()}")


@contextlib.contextmanager
def staged(target: Target) -> Iterator[tuple[Path, Path]]:
    """Offline output, complete or not at all: (staging, final). Written into a hidden sibling
    directory, which replaces the final one in one rename at the end (the old run, on
    --overwrite, goes only then). On an error the staging directory is removed (and the parent
    form's reserved directory); a disk full is a RecordWriteError."""
    if target.parent:
        _mkdir(target.arg, parents=True)
    final = new_run_dir(target.arg) if target.parent else target.arg
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        stage = _aside(final, "partial")
        shutil.rmtree(stage, ignore_errors=True)
        stage.mkdir()
    except OSError as exc:
        raise RecordError(f"cannot create {final}: {exc.strerror or exc}") from exc
    try:
        yield stage, final
        if final.exists():  # --overwrite, or the parent form's reserved (empty) directory
            old = _aside(final, "old")
            os.rename(final, old)
            os.rename(stage, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(stage, final)
    except BaseException as exc:
        shutil.rmtree(stage, ignore_errors=True)
        if target.parent:
            with contextlib.suppress(OSError):
                final.rmdir()  # the reserved, still empty directory
        if isinstance(exc, OSError):
            if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EIO):
                raise RecordWriteError(f"writing {final} failed: {exc.strerror}; nothing was "
                                       "written there (an earlier result is unchanged)") from exc
            raise RecordError(f"writing {final} failed: {exc}") from exc
        raise


# -- space ---------------------------------------------------------------------------------


def bytes_needed(n_ticks: int, n_columns: int, report: bool = True) -> int:
    """What a run of ``n_ticks`` writes at most, with the margin: log.bin, log.csv, report."""
    per_tick = n_columns * (BIN_BYTES_PER_VALUE + CSV_BYTES_PER_VALUE)
    return int(n_ticks * per_tick * SPACE_MARGIN) + (REPORT_BYTES if report else 0)


def check_space(path: Path, n_ticks: int, n_columns: int, report: bool = True) -> int:
    """Refuse (NoSpaceError) when the file system of ``path`` cannot hold the run; else the
    bytes needed."""
    need = bytes_needed(n_ticks, n_columns, report)
    free = shutil.disk_usage(path).free
    if free < need:
        with_report = f", report {REPORT_BYTES >> 20} MiB" if report else ""
        raise NoSpaceError(
            f"{path}: {free / 2**20:.1f} MiB free, the run needs {need / 2**20:.1f} MiB "
            f"({n_ticks} ticks x {n_columns} columns, margin {SPACE_MARGIN:g}{with_report}): "
            "nothing ran")
    return need


# -- retention -----------------------------------------------------------------------------


def dir_bytes(path: Path) -> int:
    total = 0
    for root, _dirs, files in os.walk(path):
        for f in files:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(root, f)).st_size
    return total


def prune(parent: Path, keep_runs: int | None = None, keep_bytes: int | None = None,
          protect: Path | None = None) -> list[Path]:
    """Remove the oldest complete runs of ``parent`` until at most ``keep_runs`` complete runs
    remain and they take at most ``keep_bytes``; never an incomplete run, nor ``protect``.
    ``protect`` (the run just made) counts toward both. Returns what was removed, oldest
    first."""
    if keep_runs is None and keep_bytes is None:
        return []
    done = sorted((c for c in _children(parent) if c != protect and is_complete(c)),
                  key=lambda c: c.name)
    sizes = {c: dir_bytes(c) for c in done} if keep_bytes is not None else {}
    total = sum(sizes.values())
    if keep_bytes is not None and protect is not None and is_complete(protect):
        total += dir_bytes(protect)  # counted, never removed
    removed = []
    kept = len(done) + (protect is not None and is_complete(protect))
    for c in done:
        over_n = keep_runs is not None and kept - len(removed) > keep_runs
        over_b = keep_bytes is not None and total > keep_bytes
        if not (over_n or over_b):
            break
        shutil.rmtree(c, ignore_errors=True)
        total -= sizes.get(c, 0)
        removed.append(c)
    return removed


# -- the record ----------------------------------------------------------------------------


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """JSON written whole or not at all: a temporary file, fsync, rename."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(json.dumps(data, indent=2) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def read_record(run_dir: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((run_dir / RUN_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_complete(run_dir: Path) -> bool:
    rec = read_record(run_dir)
    return bool(rec and rec.get("complete"))


def config_table(cfg: Any) -> dict[str, Any]:
    """The whole effective config as the table ``config_from_table`` takes back."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if f.name == "source":
            continue
        if dataclasses.is_dataclass(value):
            out[f.name] = _lists(dataclasses.asdict(value))
        elif isinstance(value, dict):
            out[f.name] = {k: _lists(dataclasses.asdict(v)) for k, v in value.items()}
        elif f.name == "live":  # [live."NAME"]
            out[f.name] = {v.name: {"min": v.min, "max": v.max, "ramp_s": v.ramp_s}
                           for v in value}
        else:  # [[faults]]
            out[f.name] = [_fault_table(v) for v in value]
    return out


def _lists(value: Any) -> Any:
    """Tuples as lists, as TOML (and JSON) have them (e.g. ``[arc_bounds] eta``)."""
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_lists(v) for v in value]
    return value


def _fault_table(spec: Any) -> dict[str, Any]:
    return {"name": spec.name, "at": spec.at, "duration": spec.duration, **spec.params}


def git_revision() -> str | None:
    """HEAD of the checkout the package runs from (``+dirty`` with changes), None if none."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5)
        if head.returncode:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def package_version() -> str | None:
    try:
        return importlib.metadata.version("rac-bench")
    except importlib.metadata.PackageNotFoundError:
        return None


def utc(ts: float | None = None) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(time.time() if ts is None else ts))


def start_record(run_dir: Path, kind: str, cfg: Any, command: list[str] | None = None,
                 **fields: Any) -> dict[str, Any]:
    """run.json at the start, ``complete: false``: command line (default ``sys.argv``),
    version, build, git revision, host, the effective config and ``fields`` (plant,
    controller, seed, interface, ...)."""
    rec: dict[str, Any] = {
        "format": FORMAT, "kind": kind, "complete": False, "started_utc": utc(),
        "started_unix": time.time(),
        "command": command or [Path(sys.argv[0]).name, *sys.argv[1:]],
        "cwd": os.getcwd(), "version": package_version(), "build": rac_native.describe(),
        "native": rac_native.state().active, "git": git_revision(),
        "host": socket.gethostname(), "python": sys.version.split()[0],
        **fields, "config_source": cfg.source, "config": config_table(cfg),
    }
    try:
        write_json(run_dir / RUN_FILE, rec)
    except OSError as exc:
        raise RecordWriteError(f"{run_dir / RUN_FILE}: not written: {exc.strerror or exc}; "
                               "nothing ran") from exc
    return rec


def finish_record(run_dir: Path, rec: dict[str, Any], **fields: Any) -> bool:
    """run.json again, ``complete: true`` with the outcome; False if it could not be written
    (the record then stays marked incomplete)."""
    rec.update(fields, complete=True, ended_utc=utc(),
               wall_time_s=time.time() - rec["started_unix"])
    try:
        write_json(run_dir / RUN_FILE, rec)
    except OSError:
        return False
    return True


def memory_available() -> int | None:
    """MemAvailable of /proc/meminfo [bytes], None where there is none."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_ticks(duration_s: float, dt: float, n_columns: int) -> int:
    """The run's tick count; a BenchError when it is under 2 (nothing to report) or its
    preallocated log would not fit in the memory available."""
    n = round(duration_s / dt)
    if n < 2:
        raise RecordError(f"--duration {duration_s:g} s is {n} ticks of {dt * 1e3:g} ms: a run "
                          "needs at least 2")
    need, avail = n * n_columns * 8, memory_available()
    if avail is not None and need > avail // 2:
        raise RecordError(f"--duration {duration_s:g} s: its log ({need / 2**30:.1f} GiB, held "
                          f"in memory) is more than half the {avail / 2**30:.1f} GiB available")
    return n


class LiveRun:
    """A live run's directory (`rac run`, `rac demo`): chosen, the parent's retention applied
    and the free space checked before the bus opens; created with run.json (incomplete) at the
    start, finished with the outcome, then the retention again (the new run counts)."""

    def __init__(self, arg: str | Path, *, overwrite: bool, n_ticks: int, n_columns: int,
                 report: bool, keep_runs: int | None = None,
                 keep_gib: float | None = None) -> None:
        self.target = choose(arg, overwrite)
        self.keep_runs = keep_runs
        self.keep_bytes = None if keep_gib is None else int(keep_gib * 2**30)
        self.path: Path | None = None
        self.record: dict[str, Any] = {}
        self.prune()  # the retention first: its room counts in the free-space check
        self.need = check_space(self.target.exists_above(), n_ticks, n_columns, report)

    def start(self, kind: str, cfg: Any, command: list[str] | None = None,
              **fields: Any) -> Path:
        self.path = self.target.create()
        self.record = start_record(self.path, kind, cfg, command, **fields)
        return self.path

    def finish(self, **fields: Any) -> bool:
        assert self.path is not None
        ok = finish_record(self.path, self.record, **fields)
        self.prune()
        return ok

    def prune(self) -> list[Path]:
        if not self.target.parent:
            return []
        return prune(self.target.arg, self.keep_runs, self.keep_bytes, protect=self.path)


# -- listing -------------------------------------------------------------------------------


def read_json_object(path: Path) -> dict[str, Any]:
    """A JSON file holding an object, as a dict; {} if it is absent, unreadable or not one."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def describe_run(run_dir: Path) -> dict[str, Any]:
    """One run for `rac runs`: start, duration, controller, plant or bench, final state and
    fault, second-half RMS, overruns, complete or not (from run.json, meta.json and
    summary.json, whichever are there; log.bin's size for a killed run's ticks)."""
    rec = read_record(run_dir) or {}
    meta = read_json_object(run_dir / "meta.json").get("extra") or {}
    summ = read_json_object(run_dir / "summary.json")
    ticks = rec.get("ticks", meta.get("ticks"))
    cols = _json_list(run_dir / "log.columns.json")
    if ticks is None and cols and (run_dir / "log.bin").is_file():
        ticks = (run_dir / "log.bin").stat().st_size // (8 * len(cols))
    dt = 1.0 / float(((rec.get("config") or {}).get("loop") or {}).get("rate_hz", 1000.0))
    plant = rec.get("plant") or meta.get("plant")
    where = plant or ("bench " + " ".join(str(x) for x in (rec.get("interface"),
                                                            rec.get("channel")) if x))
    return {
        "path": str(run_dir), "name": run_dir.name, "kind": rec.get("kind"),
        "complete": bool(rec.get("complete")), "started_utc": rec.get("started_utc"),
        "duration_s": summ.get("duration_s", None if ticks is None else ticks * dt),
        "ticks": ticks, "controller": rec.get("controller") or meta.get("controller"),
        "plant": where if rec or meta else None,
        "final_state": rec.get("final_state") or meta.get("final_state"),
        "fault": rec.get("fault") or meta.get("fault"), "error": rec.get("error"),
        "exit_code": rec.get("exit_code"),
        "rms_second_half_um": summ.get("rms_error_second_half_um"),
        "overruns": rec.get("overruns", meta.get("overruns")),
        "recovered_rows": rec.get("recovered_rows"),
    }


def _json_list(path: Path) -> list[Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    return data if isinstance(data, list) else []


def list_runs(path: Path) -> list[dict[str, Any]]:
    """The runs in ``path`` (a parent: its run directories and any other directory holding a
    run; or one run directory), newest first."""
    path = Path(path)
    if is_run_dir(path):
        dirs = [path]
    else:
        try:
            entries = sorted(path.iterdir())
        except OSError as exc:
            raise RecordError(f"{path}: {exc.strerror or exc}") from exc
        dirs = [c for c in entries if not c.is_symlink() and not c.name.startswith(".")
                and is_run_dir(c)]
    runs = [describe_run(d) for d in dirs]
    runs.sort(key=lambda r: (r["started_utc"] or "", r["name"]), reverse=True)
    return runs
