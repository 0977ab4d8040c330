"""`rac sweep SPEC.toml`: a grid or Monte Carlo over plant parameters x controllers x runs.

The spec reads like the CLI. Top level: defaults ``plant`` (model kind), ``duration``,
``trajectory``, ``controller``, ``state``, ``seed``, ``latency`` [s]; ``[plant_params]``: plant
parameters every run starts from (a `--config` ``[plant]`` table); ``[grid]``: lists of
values for any of those names or any `--change` parameter name (quoted when dotted,
``"block.scale" = [0.5, 1.0]``), every combination run; ``[monte_carlo]``: ``count``,
``seed`` and one table per parameter ``{dist = "uniform"|"loguniform"|"normal", low, high |
mean, std}``, every sample run at every grid point.

Each run is ``bench.robustness.run_one`` (virtual time, deterministic for its inputs); its
row holds its inputs and its figures (second-half RMS and max of y_true - y_d [um], max |u|
[V]). A grid or Monte Carlo name may also be a controller gain, ``"pid.full.kp"`` (the
``[pid.full]`` table's kp; the run uses the set its plant and latency choose, as
`rac robustness` does). A run's key is the hash of its inputs: rows already in the table are
not run again, so an interrupted sweep resumes. Engines: Dask distributed when installed (a
LocalCluster of ``workers`` processes, or ``scheduler`` = an address), else a local process
pool; both give the same table (rows sorted by index).
"""

from __future__ import annotations

import csv
import functools
import hashlib
import itertools
import json
import math
import random
import sys
import tomllib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import bench.can_first  # noqa: F401  (python-can without asammdf: a Dask worker's start-up)
from bench.config import merge_tables
from bench.errors import ConfigError
from bench.robustness import Case, Table, run_one
from sim_bus.params import ParamError, PlantParams

RUN_KEYS = ("plant", "duration", "trajectory", "controller", "state", "seed", "latency")
DEFAULTS: dict[str, Any] = {"plant": "full", "duration": 10.0, "trajectory": None,
                            "controller": "pid", "state": "estimated", "seed": 0,
                            "latency": 0.0}
FIGURES = ("rms_um", "max_um", "max_u")
DISTS = ("uniform", "loguniform", "normal")


def load_spec(path: str | Path) -> Table:
    """A TOML file as a table; a ConfigError naming the file if it cannot be read."""
    p = Path(path)
    try:
        spec = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return spec


GAIN_TABLES = ("pid", "arc", "rac")  # "pid.full.kp": a controller's gain, set and name


def _is_gain(name: str) -> bool:
    return name.split(".")[0] in GAIN_TABLES and name.count(".") == 2


def _check_name(name: str) -> None:
    if _is_gain(name):
        ctrl, kind, gain = name.split(".")
        from bench.robustness import config_for

        try:
            known = hasattr(getattr(config_for({}), ctrl)[kind], gain)
        except KeyError:
            known = False
        if not known:
            raise ConfigError(f"sweep: unknown gain {name!r} (a [{ctrl}.<set>] field)")
        return
    if name not in RUN_KEYS and name not in PlantParams.param_names():
        raise ConfigError(f"sweep: unknown name {name!r}: one of {', '.join(RUN_KEYS)}, a "
                          "plant parameter (--change names) or a gain (e.g. pid.full.kp)")


def expand(spec: Table) -> list[dict[str, Any]]:
    """Every run's inputs, in a fixed order: grid points (row-major over the [grid] keys in
    the order given) x Monte Carlo samples. Checked before anything runs."""
    unknown = set(spec) - {*RUN_KEYS, "grid", "monte_carlo"}
    base_plant = spec.get("plant_params", None)
    if unknown - {"plant_params"}:
        raise ConfigError(f"sweep: unknown top-level keys {sorted(unknown)}")
    defaults = {k: spec.get(k, v) for k, v in DEFAULTS.items()}
    if isinstance(defaults["plant"], dict):
        raise ConfigError("sweep: top-level 'plant' is the model kind; plant parameters go "
                          "in [plant_params] or [grid]")
    grid = spec.get("grid", {})
    for name, values in grid.items():
        _check_name(name)
        if not isinstance(values, list) or not values:
            raise ConfigError(f"sweep: [grid] {name!r} must be a non-empty list")
    mc = dict(spec.get("monte_carlo", {}))
    count = int(mc.pop("count", 1 if not mc else 0))
    mc_seed = int(mc.pop("seed", 0))
    if mc and count < 1:
        raise ConfigError("sweep: [monte_carlo] needs count >= 1")
    for name, d in mc.items():
        _check_name(name)
        if not isinstance(d, dict) or d.get("dist", "uniform") not in DISTS:
            raise ConfigError(f"sweep: [monte_carlo] {name!r}: a table with dist one of "
                              f"{DISTS}")
    rng = random.Random(mc_seed)
    samples = [{name: _draw(rng, d) for name, d in mc.items()} for _ in range(count)]
    names = list(grid)
    runs = []
    for point in itertools.product(*(grid[n] for n in names)):
        for sample in samples:
            inputs = dict(defaults) | dict(zip(names, point, strict=True)) | sample
            runs.append(inputs)
    plant_over = base_plant or {}
    for i, inputs in enumerate(runs):
        inputs["index"] = i
        params = {k: v for k, v in inputs.items()
                  if k not in RUN_KEYS and k != "index" and not _is_gain(k)}
        try:
            p = PlantParams.from_dict(plant_over)
            for k, v in params.items():
                p = p.with_value(k, float(v))
        except (ParamError, TypeError, ValueError) as exc:
            raise ConfigError(f"sweep: run {i}: {exc}") from None
        inputs["_plant_table"] = plant_over
    return runs


