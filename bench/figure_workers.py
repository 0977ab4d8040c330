"""The paper's figures drawn beside the run: forked workers that import matplotlib while the
simulation goes on, then draw Figs. 1-10 in parallel once the log is there.

`rac simulate` starts them (one: ``FIGURE_WORKERS``) before it simulates (the import and the
first figure's set-up, about 0.6 s of CPU each, then happen on the other core) and hands them
the log at the end, writing the CSV meanwhile; each draws every ``n``-th figure, half of them
in a child it forks then (``_draw``: warm matplotlib and the log shared, no second import).
Where ``fork`` is not available, or a worker died, the figures are drawn in this process (the
same ``bench.plots.paper_figures``).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from bench.logfile import Log

N_FIGURES = 10  # bench.plots.FIGURE_FILES (not imported here: matplotlib)


def _serve(conn: Connection) -> None:
    """A worker: import and warm matplotlib, then draw what it is sent until told to stop.

    At the parent's priority: a lower one would make the figures wait for a warm-up starved
    on a busy machine (measured: 4-6 s more wall time at load 3-4 with nice 10)."""
    import io

    from bench import plots

    fig, _ = plots._new("warm-up", "")  # fonts and the Agg canvas loaded before the log comes
    fig.savefig(io.BytesIO(), format="png")
    while True:
        job = conn.recv()
        if job is None:
            return
        columns, data, out_dir, truth, only = job
        try:
            paths = _draw(Log(columns, data), out_dir, truth, only)
            conn.send((True, [str(p) for p in paths]))
        except Exception as exc:  # reported to the parent, which raises it
            conn.send((False, f"{type(exc).__name__}: {exc}"))


def _draw(log: Log, out_dir: str, truth: dict, only: tuple[int, ...]) -> list[Path]:
    """``bench.plots.paper_figures`` of ``only`` with every second figure drawn by a forked
    child: two processes draw while the parent writes the log, without a second matplotlib
    import (the child shares this one's). Their paths in the order of ``only``."""
    from bench import plots

    theirs = only[1::2]
    if not theirs or not hasattr(os, "fork"):
        return plots.paper_figures(log, out_dir, truth, only)
    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: its figures, then what failed (nothing: done) on the pipe
        os.close(rfd)
        failed = b""
        try:
            plots.paper_figures(log, out_dir, truth, theirs)
        except BaseException as exc:
            failed = f"{type(exc).__name__}: {exc}".encode()
        os.write(wfd, failed)
        os._exit(1 if failed else 0)
    os.close(wfd)
    try:
        plots.paper_figures(log, out_dir, truth, only[::2])
    finally:
        with os.fdopen(rfd, "rb") as pipe:
            failed = pipe.read()
        code = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
    if failed or code:
        raise RuntimeError(failed.decode() or f"the figure child exited with {code}")
    return [Path(out_dir) / plots.FIGURE_FILES[i] for i in only]


class FigureWorkers:
    """``n`` forked figure workers (none where fork is not available)."""

    def __init__(self, n: int = 2) -> None:
        self._workers: list[tuple[Any, Connection]] = []
        self._pending: list[tuple[Any, Connection]] = []
        try:
            ctx = multiprocessing.get_context("fork")
        except ValueError:
            return
        for i in range(n):
            mine, theirs = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(theirs,), name=f"figures-{i}", daemon=True)
            proc.start()
            theirs.close()
            self._workers.append((proc, mine))

    def submit(self, log: Log, out_dir: str | Path,
               truth: Mapping[str, float | None] | None = None) -> None:
        """Start drawing Figs. 1-10 of ``log`` into ``out_dir``, split over the workers (in
        this process, at once, when there are none); ``wait`` for them."""
        alive = [(p, c) for p, c in self._workers if p.is_alive()]
        self._pending = alive
        if not alive:
            from bench.plots import paper_figures

            paper_figures(log, out_dir, truth)
            return
        n = len(alive)
        for i, (_, conn) in enumerate(alive):
            conn.send((list(log.columns), log.data, str(out_dir), dict(truth or {}),
                       tuple(range(i, N_FIGURES, n))))

    def wait(self) -> None:
        """Until the figures ``submit`` started are written (RuntimeError if one failed)."""
        errors = []
        for _, conn in self._pending:
            try:
                ok, value = conn.recv()
            except EOFError:
                ok, value = False, "a figure worker died"
            if not ok:
                errors.append(value)
        self._pending = []
        if errors:
            raise RuntimeError(f"figures: {'; '.join(errors)}")

    def close(self) -> None:
        for _, conn in self._workers:
            with contextlib.suppress(BrokenPipeError, OSError):
                conn.send(None)
            conn.close()
        for proc, _ in self._workers:
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
        self._workers = []

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
