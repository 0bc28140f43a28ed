"""``tubeplan abstract``: the WTS of a mission from closed-loop simulations of every pair (SPEC section 4).

Every ordered pair of regions is simulated with :func:`tubeplan.closedloop.simulate_transition`
(plus a stay self-loop per holdable region when ``abstraction.dwell`` is set; minus the pairs that
touch a region carrying one of ``abstraction.skip_labels``). A pair starts at rest at the source
region's centre. A pair leaving the *initial* region is simulated from the robot's real initial
state as well (when it differs from rest at the centre): the run starts there, and later visits come
in near rest at the centre, so the transition is kept only when both starts succeed, with the longer
duration.

Pairs run in parallel: in local worker processes (each builds the FHOCP solver once, in its
initializer) or on an existing Dask distributed cluster. With a cache folder, each finished pair is
written at once to its own JSON file named by the sha256 of everything that decides its result (the
dynamics, bounds, tube, NMPC settings, workspace, robot, the source and target regions, the geometry of
the pair's obstacle regions, the number of regions, the solver and tubeplan versions), so an edit
recomputes only the pairs it affects and an interrupted run keeps what it finished. A cached result
is re-checked against the current regions outside its obstacle corridor (the stored real trajectory
must still keep clear of them).

The WTS is the same file for the same mission: keys sorted, transitions sorted by (source, target),
everything that varies between runs (timings, cache hits) under ``stats``.
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import json
import logging
import math
import multiprocessing
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import casadi as ca
import numpy as np

from tubeplan import __version__
from tubeplan.closedloop import (CORRIDOR, OBSTACLE_SLOTS, SUBSTEPS, MissionContext, build_context, pair_obstacles,
                                 region_clearance, simulate_dwell, simulate_transition)
from tubeplan.check import HOLD_TOLERANCE
from tubeplan.errors import InfeasibleError, InputError
from tubeplan.fhocp import IPOPT_OPTIONS
from tubeplan.formats import WTS_FORMAT, dumps, ensure_writable, write_text_atomic
from tubeplan.mission import Mission
from tubeplan.tube import Tube

__all__ = [
    "PairTask",
    "PairOutcome",
    "AbstractOptions",
    "plan_pairs",
    "parse_pairs",
    "pair_key",
    "run_pair",
    "abstract_mission",
    "write_wts",
    "abstract_file",
    "check_errors_summary",
    "CACHE_VERSION",
]

log = logging.getLogger(__name__)

CACHE_VERSION = 2


@dataclass(frozen=True)
class AbstractOptions:
    """How the closed loops are computed (these enter every pair's cache key)."""

    solver: Optional[str] = None  # None: the mission's nmpc.solver
    compile: bool = True


@dataclass(frozen=True)
class PairTask:
    """One closed-loop simulation to run: a move ``source -> target`` or a dwell (``dwell`` seconds)."""

    source: str
    target: str
    starts: tuple  # ((label, (chi..., v...)), ...)
    obstacles: tuple  # ids of the regions that are obstacles of this pair's FHOCP
    dwell: Optional[float] = None
    key: str = ""


@dataclass(frozen=True)
class PairOutcome:
    """The result of one pair as the WTS keeps it (plus the trajectories for the cache)."""

    source: str
    target: str
    accepted: bool
    reason: str
    duration: Optional[float]
    stats: dict
    key: str
    trajectories: tuple = ()  # per start: list of real positions at the substeps
    cached: bool = False
    solve_ms: tuple = ()  # every FHOCP solve time of this run (not cached, not written)

    def to_cache(self) -> dict:
        return {"version": CACHE_VERSION, "key": self.key, "source": self.source, "target": self.target,
                "accepted": self.accepted, "reason": self.reason, "duration": self.duration,
                "stats": self.stats, "trajectories": [list(map(list, t)) for t in self.trajectories]}

    @classmethod
    def from_cache(cls, data: dict) -> "PairOutcome":
        return cls(data["source"], data["target"], bool(data["accepted"]), data["reason"], data["duration"],
                   dict(data["stats"]), data["key"], tuple(tuple(map(tuple, t)) for t in data["trajectories"]),
                   cached=True)


# ---------------------------------------------------------------------------------------------
# which pairs


def parse_pairs(text: str) -> list:
    """``"A:B,C:D"`` -> ``[("A", "B"), ("C", "D")]``; malformed text raises :class:`InputError`."""
    out = []
    for i, item in enumerate(t.strip() for t in text.split(",")):
        parts = item.split(":")
        if len(parts) != 2 or not all(p.strip() for p in parts):
            raise InputError(f"--pairs: item {i + 1} {item!r} is not SOURCE:TARGET")
        out.append((parts[0].strip(), parts[1].strip()))
    return out


def _skipped(mission: Mission, region_id: str) -> bool:
    return bool(set(mission.region(region_id).labels) & set(mission.abstraction.skip_labels))


def _rest(mission: Mission, region_id: str) -> tuple:
    return tuple(float(x) for x in mission.region(region_id).center) + (0.0,) * mission.n


def _starts(mission: Mission, source: str) -> tuple:
    rest = _rest(mission, source)
    if source != mission.initial_region:
        return (("rest", rest),)
    initial = tuple(float(x) for x in mission.robot.initial_position + mission.robot.initial_velocity)
    if np.allclose(initial, rest, rtol=0, atol=1e-12):
        return (("rest", rest),)
    return (("initial", initial), ("rest", rest))


def plan_pairs(mission: Mission, tube: Tube, holdable: dict, options: AbstractOptions = AbstractOptions(),
               only: Optional[list] = None) -> tuple:
    """The tasks to simulate and the pairs refused before simulation (``(tasks, refused)``).

    ``holdable`` maps region ids to whether the robot can rest at the centre (dwell loops need it).
    ``only`` restricts to the listed ``(source, target)`` pairs (unknown ids raise InputError).
    """
    ids = [r.id for r in mission.regions]
    dwell = mission.abstraction.dwell
    if only is not None:
        for s, t in only:
            for rid in (s, t):
                if rid not in ids:
                    raise InputError(f"--pairs: no region has id {rid!r}")
            if s == t and dwell is None:
                raise InputError(f"--pairs: {s}:{t} is a stay loop, but abstraction.dwell is not set")
        wanted = list(dict.fromkeys(only))
    else:
        wanted = [(s, t) for s in ids for t in ids if s != t]
        if dwell is not None:
            wanted += [(s, s) for s in ids]
    tasks, refused = [], []
    for s, t in wanted:
        if _skipped(mission, s) or _skipped(mission, t):
            continue
        if s == t and not holdable.get(s, False):
            refused.append(PairOutcome(s, t, False, f"{s} cannot be held at rest with the tightened input set "
                                       "(no stay loop)", None, {}, ""))
            continue
        obstacles = pair_obstacles(mission, tube, s, t)
        task = PairTask(s, t, _starts(mission, s), obstacles, dwell if s == t else None)
        tasks.append(dataclasses.replace(task, key=pair_key(mission, tube, task, options)))
    return tuple(tasks), tuple(refused)


def pair_key(mission: Mission, tube: Tube, task: PairTask, options: AbstractOptions) -> str:
    """sha256 of everything that decides the result of ``task`` (not of the whole mission file)."""
    def region(rid):
        r = mission.region(rid)
        return {"center": list(r.center), "radius": r.radius}

    ids = set(task.obstacles)
    content = {
        "cache": CACHE_VERSION, "tubeplan": __version__, "casadi": ca.__version__,
        "dynamics": dataclasses.asdict(mission.dynamics),
        "workspace": dataclasses.asdict(mission.workspace), "robot_radius": mission.robot.radius,
        "velocity": dataclasses.asdict(mission.velocity), "input": dataclasses.asdict(mission.input),
        "tube": {"mode": tube.mode, "gain": tube.gain, "e_radius": tube.e_radius, "v_radius": tube.v_radius,
                 "tightening": tube.tightening, "metric": tube.metric, "level": tube.level},
        "nmpc": dataclasses.asdict(mission.nmpc), "options": dataclasses.asdict(options),
        "corridor": CORRIDOR, "slots": OBSTACLE_SLOTS, "substeps": SUBSTEPS, "regions": len(mission.regions),
        "source": region(task.source), "target": region(task.target),
        # obstacle geometry in mission order (the order of the constraints in the FHOCP)
        "obstacles": [region(r.id) for r in mission.regions if r.id in ids],
        "starts": [list(s) for _, s in task.starts], "dwell": task.dwell,
        "ipopt": IPOPT_OPTIONS,
    }
    text = json.dumps(content, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()


# ---------------------------------------------------------------------------------------------
# one pair


def run_pair(ctx: MissionContext, task: PairTask) -> PairOutcome:
    """Simulate ``task`` from each of its starts; accepted only when every start is.

    A numerical failure inside the simulation rejects the pair with the error as its reason.
    """
    try:
        return _run_pair(ctx, task)
    except (RuntimeError, ValueError, ArithmeticError) as exc:
        log.warning("%s -> %s: simulation failed: %s", task.source, task.target, exc)
        return PairOutcome(task.source, task.target, False, f"simulation failed: {str(exc).splitlines()[0]}",
                           None, {}, task.key)


def _run_pair(ctx: MissionContext, task: PairTask) -> PairOutcome:
    results = []
    for label, start in task.starts:
        if task.dwell is not None:
            res = simulate_dwell(ctx, np.array(start), task.source, task.dwell)
        else:
            res = simulate_transition(ctx, np.array(start), task.source, task.target)
        results.append((label, res))
    return _combine(task, results)


def _from_start(task: PairTask, label: str, reason: str) -> str:
    """``reason`` saying which start it comes from, when the pair has several."""
    if len(task.starts) == 1:
        return reason
    return (f"from the robot's initial state: {reason}" if label == "initial"
            else f"from rest at the centre of {task.source}: {reason}")


def _combine(task: PairTask, results: list) -> PairOutcome:
    failed = [(label, r) for label, r in results if not r.accepted]
    several = len(results) > 1
    if failed:
        label, r = failed[0]
        reason = _from_start(task, label, r.reason)
        accepted, duration = False, None
    else:
        accepted, reason = True, "accepted"
        duration = max(r.duration for _, r in results)
    main = results[-1][1]
    stats = {label: r.stats() for label, r in results} if several else main.stats()
    if several:  # the totals the WTS's own stats add up over pairs
        stats["solves"] = sum(r.solves for _, r in results)
        stats["solver_fallbacks"] = sum(r.fallbacks for _, r in results)
    stats["duration_by_start"] = {label: r.duration for label, r in results} if several else None
    trajectories = tuple(tuple(tuple(float(x) for x in p) for p in r.real[:, :r.real.shape[1] // 2])
                         for _, r in results)
    solve_ms = tuple(ms for _, r in results for ms in r.solve_ms)
    return PairOutcome(task.source, task.target, accepted, reason, duration, stats, task.key, trajectories,
                       solve_ms=solve_ms)


def _recheck(mission: Mission, task: PairTask, outcome: PairOutcome, h: float, substeps: int) -> PairOutcome:
    """A cached outcome against the current regions outside the pair's obstacle corridor.

    Their geometry is not part of the key; the stored real trajectory must still keep clear of them,
    otherwise the pair is rejected exactly as a fresh simulation would reject it.
    """
    if not outcome.accepted:
        return outcome
    outside = [r for r in mission.regions if r.id not in (task.source, task.target) and r.id not in task.obstacles]
    centers = np.array([r.center for r in outside], float).reshape(len(outside), mission.n)
    radii = np.array([r.radius for r in outside], float)
    for (label, _), traj in zip(task.starts, outcome.trajectories):
        gaps = region_clearance(np.asarray(traj, float), centers, radii, mission.robot.radius)
        for j, r in enumerate(outside):
            clear = gaps[:, j]
            hit = np.nonzero(clear < -1e-9)[0]
            if hit.size:
                k = int(math.ceil(hit[0] / substeps))
                why = (f"touched region {r.id} (outside the FHOCP's obstacle corridor) at t = {round(k * h, 10):g} s "
                       f"(clearance {float(clear[:k * substeps + 1].min()):.4g})")
                return dataclasses.replace(outcome, accepted=False, reason=_from_start(task, label, why), duration=None)
    return outcome


# ---------------------------------------------------------------------------------------------
# workers

_WORKER: dict = {}  # per process: the mission context of the current mission (built once)


def _worker_init(mission: Mission, tube: Tube, options: AbstractOptions) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    _WORKER["ctx"] = build_context(mission, tube, solver=options.solver, compile=options.compile)


def _worker_run(task: PairTask) -> PairOutcome:
    return run_pair(_WORKER["ctx"], task)


def _dask_run(mission: Mission, tube: Tube, options: AbstractOptions, task: PairTask) -> PairOutcome:
    key = (mission.sha256, tube, options)  # the tube is an argument, not read from the mission file
    if _WORKER.get("dask_key") != key:
        _WORKER["dask_ctx"] = build_context(mission, tube, solver=options.solver, compile=options.compile)
        _WORKER["dask_key"] = key
    return run_pair(_WORKER["dask_ctx"], task)


# ---------------------------------------------------------------------------------------------
# cache


class _Cache:
    def __init__(self, folder: Optional[Path]):
        self.folder = Path(folder) if folder is not None else None
        if self.folder is not None:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise InputError(f"--cache: cannot create {self.folder}: {exc.strerror}") from None

    def get(self, key: str) -> Optional[PairOutcome]:
        if self.folder is None:
            return None
        path = self.folder / f"{key}.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if data.get("version") != CACHE_VERSION or data.get("key") != key:
                return None
            return PairOutcome.from_cache(data)
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def put(self, outcome: PairOutcome) -> None:
        if self.folder is not None and outcome.key:
            write_text_atomic(self.folder / f"{outcome.key}.json", json.dumps(outcome.to_cache()))


# ---------------------------------------------------------------------------------------------
# all pairs


def abstract_mission(mission: Mission, tube: Tube, *, workers: Optional[int] = None,
                     scheduler: Optional[str] = None, cache_dir=None, pairs: Optional[list] = None,
                     options: AbstractOptions = AbstractOptions(), progress: bool = False,
                     on_outcome: Optional[Callable] = None) -> dict:
    """Simulate every pair of ``mission`` and return the WTS document (a dict ready for ``dumps``).

    ``workers``: local processes (default: the number of CPUs; 1 runs in this process);
    ``scheduler``: the address of a Dask distributed scheduler (then ``workers`` is ignored).
    """
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    t_start = time.perf_counter()
    ctx = build_context(mission, tube, solver=options.solver, compile=options.compile)
    holdable = {rid: res < HOLD_TOLERANCE for rid, (_, res) in ctx.hold.items()}
    tasks, refused = plan_pairs(mission, tube, holdable, options, pairs)
    cache = _Cache(cache_dir)
    outcomes: dict = {}
    todo = []
    for task in tasks:
        hit = cache.get(task.key)
        if hit is not None:
            outcomes[(task.source, task.target)] = _recheck(mission, task, hit, ctx.h, ctx.substeps)
        else:
            todo.append(task)
    log.info("%d pairs: %d cached, %d to simulate", len(tasks), len(tasks) - len(todo), len(todo))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="pair", file=sys.stderr,
                   desc="abstract", dynamic_ncols=True)

    def done(outcome: PairOutcome):
        cache.put(outcome)
        outcomes[(outcome.source, outcome.target)] = outcome
        if on_outcome is not None:
            on_outcome(outcome)
        if bar is not None:
            bar.update(1)

    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    try:
        if not todo:
            pass
        elif scheduler is not None:
            _run_dask(scheduler, mission, tube, options, todo, done)
        elif n_workers <= 1 or len(todo) == 1:
            for task in todo:
                done(run_pair(ctx, task))
        else:
            _run_local(n_workers, mission, tube, options, todo, done)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t_start
    return _wts(mission, tube, ctx, tasks, refused, outcomes, {
        "wall_s": round(wall, 3), "pairs": len(tasks), "simulated": len(todo),
        "cached": len(tasks) - len(todo), "workers": None if scheduler else n_workers,
        "scheduler": scheduler, "compiled_solver": ctx.solver.compiled,
    })


def _run_local(n_workers, mission, tube, options, todo, done) -> None:
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = cf.ProcessPoolExecutor(max_workers=min(n_workers, len(todo)), mp_context=multiprocessing.get_context(method),
                                  initializer=_worker_init, initargs=(mission, tube, options))
    futures = [pool.submit(_worker_run, task) for task in todo]
    handled = set()
    try:
        for fut in cf.as_completed(futures):
            handled.add(fut)
            done(fut.result())
    except BaseException:
        # Ctrl-C (the workers ignore it): drop the pending pairs, let the running ones finish and
        # keep them, then stop
        for fut in futures:
            fut.cancel()
        for fut in futures:
            if fut not in handled and not fut.cancelled():
                try:
                    done(fut.result())
                except Exception:  # noqa: BLE001 - best effort while stopping
                    pass
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_dask(address, mission, tube, options, todo, done) -> None:
    try:
        from distributed import Client, as_completed
        from distributed.comm import get_address_host_port, parse_address
    except ImportError:
        raise InputError("--scheduler needs Dask distributed: pip install 'tubeplan[dask]'") from None
    try:
        # checked before Client(), which on a malformed address fails and then hangs 20 s on exit
        if parse_address(address)[0] in ("tcp", "tls"):
            get_address_host_port(address)
    except ValueError as exc:
        raise InputError(f"--scheduler: {exc} (expected tcp://HOST:PORT)") from None
    try:
        client = Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler: cannot connect to {address}: {exc}") from None
    try:
        futures = [client.submit(_dask_run, mission, tube, options, task, pure=False) for task in todo]
        try:
            for fut in as_completed(futures, loop=client.loop):
                done(fut.result())
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()


# ---------------------------------------------------------------------------------------------
# the WTS document


def _wts(mission: Mission, tube: Tube, ctx: MissionContext, tasks, refused, outcomes: dict, run_stats: dict) -> dict:
    transitions, rejected = [], []
    for o in list(outcomes.values()) + list(refused):
        if o.accepted:
            transitions.append({"source": o.source, "target": o.target, "duration": o.duration,
                                "stats": o.stats})
        else:
            rejected.append({"source": o.source, "target": o.target, "reason": o.reason})
    transitions.sort(key=lambda t: (t["source"], t["target"]))
    rejected.sort(key=lambda t: (t["source"], t["target"]))
    cached = sum(o.cached for o in outcomes.values())
    solve_ms = [ms for o in outcomes.values() for ms in o.solve_ms]
    nm = mission.nmpc
    P_doc = ctx.P_label if nm.P == "auto" else [list(row) for row in nm.P]
    return {
        "format": WTS_FORMAT,
        "mission": {"name": mission.name, "sha256": mission.sha256, "specification": mission.specification},
        "states": [{"id": r.id, "labels": sorted(r.labels), "center": list(r.center), "radius": r.radius}
                   for r in mission.regions],
        "initial": [mission.initial_region],
        "transitions": transitions,
        "rejected": rejected,
        "tube": tube.to_dict(),
        "nmpc": {
            "sampling_time": nm.sampling_time, "horizon": nm.horizon, "terminal": nm.terminal,
            "terminal_epsilon": nm.terminal_epsilon, "terminal_penalty": ctx.ocp.terminal_penalty if nm.terminal == "soft" else None,
            "P": P_doc, "nominal_reset": nm.nominal_reset, "max_transition_time": nm.max_transition_time,
            "stage_cost": "h (|xi|_Q^2 + |u - u_hold(target)|_R^2), RK4 multiple shooting",
            "solver": ctx.ocp.solver, "substeps": ctx.substeps, "obstacle_corridor": CORRIDOR,
            "obstacle_slots": ctx.ocp.n_slots,
        },
        "abstraction": {
            "dwell": mission.abstraction.dwell, "skip_labels": list(mission.abstraction.skip_labels),
            "pairs": len(tasks) + len(refused),
            "start": "rest at the source centre; pairs leaving the initial region also from the robot's initial "
                     "state (both must succeed, the longer duration is kept)",
        },
        "generator": {"tubeplan": __version__},
        "stats": dict(run_stats, cache_hits=cached,
                      solves=len(solve_ms), median_solve_ms=round(float(np.median(solve_ms)), 4) if solve_ms else None,
                      max_solve_ms=round(float(np.max(solve_ms)), 4) if solve_ms else None,
                      solver_fallbacks=sum(int(o.stats.get("solver_fallbacks", 0) or 0) for o in outcomes.values()
                                           if isinstance(o.stats, dict))),
    }


def write_wts(document: dict, path) -> None:
    """Write the WTS document atomically (``-``: stdout), deterministic apart from ``stats``."""
    write_text_atomic(path, dumps(document))


def check_errors_summary(report) -> str:
    """Why ``check`` refuses a mission, in one line: the number of errors and the first one."""
    first = report.errors[0]
    where = f"{first.path}: " if first.path else ""
    return f"{len(report.errors)} error(s) make the mission infeasible; first: {where}{first.message}"


def abstract_file(mission_path, output="-", *, workers: Optional[int] = None, scheduler: Optional[str] = None,
                  cache_dir=None, pairs: Optional[str] = None, progress: bool = False) -> dict:
    """``tubeplan abstract``: load and check the mission, simulate its pairs, write the WTS.

    Raises :class:`~tubeplan.errors.MissionError` for a malformed mission (exit 2) and
    :class:`InfeasibleError` when ``check`` finds errors (exit 1).
    """
    from tubeplan.check import check_mission
    from tubeplan.mission import load_mission

    only = parse_pairs(pairs) if pairs else None
    mission = load_mission(mission_path)
    ensure_writable(output)
    report = check_mission(mission)
    if report.errors:
        raise InfeasibleError(f"{mission.source or 'mission'}: {check_errors_summary(report)} "
                              "(run `tubeplan check` for all)")
    document = abstract_mission(mission, report.tube, workers=workers, scheduler=scheduler, cache_dir=cache_dir,
                                pairs=only, progress=progress)
    write_wts(document, output)
    return document