def _draw(rng: random.Random, d: Table) -> float:
    dist = d.get("dist", "uniform")
    if dist == "normal":
        return rng.gauss(float(d["mean"]), float(d["std"]))
    lo, hi = float(d["low"]), float(d["high"])
    if dist == "loguniform":
        return math.exp(rng.uniform(math.log(lo), math.log(hi)))
    return rng.uniform(lo, hi)


def key(inputs: dict[str, Any]) -> str:
    """The hash of a run's inputs (its index excluded): the resume key."""
    clean = {k: v for k, v in inputs.items() if k != "index"}
    return hashlib.sha256(json.dumps(clean, sort_keys=True, default=str).encode()).hexdigest()[:16]


def nested(name: str, value: float) -> Table:
    """``block.scale`` = 2 as the table ``{"block": {"scale": 2}}``."""
    head, _, rest = name.partition(".")
    return {head: nested(rest, value) if rest else value}


def run_single(inputs: dict[str, Any]) -> dict[str, Any]:
    """One run of the sweep: its row (inputs, key, figures)."""
    plant: Table = dict(inputs["_plant_table"])
    gains: Table = {}
    for k, v in inputs.items():
        if _is_gain(k):
            gains = merge_tables(gains, nested(k, float(v)))
        elif k not in RUN_KEYS and not k.startswith("_") and k != "index":
            plant = merge_tables(plant, nested(k, float(v)))
    case = Case(f"run {inputs['index']}", "sweep", {"plant": plant}, plant=inputs["plant"],
                trajectory=inputs["trajectory"])
    out = run_one(case, inputs["controller"], float(inputs["latency"]),
                  float(inputs["duration"]), gains or None, seed=int(inputs["seed"]),
                  state=inputs["state"])
    row = {k: v for k, v in inputs.items() if not k.startswith("_")}
    row["key"] = key(inputs)
    row.update({f: out[f] for f in FIGURES})
    return row


def columns(runs: list[dict[str, Any]]) -> list[str]:
    names = [k for k in runs[0] if not k.startswith("_")] if runs else []
    return ["index", "key", *[n for n in names if n != "index"], *FIGURES]


def read_table(path: Path) -> dict[str, dict[str, str]]:
    """Rows already in the table, by key."""
    if not path.is_file():
        return {}
    with open(path, newline="", encoding="utf-8") as f:
        return {r["key"]: r for r in csv.DictReader(f) if r.get("key")}


