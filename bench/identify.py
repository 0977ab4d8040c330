"""Fit the full plant model's uncertain parameters to a recorded run (`rac identify`).

Method: multiple shooting with the project's own plant (``sim_bus.full_model``, the same
integrator the simulator runs). The record is cut into segments of ``segment_s``; each segment
restarts the model from the logged state at its first tick (y, v, p1, p2, ps, pt as the loop
logged them; the spool at the previous command, at rest) and replays the valve command as it
acted (ZOH; a command acts after its sample: ``Record``, ``valve_input``). The residuals are
the predicted minus logged y, p1 and p2 over each segment, divided by the channel's noise
level; ``scipy.optimize.least_squares`` (trust region reflective, 2-point Jacobian) fits
theta_i = ln(p_i / p_i,0), so each step is relative.
Short segments keep the position integrator from drifting: output error over the whole record
is one segment of the record's length.

Uncertainty: the Gauss-Newton covariance at the optimum, cov(theta) = s^2 (J^T J)^-1 with
s^2 = cost / (N - n) (the residuals' own scale), pseudo-inverted through the SVD so that a
direction the data do not see gets an infinite variance instead of a numerical one. In
theta, the standard deviation is the relative one of the parameter. A parameter is called
identifiable when its 95 % interval is within +-``IDENTIFIABLE_HALF_WIDTH`` (5 %). Every value
is the one fitted with all parameters free (a refit with the unidentifiable ones fixed at the
data sheet would bias the others); the fragment sets the identifiable ones only.
Correlated residuals (the logged y is the estimator's, filtered) inflate the variance by
their integrated autocorrelation time (``correlation_time``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.config import BenchConfig, load_config
from bench.errors import ConfigError
from bench.logfile import Log, read_csv
from bench.records import read_json_object
from bench.timing import loop_latency
from sim_bus.latency import VALVE_POLICIES, step_split
from sim_bus.params import PlantParams
from sim_bus.plant import make_plant

#: What `rac identify` fits by default: the issue's list of the bench's uncertain parameters.
FIT_PARAMS: tuple[str, ...] = (
    "eta", "beta", "b", "friction.coulomb", "friction.static", "block.laminar",
    "block.turbulent", "valve.natural_frequency_hz", "valve.damping", "leakage",
)
IDENTIFIABLE_HALF_WIDTH = 0.05  # 95 % interval within +-5 % of the value: identifiable
Z95 = 1.96
VERBOSE = 0
LOG_BOUND = math.log(20.0)  # the search stays within 1/20 .. 20 x the starting value
NEEDED = ("t", "u", "y", "v", "p1", "p2", "ps", "pt")
CHANNELS = ("y", "p1", "p2")  # what the residuals compare
#: Units of the shooting nodes' corrections (dy [m], dv [m/s], dp1, dp2 [Pa]) in the search.
NODE_SCALE = (1.0e-6, 1.0e-2, 1.0e5, 1.0e5)


def _least_squares() -> Any:
    try:
        from scipy.optimize import least_squares
    except ImportError:
        raise ConfigError("rac identify needs scipy: pip install -e '.[fit]'") from None
    return least_squares


@dataclass(frozen=True)
class Record:
    """The columns of a run a fit uses, as numpy arrays [SI], one row per tick.

    ``u[k]`` is the command the valve held at the end of tick k, as it acted, not as it was
    logged: a command acts after its sample (``valve_input``); for ``lag[k]`` [s] from t_k the
    valve still held ``u[k - 1]`` (None: 0, the command acts at its sample). ``valid[k]``:
    row k is a fresh sample one tick after row k - 1 (None: every row); a segment of the fit
    spans valid rows only (a real-time run's overruns and stalls leave gaps).
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    v: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    ps: np.ndarray
    pt: np.ndarray
    lag: np.ndarray | None = None
    valid: np.ndarray | None = None
    note: str = "each command acts at its sample"  # how the commands were placed

    @classmethod
    def from_log(cls, log: Log, arrival_s: float | np.ndarray = 0.0,
                 policy: str = "on-arrival", age_s: float | np.ndarray = 0.0,
                 note: str | None = None) -> Record:
        """A log's rows; row k's sample was taken ``age_s`` before its t, and its command
        reached the valve ``arrival_s`` after that sample (each per row, or one value) and
        acted as ``policy`` says (``valve_input``). A row whose timing is not finite (no
        feedback yet) is not valid."""
        missing = [c for c in NEEDED if c not in log.columns]
        if missing:
            raise ConfigError(f"the log lacks the columns {missing} a fit needs")
        cols = {c: np.asarray(log[c], dtype=float) for c in NEEDED}
        if not all(np.all(np.isfinite(a)) for a in cols.values()):
            raise ConfigError("the log has non-finite samples in " + ", ".join(NEEDED))
        t = cols["t"]
        dt = _median_dt(t)
        arrival = np.array(np.broadcast_to(np.asarray(arrival_s, dtype=float), t.shape))
        age = np.array(np.broadcast_to(np.asarray(age_s, dtype=float), t.shape))
        timed = np.isfinite(arrival) & np.isfinite(age)
        if not np.any(timed):
            raise ConfigError("the log's timing columns have no finite value")
        arrival[~timed] = np.median(arrival[timed])  # keeps the commands in order
        age[~timed] = np.median(age[timed])
        tau = t - age
        cols["u"], lag = valve_input(tau, tau + arrival, cols["u"], policy, dt)
        valid = timed & one_tick_on(tau, dt)
        if "fb_age_s" in log.columns:  # a repeated sample (a stall) is a tick old or more
            valid &= ~(np.asarray(log["fb_age_s"], dtype=float) >= dt)
        return cls(**cols, lag=lag, valid=valid,
                   note=note or _placement(policy, float(np.median(arrival))))

    def head(self, seconds: float) -> Record:
        """The first ``seconds`` of the record."""
        n = max(2, round(seconds / self.dt) + 1)
        cut = {f: getattr(self, f)[:n] for f in NEEDED}
        return Record(**cut, lag=None if self.lag is None else self.lag[:n],
                      valid=None if self.valid is None else self.valid[:n], note=self.note)

    @property
    def dt(self) -> float:
        return _median_dt(self.t)

    def __len__(self) -> int:
        return len(self.t)


def _median_dt(t: np.ndarray) -> float:
    return float(np.median(np.diff(t)))


def _placement(policy: str, arrival_s: float) -> str:
    if arrival_s == 0.0:
        return "each command acts at its sample"
    return f"commands reach the valve {arrival_s * 1e6:.0f} us after their sample, {policy}"


#: Timestamps closer than this count as one instant [s] (a trace's float stamps).
SAME_INSTANT_S = 1e-6


def valve_input(tau: np.ndarray, cmd_t: np.ndarray, cmd_u: np.ndarray, policy: str,
                dt: float, u0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """What the valve held in each tick: (u, lag) per tick k of sample instants ``tau``.

    The commands ``cmd_u`` reach the valve at ``cmd_t`` (in order) and act then
    (``on-arrival``) or from the first sample instant at or after it (``next-cycle``, a
    synchronous valve: ``sim_bus.latency.applied_latency``); before the first, ``u0``. u[k] is
    the command held at the end of tick k, lag[k] how long into the tick the one before it
    still held (on-arrival; several arriving in one tick: the last from the first's instant).
    """
    if policy not in VALVE_POLICIES:
        raise ConfigError(f"valve policy must be one of {VALVE_POLICIES}, not {policy!r}")
    tau_l, ct, cu = tau.tolist(), cmd_t.tolist(), cmd_u.tolist()
    n, m = len(tau_l), len(ct)
    u, lag = np.empty(n), np.zeros(n)
    cur, i = u0, 0
    eps = SAME_INSTANT_S
    for k in range(n):
        if policy == "next-cycle":
            while i < m and ct[i] <= tau_l[k] + eps:
                cur = cu[i]
                i += 1
        else:
            end = tau_l[k + 1] if k + 1 < n else tau_l[k] + dt
            first = None
            while i < m and ct[i] < end - eps:
                if first is None:
                    first = ct[i] - tau_l[k]
                cur = cu[i]
                i += 1
            if first is not None and first > eps:
                lag[k] = min(first, dt)
        u[k] = cur
    return u, lag


def load_record(path: str | Path, cfg: BenchConfig | None = None) -> Record:
    """A run directory's ``log.csv`` (or the CSV itself, or a CAN trace) as a
    :class:`Record`, each command where it acted: from the run's ``meta.json`` (its latency
    and valve policy; a real-time run's from each row's timing columns and ``cfg``'s timing
    model), or, without one, at its sample."""
    cfg = cfg or load_config()
    p = Path(path)
    if p.is_dir():
        p = p / "log.csv"
    if not p.is_file():
        raise ConfigError(f"{p}: no such log")
    if p.suffix.lower() in TRACE_SUFFIXES:
        return record_from_trace(p, cfg)
    try:
        log = read_csv(p)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    extra = read_json_object(p.parent / "meta.json").get("extra") or {}
    policy = str(extra.get("valve_policy", cfg.timing.valve_policy))
    if extra.get("mode") == "realtime":
        if "fb_age_s" not in log.columns or "compute_s" not in log.columns:
            raise ConfigError(f"{p}: a real-time run's log without its timing columns")
        command_s = loop_latency(cfg).command_s
        age = np.asarray(log["fb_age_s"], dtype=float)
        arrival = age + np.asarray(log["compute_s"], dtype=float) + command_s
        note = (f"a real-time run: each command reaches the valve its row's fb_age_s + "
                f"compute_s + {command_s * 1e6:.0f} us (VALVE_CMD on the bus) after its "
                f"sample, {policy}")
        return Record.from_log(log, arrival, policy, age_s=age, note=note)
    if "latency_s" in extra:
        return Record.from_log(log, float(extra["latency_s"]), policy)
    return Record.from_log(log, note="no meta.json beside the log: each command taken to "
                           "act at its sample")


TRACE_SUFFIXES = (".asc", ".blf", ".log", ".trc")


def record_from_trace(path: str | Path, cfg: BenchConfig | None = None) -> Record:
    """A CAN trace (python-can's logger: .asc, .blf, candump .log) as a :class:`Record`.

    One tick per ``POS_FB`` (the plant's sample), with the newest ``PRES_FB`` and
    ``PRES_TANK_FB`` at it; its instant is the frame's stamp less the sensor's and the
    feedback frames' time (``cfg``'s timing model). The ``VALVE_CMD`` frames act from their
    stamps as ``cfg``'s ``[timing] valve_policy`` says (``valve_input``). A frame is used once
    its CRC has passed (the counter check of a trace that starts mid-stream is not held
    against it). v is the central difference of y: a trace has no estimate, and the fit's
    shooting nodes correct each segment's start anyway. A tick the trace has no POS_FB for
    (a stall) is a gap no segment spans.
    """
    import can

    from dbc.codec import Codec

    cfg = cfg or load_config()
    timing = loop_latency(cfg)
    rx = Codec.load().receiver()
    p1 = p2 = ps = pt = math.nan
    rows: list[tuple[float, ...]] = []
    cmds: list[tuple[float, float]] = []
    try:
        reader = can.LogReader(str(path))
        for msg in reader:
            d = rx.decode(msg)
            sig = d.signals
            if not sig:
                continue
            if d.name == "POS_FB":
                rows.append((float(msg.timestamp), float(sig["position"]), p1, p2, ps, pt))
            elif d.name == "PRES_FB":
                p1, p2, ps = float(sig["p1"]), float(sig["p2"]), float(sig["ps"])
            elif d.name == "PRES_TANK_FB":
                pt = float(sig["pt"])
            elif d.name == "VALVE_CMD":
                cmds.append((float(msg.timestamp),
                             float(sig["command"]) if sig.get("enable") else 0.0))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a readable CAN trace: {exc}") from None
    data = np.array([r for r in rows if all(math.isfinite(x) for x in r)], dtype=float)
    if len(data) < 3 or not cmds:
        raise ConfigError(f"{path}: fewer than 3 complete ticks (POS_FB after PRES_FB and "
                          "PRES_TANK_FB) or no VALVE_CMD")
    tau = data[:, 0] - (timing.sensor_s + timing.feedback_s)
    dt = _median_dt(tau)
    c = np.array(cmds, dtype=float)
    policy = cfg.timing.valve_policy
    u, lag = valve_input(tau, c[:, 0], c[:, 1], policy, dt)
    t, yy = tau - tau[0], data[:, 1]
    # v over the tick, not the stamps' spacing (a backlog read at start-up shares one stamp)
    return Record(t=t, u=u, y=yy, v=np.gradient(yy, dt), p1=data[:, 2], p2=data[:, 3],
                  ps=data[:, 4], pt=data[:, 5], lag=lag, valid=one_tick_on(t, dt),
                  note=f"a CAN trace: each VALVE_CMD acts from its stamp, {policy}")


def one_tick_on(t: np.ndarray, dt: float) -> np.ndarray:
    """Rows whose instant is one tick (within half of one) after the row before (the first:
    True): not after a gap, nor a second row of one instant."""
    d = np.diff(t)
    return np.concatenate([[True], (d > 0.5 * dt) & (d < 1.5 * dt)])


def segments(n: int, length: int, skip: int,
             valid: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Consecutive (k0, k1) tick ranges of ``length`` from ``skip`` on (the last one whole);
    with ``valid``, only those whose rows k0..k1 are all valid (``Record.valid``)."""
    if length < 2:
        raise ConfigError("a segment needs at least 2 ticks")
    segs = [(k0, k0 + length) for k0 in range(skip, n - length, length)]
    if valid is None:
        return segs
    return [(k0, k1) for k0, k1 in segs if bool(np.all(valid[k0:k1 + 1]))]


def simulate(params: PlantParams, rec: Record, segs: Sequence[tuple[int, int]],
             kind: str = "full", offsets: np.ndarray | None = None,
             substeps: int | None = None) -> np.ndarray:
    """Predicted (y, p1, p2) at ticks k0+1..k1 of every segment, shape (3, sum of lengths).

    Each segment starts from the logged state at k0 plus ``offsets[i]`` = (dy, dv, dp1, dp2)
    [m, m/s, Pa, Pa] (the shooting nodes' corrections; None: zero) and replays u[k0:k1].
    """
    plant = make_plant(kind, params, substeps=substeps)  # type: ignore[arg-type]
    dt = rec.dt
    pcav = params.cavitation_pressure
    out = np.empty((3, sum(k1 - k0 for k0, k1 in segs)))
    u = rec.u.tolist()
    lag = rec.lag.tolist() if rec.lag is not None else [0.0] * len(u)
    y, v, p1, p2, ps, pt = (a.tolist() for a in (rec.y, rec.v, rec.p1, rec.p2, rec.ps, rec.pt))
    off = np.zeros((len(segs), 4)) if offsets is None else np.asarray(offsets, dtype=float)
    i = 0
    row_y, row_p1, row_p2 = out
    for (k0, k1), (dy, dv, dp1, dp2) in zip(segs, off.tolist(), strict=True):
        plant.set_state((y[k0] + dy, v[k0] + dv, p1[k0] + dp1, p2[k0] + dp2, ps[k0], pt[k0]),
                        spool=u[k0 - 1] if k0 else 0.0)
        step, state = plant.step, plant.state
        for k in range(k0, k1):
            if lag[k] > 0.0:  # the command before still acted for lag[k] into the tick
                step_split(plant, u[k - 1], u[k], lag[k], dt)
            else:
                step(u[k], dt)
            s = state()
            row_y[i] = s[0]
            row_p1[i] = s[2] if s[2] > pcav else pcav
            row_p2[i] = s[3] if s[3] > pcav else pcav
            i += 1
    return out


def measured(rec: Record, segs: Sequence[tuple[int, int]]) -> np.ndarray:
    """The logged (y, p1, p2) at the ticks :func:`simulate` predicts."""
    idx = np.concatenate([np.arange(k0 + 1, k1 + 1) for k0, k1 in segs])
    return np.vstack([rec.y[idx], rec.p1[idx], rec.p2[idx]])


@dataclass
class FitResult:
    """What a fit found: values, relative standard deviations, correlations, verdicts."""

    names: tuple[str, ...]
    start: dict[str, float]  # the starting (data-sheet) values
    values: dict[str, float]
    rel_std: dict[str, float]  # relative standard deviation (of ln p), inf: not seen
    corr: np.ndarray  # correlation of ln p among the identifiable names
    corr_all: np.ndarray  # ... among every fitted name
    rel_std_all: dict[str, float]  # relative standard deviation of every name
    identifiable: tuple[str, ...]
    rms: dict[str, float]  # residual RMS per channel [m, Pa, Pa]
    rms_start: dict[str, float]
    nfev: int
    segments: list[tuple[int, int]]
    prediction: np.ndarray  # (3, n) the fitted model, for the figure
    data: np.ndarray
    params: PlantParams
    info: dict[str, Any] = field(default_factory=dict)

    def interval(self, name: str) -> tuple[float, float]:
        """95 % interval of the parameter (log-normal: exp(ln p +- 1.96 sigma))."""
        s = self.rel_std[name]
        v = self.values[name]
        if not math.isfinite(s):
            return (0.0, math.inf)
        return (v * math.exp(-Z95 * s), v * math.exp(Z95 * s))


def _with(base: PlantParams, names: Sequence[str], theta: np.ndarray,
          start: dict[str, float]) -> PlantParams:
    p = base
    for name, th in zip(names, theta, strict=True):
        p = p.with_value(name, start[name] * math.exp(float(th)))
    return p


def correlation_time(r: np.ndarray, channels: int = 3, max_lag: int = 50) -> float:
    """Integrated autocorrelation time of the residuals, 1 + 2*sum(rho_k) up to the first
    lag where rho_k < 0.05 (at most ``max_lag``), the largest over the channels: the factor
    by which coloured residuals (the logged y is the estimator's, filtered) carry fewer
    independent samples than they have rows."""
    tau = 1.0
    for x in np.asarray(r, dtype=float).reshape(channels, -1):
        x = x - x.mean()
        var = float(x @ x)
        if var <= 0.0 or x.size <= max_lag:
            continue
        t = 1.0
        for k in range(1, max_lag + 1):
            rho = float(x[:-k] @ x[k:]) / var
            if rho < 0.05:
                break
            t += 2.0 * rho
        tau = max(tau, t)
    return tau


def _covariance(jac: np.ndarray, cost2: float, n_res: int, tau: float = 1.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """(standard deviations, correlation) of theta from the Jacobian at the optimum; tau
    inflates the variance for correlated residuals (``correlation_time``)."""
    n = jac.shape[1]
    s2 = tau * cost2 / max(1, n_res - n)
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    tol = sv[0] * max(jac.shape) * np.finfo(float).eps * 1e3 if sv.size else 0.0
    inv = np.where(sv > tol, 1.0 / np.where(sv > tol, sv, 1.0) ** 2, np.inf)
    # a direction with a (numerically) zero singular value: infinite variance on every
    # parameter it involves
    with np.errstate(invalid="ignore"):
        cov = (vt.T * np.where(np.isinf(inv), 0.0, inv)) @ vt * s2
    blind = np.isinf(inv)
    std = np.sqrt(np.diag(cov))
    if blind.any():
        touched = np.any(np.abs(vt[blind]) > 1e-6, axis=0)
        std = np.where(touched, np.inf, std)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    corr[~np.isfinite(corr)] = np.nan
    np.fill_diagonal(corr, 1.0)
    return std, corr


def fit(rec: Record, base: PlantParams, names: Sequence[str] = FIT_PARAMS,
        segment_s: float = 0.2, skip_s: float = 0.5, kind: str = "full",
        weights: tuple[float, float] | None = None, max_nfev: int = 60,
        channels: Sequence[str] = CHANNELS) -> FitResult:
    """Fit ``names`` (dotted PlantParams names) to ``rec``, starting at ``base``.

    weights: noise levels of (position [m], pressure [Pa]) dividing the residuals (None:
    from ``base.sensors``, at least 1 um and 0.05 bar). The covariance is rescaled by the
    residuals anyway, so the weights only balance the channels.
    """
    least_squares = _least_squares()
    names = tuple(names)
    bad = [n for n in names if n not in PlantParams.param_names()]
    if bad:
        raise ConfigError(f"unknown plant parameters {bad}")
    start = {n: base.get(n) for n in names}
    zero = [n for n, v in start.items() if v <= 0.0]
    if zero:
        raise ConfigError(f"cannot fit {zero}: a fit is relative and needs a value > 0")
    dt = rec.dt
    segs = segments(len(rec), max(2, round(segment_s / dt)), max(1, round(skip_s / dt)),
                    rec.valid)
    if not segs:
        raise ConfigError(f"the record ({len(rec) * dt:g} s) has no {segment_s:g} s segment "
                          f"of consecutive fresh samples after the skipped {skip_s:g} s")
    data = measured(rec, segs)
    if weights is None:
        sp = base.sensors
        weights = (max(1e-6, sp.position_resolution / math.sqrt(12.0), sp.position_noise_std),
                   max(0.05e5, sp.pressure_noise_std))
    sel = [CHANNELS.index(c) for c in channels]
    if not sel or len(set(sel)) != len(sel):
        raise ConfigError(f"channels: a subset of {CHANNELS}, not {tuple(channels)}")
    w = np.array([1.0 / weights[0], 1.0 / weights[1], 1.0 / weights[1]])[sel, None]

    nseg = len(segs)
    lengths = [k1 - k0 for k0, k1 in segs]
    seg_of_col = np.repeat(np.arange(nseg), lengths)  # the segment of each residual column
    node_scale = np.array(NODE_SCALE)

    def run(free: Sequence[str], fixed: PlantParams) -> tuple[Any, np.ndarray, np.ndarray]:
        nf = len(free)

        def residual(x: np.ndarray) -> np.ndarray:
            theta, nodes = x[:nf], x[nf:].reshape(nseg, 4) * node_scale
            pred = simulate(_with(fixed, free, theta, start), rec, segs, kind, nodes)
            r = ((pred[sel] - data[sel]) * w).ravel()
            return np.where(np.isfinite(r), r, 1e6)

        # Jacobian pattern: a parameter moves every residual, a shooting node only its
        # segment's (so one simulation perturbs all segments' nodes of one kind at once)
        rows = np.tile(seg_of_col, len(sel))
        pattern = np.zeros((rows.size, nf + 4 * nseg), dtype=bool)
        pattern[:, :nf] = True
        for j in range(4):
            pattern[np.arange(rows.size), nf + 4 * rows + j] = True
        x0 = np.zeros(nf + 4 * nseg)
        lo = np.concatenate([np.full(nf, -LOG_BOUND), np.full(4 * nseg, -np.inf)])
        sol = least_squares(residual, x0, bounds=(lo, -lo), method="trf", x_scale=1.0,
                            diff_step=1e-3, max_nfev=max_nfev, jac_sparsity=pattern,
                            ftol=1e-4, tr_solver="lsmr", verbose=VERBOSE)
        jac = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
        tau = correlation_time(sol.fun, len(sel))
        std, corr = _covariance(jac, 2.0 * sol.cost, sol.fun.size, tau)
        return sol, std[:nf], corr[:nf, :nf]

    sol, std_all, corr_all = run(names, base)
    nfev = sol.nfev
    rel_all = {n: float(s) for n, s in zip(names, std_all, strict=True)}
    ident = tuple(n for n in names if Z95 * rel_all[n] <= IDENTIFIABLE_HALF_WIDTH)
    # every value is the fit's with all names free: fixing the unidentifiable ones at the
    # data sheet and refitting biases the rest (measured: beta -74 % from the paper sine)
    theta = dict(zip(names, sol.x[:len(names)], strict=True))
    nodes = sol.x[len(names):]
    rel = {n: (rel_all[n] if n in ident else math.inf) for n in names}
    idx = [names.index(n) for n in ident]
    corr = corr_all[np.ix_(idx, idx)]
    values = {n: start[n] * math.exp(float(theta[n])) for n in names}
    params = _with(base, names, np.array([theta[n] for n in names]), start)
    pred = simulate(params, rec, segs, kind, nodes.reshape(nseg, 4) * node_scale)
    pred0 = simulate(base, rec, segs, kind)
    chans = ("y", "p1", "p2")
    rms = {c: float(np.sqrt(np.mean((pred[i] - data[i]) ** 2))) for i, c in enumerate(chans)}
    rms0 = {c: float(np.sqrt(np.mean((pred0[i] - data[i]) ** 2))) for i, c in enumerate(chans)}
    return FitResult(names, start, values, rel, corr, corr_all, rel_all, ident, rms, rms0,
                     nfev, segs, pred, data, params,
                     {"segment_s": segment_s, "skip_s": skip_s, "kind": kind,
                      "weights": list(weights), "ticks": int(data.shape[1]),
                      "channels": list(channels), "segments": len(segs),
                      "commands": rec.note})


def _section(name: str) -> tuple[str, str]:
    head, _, leaf = name.rpartition(".")
    return ("plant." + head if head else "plant"), leaf


def toml_fragment(res: FitResult, source: str = "") -> str:
    """A config fragment `--config` takes: the identifiable parameters set, the others as
    comments (kept at the data sheet)."""
    lines = [f"# rac identify {source}".rstrip(),
             "# identifiable (95 % interval within +-5 %): set; the rest: kept, commented", ""]
    sections: dict[str, list[str]] = {}
    for n in res.names:
        sec, leaf = _section(n)
        lo, hi = res.interval(n)
        if n in res.identifiable:
            sections.setdefault(sec, []).append(
                f"{leaf} = {res.values[n]:.6g}  # 95 %: {lo:.5g} .. {hi:.5g}")
        else:
            s = res.rel_std_all[n]
            spread = f"+-{100 * Z95 * s:.2g} %" if math.isfinite(s) else "unbounded"
            sections.setdefault(sec, []).append(
                f"# {leaf} = {res.start[n]:.6g}  # not identifiable from this run (fit "
                f"{res.values[n]:.4g}, 95 % {spread}): the data sheet's kept")
    for sec in sorted(sections, key=lambda s: (s.count("."), s)):
        lines.append(f"[{sec}]")
        lines.extend(sections[sec])
        lines.append("")
    return "\n".join(lines)


def markdown(res: FitResult, truth: PlantParams | None = None) -> str:
    """The report: one row per parameter, the verdict, residual RMS before and after."""
    head = ["parameter", "data sheet", "fit", "95 % interval", "rel. std", "identifiable"]
    if truth is not None:
        head += ["true", "error"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for n in res.names:
        lo, hi = res.interval(n)
        s = res.rel_std[n] if n in res.identifiable else res.rel_std_all[n]
        row = [n, f"{res.start[n]:.4g}", f"{res.values[n]:.4g}",
               f"{lo:.5g} .. {hi:.5g}" if n in res.identifiable else "-",
               f"{100 * s:.2g} %" if math.isfinite(s) else "inf",
               "yes" if n in res.identifiable else "no"]
        if truth is not None:
            tv = truth.get(n)
            row += [f"{tv:.4g}", f"{100 * (res.values[n] / tv - 1):+.1f} %"]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append("Residual RMS, data sheet -> fit: " + ", ".join(
        f"{c} {_fmt_rms(c, res.rms_start[c])} -> {_fmt_rms(c, res.rms[c])}" for c in res.rms))
    ident = ", ".join(res.identifiable) or "none"
    if "commands" in res.info:
        lines.append(f"Commands: {res.info['commands']}.")
    lines.append(f"Identifiable from this run: {ident}.")
    if len(res.identifiable) > 1:
        lines.append("")
        lines.append("Correlation of the identifiable parameters (ln p):")
        lines.append("")
        lines.append("| | " + " | ".join(res.identifiable) + " |")
        lines.append("|" + "---|" * (len(res.identifiable) + 1))
        for i, n in enumerate(res.identifiable):
            lines.append(f"| {n} | " + " | ".join(f"{c:+.2f}" for c in res.corr[i]) + " |")
    strong = _strong_pairs(res)
    if strong:
        lines.append("")
        lines.append("Strongly correlated in the fit of all parameters (|r| > 0.9): "
                     + ", ".join(strong) + ".")
    return "\n".join(lines) + "\n"


def _strong_pairs(res: FitResult) -> list[str]:
    out = []
    c = res.corr_all
    for i in range(len(res.names)):
        for j in range(i + 1, len(res.names)):
            if math.isfinite(c[i, j]) and abs(c[i, j]) > 0.9:
                out.append(f"{res.names[i]}/{res.names[j]} {c[i, j]:+.2f}")
    return out


def _fmt_rms(chan: str, x: float) -> str:
    return f"{x * 1e6:.3g} um" if chan == "y" else f"{x / 1e5:.3g} bar"


def figure(res: FitResult, rec: Record, path: str | Path, seconds: float = 2.0) -> None:
    """The fit against the data: y and p1 - p2, logged and predicted, and the residuals, over
    the first ``seconds`` of fitted segments."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = np.concatenate([np.arange(k0 + 1, k1 + 1) for k0, k1 in res.segments])
    t = rec.t[idx]
    keep = t <= t[0] + seconds
    t = t[keep]
    d = res.data[:, keep]
    p = res.prediction[:, keep]
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    axes[0].plot(t, d[0] * 1e3, ".", ms=1.5, label="logged")
    axes[0].plot(t, p[0] * 1e3, "-", lw=0.8, label="model (fit)")
    axes[0].set_ylabel("y [mm]")
    axes[1].plot(t, (d[0] - p[0]) * 1e6, lw=0.6)
    axes[1].set_ylabel("y residual [um]")
    axes[2].plot(t, (d[1] - d[2]) / 1e5, ".", ms=1.5, label="logged")
    axes[2].plot(t, (p[1] - p[2]) / 1e5, "-", lw=0.8, label="model (fit)")
    axes[2].set_ylabel("p1 - p2 [bar]")
    axes[3].plot(t, (d[1] - p[1]) / 1e5, lw=0.6, label="p1")
    axes[3].plot(t, (d[2] - p[2]) / 1e5, lw=0.6, label="p2")
    axes[3].set_ylabel("p residual [bar]")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right") if ax.get_legend_handles_labels()[0] else None
    fig.suptitle(f"multiple shooting, {res.info['segment_s']:g} s segments; identifiable: "
                 + (", ".join(res.identifiable) or "none"), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