def run_batch(fn: Callable[[dict[str, Any]], dict[str, Any]],
              batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Several runs in one task (a worker's imports and set-up are paid once per batch)."""
    return [fn(r) for r in batch]


def batches(todo: list[dict[str, Any]], workers: int,
            size: int | None = None) -> list[list[dict[str, Any]]]:
    """``todo`` in batches of ``size`` runs (None: about eight batches per worker, at most
    MAX_BATCH runs each, so that progress and resumption stay fine-grained)."""
    if size is None:
        size = max(1, min(MAX_BATCH, len(todo) // (8 * max(1, workers))))
    return [todo[i:i + size] for i in range(0, len(todo), size)]


MAX_BATCH = 8


def _local(fn: Callable, todo: list[dict[str, Any]], workers: int,
           batch: int | None = None) -> Iterable[dict[str, Any]]:
    if workers <= 1:
        yield from map(fn, todo)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # forked workers inherit this process's imports: no start-up import per worker
    ctx = (multiprocessing.get_context("fork")
           if "fork" in multiprocessing.get_all_start_methods() else None)
    with ProcessPoolExecutor(workers, mp_context=ctx) as ex:
        futures = [ex.submit(run_batch, fn, b) for b in batches(todo, workers, batch)]
        for f in as_completed(futures):
            yield from f.result()


def _dask(fn: Callable, todo: list[dict[str, Any]], workers: int,
          scheduler: str | None, batch: int | None = None) -> Iterable[dict[str, Any]]:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ConfigError("the Dask engine needs: pip install -e '.[scale]'") from None
    if scheduler:
        client = Client(scheduler)
        cluster = None
    else:
        import multiprocessing

        import dask

        # forked workers inherit this process's imports, as the local pool's do: the
        # LocalCluster starts in 0.2-0.7 s instead of the 3-6 s of spawned ones here
        method = ("fork" if "fork" in multiprocessing.get_all_start_methods()
                  else dask.config.get("distributed.worker.multiprocessing-method"))
        with dask.config.set({"distributed.worker.multiprocessing-method": method}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
        client = Client(cluster)
    try:
        n = workers if cluster is not None else max(1, len(client.scheduler_info()["workers"]))
        futures = client.map(functools.partial(run_batch, fn), batches(todo, n, batch),
                             pure=False)
        for f in as_completed(futures):
            yield from f.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def engine_available() -> str:
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return "local"
    return "dask"


TABLE_FORMATS = ("csv", "parquet")


def table_format(path: Path, fmt: str | None = None) -> str:
    """The table's format: ``fmt``, else by the file's suffix (.parquet/.pq, else csv)."""
    if fmt is None:
        fmt = "parquet" if path.suffix.lower() in (".parquet", ".pq") else "csv"
    if fmt not in TABLE_FORMATS:
        raise ConfigError(f"sweep: table format must be one of {TABLE_FORMATS}, not {fmt!r}")
    return fmt


def journal_path(table: Path, fmt: str) -> Path:
    """Where rows are appended as runs finish: the CSV table itself, or beside a Parquet one
    (``results.parquet`` -> ``results.parquet.partial.csv``, removed once it is written)."""
    return table if fmt == "csv" else table.with_name(table.name + ".partial.csv")


def run_sweep(runs: list[dict[str, Any]], table: Path, engine: str = "auto",
              workers: int = 2, scheduler: str | None = None, progress: bool = False,
              fn: Callable[[dict[str, Any]], dict[str, Any]] = run_single,
              fmt: str | None = None, batch: int | None = None,
              ) -> list[dict[str, Any]]:
    """Run what the table does not hold yet, appending each row as it finishes; then
    rewrite the table sorted by index (CSV, or Parquet: ``fmt`` or the suffix). Returns
    every row (as read back from the CSV rows: strings). batch: runs per worker task (None:
    ``batches``' choice)."""
    engine = engine_available() if engine == "auto" else engine
    fmt = table_format(table, fmt)
    if fmt == "parquet":
        from bench.parquet_table import read_parquet_rows, write_parquet

    journal = journal_path(table, fmt)
    done = read_table(journal)
    if fmt == "parquet" and table.is_file():
        done = read_parquet_rows(table) | done
    todo = [r for r in runs if key(r) not in done]
    cols = columns(runs)
    table.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "parquet" and not journal.is_file() and done:
        _write_csv(journal, cols, done.values())  # resume from the Parquet table's rows
    new = not journal.is_file()
    with open(journal, "a", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, cols, extrasaction="ignore")
        if new:
            w.writeheader()
        it = (_dask(fn, todo, workers, scheduler, batch) if engine == "dask"
              else _local(fn, todo, workers, batch))
        for n, row in enumerate(it, 1):
            w.writerow(_csv_row(row))
            f.flush()
            if progress:
                sys.stderr.write(f"\r{len(done) + n}/{len(runs)} runs ({engine}) ")
                sys.stderr.flush()
    if progress:
        sys.stderr.write("\n")
    rows = read_table(journal)
    wanted = {key(r) for r in runs}
    out = sorted((r for k, r in rows.items() if k in wanted), key=lambda r: int(r["index"]))
    if fmt == "parquet":
        write_parquet(table, cols, out)
        journal.unlink()
    else:
        _write_csv(table, cols, out)
    return out


def _write_csv(path: Path, cols: list[str], rows: Iterable[dict[str, str]]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def _csv_row(row: dict[str, Any]) -> dict[str, str]:
    return {k: ("" if v is None else repr(v) if isinstance(v, float) else str(v))
            for k, v in row.items()}


def figures(rows: list[dict[str, str]], grid_names: list[str], out: Path) -> list[Path]:
    """Box plot of the RMS per controller; a heat map of the mean RMS over the first two
    numeric grid parameters (when there are two)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    made = []
    ctrls = sorted({r["controller"] for r in rows})
    fig, ax = plt.subplots(figsize=(6, 4))
    data = [[float(r["rms_um"]) for r in rows if r["controller"] == c] for c in ctrls]
    ax.boxplot([[x if math.isfinite(x) else 1e4 for x in d] for d in data])
    ax.set_xticks(range(1, len(ctrls) + 1), ctrls)
    ax.set_yscale("log")
    ax.set_ylabel("2nd-half RMS [um]")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "box_rms.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    made.append(path)
    numeric = [n for n in grid_names if n not in ("plant", "trajectory", "controller", "state")]
    if len(numeric) >= 2:
        a, b = numeric[:2]
        xs = sorted({float(r[a]) for r in rows})
        ys = sorted({float(r[b]) for r in rows})
        z = np.full((len(ys), len(xs)), np.nan)
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                vals = [float(r["rms_um"]) for r in rows
                        if float(r[a]) == xv and float(r[b]) == yv]
                if vals:
                    z[i, j] = float(np.mean(vals))
        fig, ax = plt.subplots(figsize=(6, 4.5))
        im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(xs)), [f"{x:.3g}" for x in xs])
        ax.set_yticks(range(len(ys)), [f"{y:.3g}" for y in ys])
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        fig.colorbar(im, label="mean 2nd-half RMS [um]")
        fig.tight_layout()
        path = out / "heatmap_rms.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        made.append(path)
    return made
