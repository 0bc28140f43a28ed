"""``tubeplan abstract``: the WTS of a mission from closed-loop simulations of every pair (docs/formats.md).

Every ordered pair of regions is simulated with :func:`tubeplan.control.closedloop.simulate_transition`
(plus a stay self-loop per holdable region when ``abstraction.dwell`` is set; minus the pairs that
touch a region carrying one of ``abstraction.skip_labels``). A pair starts at rest at the source
region's centre. A pair leaving the *initial* region is simulated from the robot's real initial
state as well (when it differs from rest at the centre): the run starts there, and later visits come
in near rest at the centre, so the transition is kept only when both starts succeed, with the longer
duration.

Pairs run in parallel: in local worker processes (each builds the FHOCP solver once, in its
initializer, and ends as soon as its parent does, even after a ``kill -9``) or on an existing Dask
distributed cluster (each thread of a worker builds its own solver; a scheduler that does not answer
within the connect timeout, or a cluster that finishes no pair within the stall timeout, ends the
run with :class:`ClusterError`). More pairs to simulate than ``max_pairs`` are refused before any
simulation. With a cache folder, each finished pair is
written at once to its own JSON file named by the sha256 of everything that decides its result (the
dynamics, bounds, tube, NMPC settings, workspace, robot, the source and target regions, the geometry of
the pair's obstacle regions, the number of regions, every loop and solver setting
(:class:`~tubeplan.model.settings.LoopSettings`), the solver and tubeplan versions), so an edit
recomputes only the pairs it affects and an interrupted run keeps what it finished. A cached result
is re-checked against the current regions outside its obstacle corridor (the stored nominal path,
its ball grown by the tube, must still keep clear of them).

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
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Callable, Optional

import casadi as ca
import numpy as np

from tubeplan import __version__
from tubeplan.control.closedloop import simulate_dwell, simulate_transition
from tubeplan.control.dynamics import HOLD_TOLERANCE
from tubeplan.control.fhocp import INACTIVE
from tubeplan.control.missioncontext import MissionContext, build_context, pair_obstacles
from tubeplan.control.motionbounds import path_region_clearance
from tubeplan.control.tube import Tube
from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import ClusterError, InfeasibleError, InputError
from tubeplan.core.outputs import ensure_writable, write_text_atomic
from tubeplan.core.tempfiles import remove_stale, write_atomic
from tubeplan.core.tolerances import GEOMETRY_TOL, TIME_TOL, steps_covering, steps_within
from tubeplan.model.formats import dumps, sha256_text
from tubeplan.model.mission import Mission
from tubeplan.model.provenance import decision_hash
from tubeplan.model.settings import LoopSettings
from tubeplan.model.wts import WTS, State, Transition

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
    "CACHE_VERSION",
    "ClusterError",
    "WorkerContexts",
    "MAX_PAIRS",
    "CONNECT_TIMEOUT",
    "STALL_TIMEOUT",
]

log = logging.getLogger(__name__)

CACHE_VERSION = 4

#: Most pairs one run simulates (``--max-pairs``): 200 regions make 39,800 pairs, hours of work.
MAX_PAIRS = 10_000
#: Seconds to wait for a Dask scheduler to answer (``--connect-timeout``).
CONNECT_TIMEOUT = 30.0
#: Seconds without a finished pair after which a Dask run gives up (``--stall-timeout``).
STALL_TIMEOUT = 600.0


@dataclass(frozen=True)
class AbstractOptions:
    """How the closed loops are computed: the loop's settings, whole in every pair's cache key.

    ``solver`` and ``compile`` are shorthands for ``loop.solver.backend`` and
    ``loop.solver.compile`` (None: as in ``loop``; a backend of None is the mission's
    ``nmpc.solver``).
    """

    solver: Optional[str] = None
    compile: Optional[bool] = None
    loop: LoopSettings = LoopSettings()

    def settings(self) -> LoopSettings:
        """The :class:`LoopSettings` of the closed loops, the shorthands folded in."""
        changes = {k: v for k, v in (("backend", self.solver), ("compile", self.compile)) if v is not None}
        return self.loop.with_solver(**changes) if changes else self.loop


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
    duration: Optional[Fraction]
    stats: dict
    key: str
    trajectories: tuple = ()  # per start: list of nominal positions at the substeps
    cached: bool = False
    solve_ms: tuple = ()  # every FHOCP solve time of this run (not cached, not written)
    wall_s: float = 0.0  # how long the simulation took (not cached, not written)

    def to_cache(self) -> Optional[dict]:
        """The cache entry; None for an accepted pair whose path is not finite (never cached).

        JSON has no NaN or infinity: statistics that are not finite are kept as null, and a
        rejected pair (which nothing reuses but its reason) keeps only finite paths.
        """
        trajectories = [list(map(list, t)) for t in self.trajectories]
        finite = [all(math.isfinite(x) for p in t for x in p) for t in trajectories]
        if not all(finite):
            if self.accepted:
                return None
            trajectories = [t for t, ok in zip(trajectories, finite) if ok]
        entry = {"version": CACHE_VERSION, "key": self.key, "source": self.source, "target": self.target,
                 "accepted": self.accepted, "reason": self.reason,
                 "duration": None if self.duration is None else decimal_number(self.duration),
                 "stats": _json_safe(self.stats), "trajectories": trajectories}
        entry["checksum"] = _checksum(entry)
        return entry

    @classmethod
    def from_cache(cls, data: dict) -> "PairOutcome":
        duration = None if data["duration"] is None else Fraction(repr(data["duration"]))  # checked: on the grid
        return cls(data["source"], data["target"], bool(data["accepted"]), data["reason"], duration,
                   dict(data["stats"]), data["key"], tuple(tuple(map(tuple, t)) for t in data["trajectories"]),
                   cached=True)


# ---------------------------------------------------------------------------------------------
# which pairs


def parse_pairs(text: str) -> list:
    """``"A:B,C:D"`` -> ``[("A", "B"), ("C", "D")]``; malformed text raises :class:`InputError`."""
    if not text.strip():
        raise InputError("`pairs` is empty: give SOURCE:TARGET pairs separated by commas, or leave the option out "
                         "for every pair")
    out = []
    for i, item in enumerate(t.strip() for t in text.split(",")):
        parts = item.split(":")
        if len(parts) != 2 or not all(p.strip() for p in parts):
            raise InputError(f"`pairs`: item {i + 1} {item!r} is not SOURCE:TARGET")
        out.append((parts[0].strip(), parts[1].strip()))
    return out


def _rest(mission: Mission, region_id: str) -> tuple:
    return tuple(float(x) for x in mission.region(region_id).center) + (0.0,) * mission.n


def _starts(mission: Mission, source: str) -> tuple:
    rest = _rest(mission, source)
    if source != mission.initial_region:
        return (("rest", rest),)
    initial = tuple(float(x) for x in mission.robot.initial_position + mission.robot.initial_velocity)
    if np.allclose(initial, rest, rtol=0, atol=GEOMETRY_TOL):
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
                    raise InputError(f"`pairs`: no region has id {rid!r}")
            if s == t and dwell is None:
                raise InputError(f"`pairs`: {s}:{t} is a stay loop, but abstraction.dwell is not set")
        wanted = list(dict.fromkeys(only))
    else:
        wanted = [(s, t) for s in ids for t in ids if s != t]
        if dwell is not None:
            wanted += [(s, s) for s in ids]
    tasks, refused = [], []
    for s, t in wanted:
        if mission.skipped(s) or mission.skipped(t):
            continue
        if s == t and not holdable.get(s, False):
            refused.append(PairOutcome(s, t, False, f"{s} cannot be held at rest with the tightened input set "
                                       "(no stay loop)", None, {}, ""))
            continue
        obstacles = pair_obstacles(mission, tube, s, t, options.settings().corridor)
        task = PairTask(s, t, _starts(mission, s), obstacles, dwell if s == t else None)
        tasks.append(dataclasses.replace(task, key=pair_key(mission, tube, task, options)))
    return tuple(tasks), tuple(refused)


def pair_key(mission: Mission, tube: Tube, task: PairTask, options: AbstractOptions) -> str:
    """sha256 of everything that decides the result of ``task`` (not of the whole mission file).

    The mission's part that matters to the pair, the tube, every field of the loop's
    :class:`~tubeplan.model.settings.LoopSettings` (solver options and compiler flags included), the
    tolerances of the loop's tests, and the versions.

    Parameters
    ----------
    mission, tube : Mission, Tube
    task : PairTask
    options : AbstractOptions

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    def region(rid):
        r = mission.region(rid)
        return {"center": list(r.center), "radius": r.radius}

    ids = set(task.obstacles)
    content = {
        "cache": CACHE_VERSION, "tubeplan": __version__, "casadi": ca.__version__,  # type: ignore[attr-defined]  # missing from casadi's type information
        "dynamics": dataclasses.asdict(mission.dynamics),
        "workspace": dataclasses.asdict(mission.workspace), "robot_radius": mission.robot.radius,
        "velocity": dataclasses.asdict(mission.velocity), "input": dataclasses.asdict(mission.input),
        "tube": {"mode": tube.mode, "gain": tube.gain, "e_radius": tube.e_radius, "v_radius": tube.v_radius,
                 "tightening": tube.tightening, "metric": tube.metric, "level": tube.level},
        "nmpc": dataclasses.asdict(mission.nmpc),
        "settings": options.settings().resolved(mission.nmpc.solver).to_dict(),
        "tolerances": {"geometry": GEOMETRY_TOL, "time": TIME_TOL, "inactive_slot": INACTIVE},
        "regions": len(mission.regions),
        "source": region(task.source), "target": region(task.target),
        # obstacle geometry in mission order (the order of the constraints in the FHOCP)
        "obstacles": [region(r.id) for r in mission.regions if r.id in ids],
        "starts": [list(s) for _, s in task.starts], "dwell": task.dwell,
    }
    text = json.dumps(content, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()


# ---------------------------------------------------------------------------------------------
# one pair


def run_pair(ctx: MissionContext, task: PairTask) -> PairOutcome:
    """Simulate ``task`` from each of its starts; accepted only when every start is.

    A numerical failure inside the simulation rejects the pair with the error as its reason.
    """
    t0 = time.perf_counter()
    try:
        outcome = _run_pair(ctx, task)
    except (RuntimeError, ValueError, ArithmeticError) as exc:
        log.warning("%s -> %s: simulation failed: %s", task.source, task.target, exc)
        outcome = PairOutcome(task.source, task.target, False, f"simulation failed: {str(exc).splitlines()[0]}",
                              None, {}, task.key)
    return dataclasses.replace(outcome, wall_s=time.perf_counter() - t0)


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
        stats["solves"] = sum(r.solving.solves for _, r in results)
        stats["solver_fallbacks"] = sum(r.solving.fallbacks for _, r in results)
    stats["duration_by_start"] = {label: None if r.duration is None else decimal_number(r.duration)
                                  for label, r in results} if several else None
    trajectories = tuple(tuple(tuple(float(x) for x in p) for p in r.nominal[:, :r.nominal.shape[1] // 2])
                         for _, r in results)
    solve_ms = tuple(ms for _, r in results for ms in r.solving.solve_ms)
    return PairOutcome(task.source, task.target, accepted, reason, duration, stats, task.key, trajectories,
                       solve_ms=solve_ms)


def _recheck(ctx: MissionContext, task: PairTask, outcome: PairOutcome) -> PairOutcome:
    """A cached outcome against the current regions outside the pair's obstacle corridor.

    Their geometry is not part of the key; the stored nominal path, its ball grown by the tube,
    must still keep clear of them along the continuous path (the acceptance criterion of
    :mod:`tubeplan.control.criterion`), otherwise the pair is rejected exactly as a fresh simulation would
    reject it.
    """
    if not outcome.accepted or ctx.criterion is None:
        return outcome
    mission, criterion = ctx.mission, ctx.criterion
    outside = np.array([j for j, r in enumerate(mission.regions) if r.id not in (task.source, task.target)
                        and r.id not in task.obstacles], int)
    dt = ctx.h / ctx.substeps
    for (label, _), traj in zip(task.starts, outcome.trajectories):
        gaps = path_region_clearance(np.asarray(traj, float).reshape(-1, mission.n), dt, criterion.accel,
                                     criterion.centers[outside], criterion.radii[outside], criterion.grown)
        if gaps.size and gaps.min() < -GEOMETRY_TOL:
            row, col = (int(x) for x in np.unravel_index(int(np.argmin(gaps)), gaps.shape))
            hit = mission.regions[int(outside[col])].id
            why = (f"the nominal path, its ball grown by the tube (r + e = {criterion.grown:.4g}), comes "
                   f"{-float(gaps.min()):.3g} into region {hit} (outside the FHOCP's obstacle corridor) at "
                   f"t = {(row + 0.5) * dt:.2f} s: give the route more room (move {hit} or shrink it)")
            return dataclasses.replace(outcome, accepted=False, reason=_from_start(task, label, why), duration=None)
    return outcome


# ---------------------------------------------------------------------------------------------
# workers

class WorkerContexts:
    """The mission contexts of one worker process: one per thread, rebuilt when the mission changes.

    A FHOCP backend has memory, so each thread (of a Dask worker) keeps its own; threads build
    theirs one at a time. A local worker process builds its context once, in its initializer.
    """

    def __init__(self):
        self._local = threading.local()
        self._lock = threading.Lock()
        self.prepared: Optional[tuple] = None  # (mission, tube, settings) of a local worker

    def get(self, mission: Mission, tube: Tube, settings: LoopSettings) -> MissionContext:
        """This thread's context for ``mission``, built on first need.

        Parameters
        ----------
        mission, tube : Mission, Tube
        settings : LoopSettings

        Returns
        -------
        MissionContext
        """
        key = (mission.sha256, tube, settings)  # the tube is an argument, not read from the mission file
        if getattr(self._local, "key", None) != key:
            with self._lock:
                self._local.ctx = build_context(mission, tube, settings=settings)
            self._local.key = key
        return self._local.ctx


#: The contexts of this process when it is a worker (the pool calls module functions, which find them here).
_CONTEXTS = WorkerContexts()

#: Seconds between two looks of a local worker at its parent, where no parent-death signal exists.
PARENT_POLL = 0.5


def _die_with(parent: int) -> None:
    """End this worker process as soon as its parent ``parent`` is gone, even after a ``kill -9``.

    On Linux the kernel sends SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)``); elsewhere,
    and as a second line, a daemon thread looks at the parent pid (an orphan is adopted by another
    process). A worker has nothing to save: the parent writes the pair cache.
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the request above
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(PARENT_POLL)
        os._exit(1)

    threading.Thread(target=watch, name="tubeplan-parent-watch", daemon=True).start()


def _worker_init(parent: int, mission: Mission, tube: Tube, settings: LoopSettings) -> None:
    _die_with(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    _CONTEXTS.prepared = (mission, tube, settings)
    _CONTEXTS.get(mission, tube, settings)


def _worker_run(task: PairTask) -> PairOutcome:
    prepared = _CONTEXTS.prepared
    if prepared is None:
        raise RuntimeError("a worker process ran a pair before its initializer")
    return run_pair(_CONTEXTS.get(*prepared), task)


def _dask_run(mission: Mission, tube: Tube, settings: LoopSettings, task: PairTask) -> PairOutcome:
    """One pair on a Dask worker; each of the worker's threads keeps its own mission context."""
    return run_pair(_CONTEXTS.get(mission, tube, settings), task)


# ---------------------------------------------------------------------------------------------
# cache


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def _json_safe(value):
    """``value`` with every float that is not finite replaced by None (JSON's null)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _checksum(entry: dict) -> str:
    """sha256 of a cache entry's content without its checksum (canonical JSON)."""
    body = {k: v for k, v in entry.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=False).encode()).hexdigest()


def cache_entry_problem(data, task: PairTask, h: float, max_steps: int, n: int) -> Optional[str]:
    """Why a cache entry cannot be trusted for ``task``, or None when it can.

    Checked: the schema and every type, the version, its own key, the pair's ids, a duration that is
    a finite positive multiple of ``h`` within the loop's step limit (null exactly when rejected),
    trajectories of finite ``n``-vectors, one per start, and the checksum of the whole content.
    """
    if not isinstance(data, dict):
        return "not a JSON object"
    fields = {"version", "key", "source", "target", "accepted", "reason", "duration", "stats", "trajectories",
              "checksum"}
    if set(data) != fields:
        return f"keys {sorted(set(data) ^ fields)} missing or unknown"
    if data["version"] != CACHE_VERSION:
        return f"cache version {data['version']!r}, not {CACHE_VERSION}"
    if data["key"] != task.key:
        return "stored under another pair's key"
    if (data["source"], data["target"]) != (task.source, task.target):
        return f"holds the pair {data['source']!r} -> {data['target']!r}"
    if not isinstance(data["accepted"], bool) or not isinstance(data["reason"], str) \
            or not isinstance(data["stats"], dict) or not isinstance(data["checksum"], str):
        return "a field of the wrong type"
    d = data["duration"]
    if data["accepted"]:
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d) or d <= 0:
            return f"duration {d!r} is not a finite positive number"
        steps = Fraction(repr(float(d))) / Fraction(repr(h))  # both exact decimals
        if steps.denominator != 1 or steps > max_steps:
            return f"duration {d!r} is not on the sampling grid within the step limit"
    elif d is not None:
        return "a rejected pair with a duration"
    trajectories = data["trajectories"]
    if not isinstance(trajectories, list) or (data["accepted"] and len(trajectories) != len(task.starts)):
        return "trajectories missing"
    for traj in trajectories:
        if not isinstance(traj, list) or any(not isinstance(p, list) or len(p) != n for p in traj) or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                for p in traj for x in p):
            return "a trajectory that is not a list of finite positions"
    if data["checksum"] != _checksum(data):
        return "its checksum does not match its content"
    return None


class _Cache:
    def __init__(self, folder: Optional[Path]):
        self.folder = Path(folder) if folder is not None else None
        self.invalid: list = []  # (file name, why) of entries found untrustworthy and recomputed
        if self.folder is not None:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise InputError(f"`cache_dir`: cannot create {self.folder}: {exc.strerror}") from None
            remove_stale(self.folder)  # temporaries of runs that were killed while writing

    def get(self, task: PairTask, h: float, max_steps: int, n: int) -> Optional[PairOutcome]:
        """The cached outcome of ``task``; None when absent or untrustworthy (then noted in ``invalid``)."""
        if self.folder is None:
            return None
        path = self.folder / f"{task.key}.json"
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as exc:
            self.invalid.append((path.name, f"unreadable ({exc})"))
            return None
        try:
            data = json.loads(text, parse_constant=_refuse_constant)
        except (ValueError, RecursionError):
            self.invalid.append((path.name, "not valid JSON"))
            return None
        why = cache_entry_problem(data, task, h, max_steps, n)
        if why is not None:
            self.invalid.append((path.name, why))
            return None
        return PairOutcome.from_cache(data)

    def put(self, outcome: PairOutcome) -> None:
        if self.folder is not None and outcome.key:
            path = self.folder / f"{outcome.key}.json"
            entry = outcome.to_cache()
            if entry is None:
                return
            try:  # through a temporary named after this process (see tubeplan.core.tempfiles)
                write_atomic(path, json.dumps(entry, allow_nan=False))
            except OSError as exc:
                raise InputError(f"`cache_dir`: cannot write {path}: {exc.strerror or exc}") from None


# ---------------------------------------------------------------------------------------------
# all pairs

_TOLD_NO_COMPILER: list = []


def _say_once_without_compiler() -> None:
    """Warn, once per process, that no C compiler is on PATH, so the FHOCP solver runs uncompiled."""
    from tubeplan.control.solvercache import have_compiler

    if _TOLD_NO_COMPILER or have_compiler():
        return
    _TOLD_NO_COMPILER.append(True)
    log.warning("no C compiler (gcc or cc) on PATH: the FHOCP solver runs uncompiled, which made the main job "
                "about 1.2 to 1.6 times slower where measured (docs/performance.md); install one (Debian: "
                "apt-get install gcc) and the next run compiles it once and caches it")



def abstract_mission(mission: Mission, tube: Tube, *, workers: Optional[int] = None,
                     scheduler: Optional[str] = None, cache_dir=None, pairs: Optional[list] = None,
                     options: AbstractOptions = AbstractOptions(), progress: bool = False,
                     on_outcome: Optional[Callable] = None, max_pairs: int = MAX_PAIRS,
                     connect_timeout: float = CONNECT_TIMEOUT, stall_timeout: float = STALL_TIMEOUT,
                     say: Optional[Callable[[str], None]] = None) -> WTS:
    """Simulate every pair of ``mission`` and return the weighted transition system.

    Parameters
    ----------
    mission : Mission
        The mission (:func:`tubeplan.load_mission`).
    tube : Tube
        Its tube (``check_mission(mission).tube``).
    workers : int, optional
        Local processes (default: the number of CPUs; 1 runs in this process).
    scheduler : str, optional
        The address of a Dask distributed scheduler (then ``workers`` is ignored).
    cache_dir : str or pathlib.Path, optional
        The pair cache: one file per pair, reused when everything that decides it is unchanged.
    pairs : list of (str, str), optional
        Only these ordered pairs of region ids.
    options : AbstractOptions
        How the closed loops are computed (solver, compile, loop settings).
    progress : bool
        Show a progress bar on stderr.
    on_outcome : callable, optional
        Called with each pair's outcome as it finishes.
    max_pairs : int
        More pairs to simulate than this (cached ones not counted) raise :class:`InputError`
        before any simulation.
    connect_timeout, stall_timeout : float
        Seconds after which a scheduler that does not answer, or a cluster that finishes no
        pair, ends the run with :class:`ClusterError` (finished pairs stay in the cache).
    say : callable, optional
        Receives, once the first pair is simulated, a line with the number of pairs and an
        estimate of the time they take.

    Returns
    -------
    WTS
        The states (regions), transitions with their durations and per-pair statistics, the
        rejected pairs with their reasons, and how it was made; ``to_dict()`` is its file's content.
    """
    if workers is not None and workers < 1:
        raise InputError(f"`workers` must be at least 1, got {workers}")
    if max_pairs < 1:
        raise InputError(f"`max_pairs` must be at least 1, got {max_pairs}")
    for option, value in (("`connect_timeout`", connect_timeout), ("`stall_timeout`", stall_timeout)):
        if not value > 0:
            raise InputError(f"{option} must be positive, got {value:g}")
    if pairs is None:  # planning 39,800 pairs alone takes a minute: refuse at once what is surely too many
        least = _least_to_simulate(mission, cache_dir)
        if least > max_pairs:
            raise InputError(f"{least} pairs to simulate, more than `max_pairs` {max_pairs}; choose pairs with "
                             "`pairs` or raise `max_pairs`")
    t_start = time.perf_counter()
    settings = options.settings()
    if settings.solver.compile and settings.solver.backend != "ipopt":
        _say_once_without_compiler()
    ctx = build_context(mission, tube, settings=settings, background_compile=True)  # compiles while pairs run
    holdable = {rid: res < HOLD_TOLERANCE for rid, (_, res) in ctx.hold.items()}
    tasks, refused = plan_pairs(mission, tube, holdable, options, pairs)
    cache = _Cache(cache_dir)
    outcomes: dict = {}
    todo = []
    max_steps = steps_within(mission.nmpc.max_transition_time, ctx.h)
    if mission.abstraction.dwell is not None:
        max_steps = max(max_steps, steps_covering(mission.abstraction.dwell, ctx.h))
    for task in tasks:
        hit = cache.get(task, ctx.h, max_steps, mission.n)
        if hit is not None:
            outcomes[(task.source, task.target)] = _recheck(ctx, task, hit)
        else:
            todo.append(task)
    if cache.invalid:
        name, why = cache.invalid[0]
        more = f" (and {len(cache.invalid) - 1} more)" if len(cache.invalid) > 1 else ""
        log.warning("warning: %d pair cache entr%s could not be trusted and will be recomputed: %s: %s%s",
                    len(cache.invalid), "y" if len(cache.invalid) == 1 else "ies", name, why, more)
    log.info("%d pairs: %d cached, %d to simulate", len(tasks), len(tasks) - len(todo), len(todo))
    if len(todo) > max_pairs:
        raise InputError(f"{len(todo)} pairs to simulate, more than `max_pairs` {max_pairs}; choose pairs with "
                         "`pairs` or raise `max_pairs`")
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    estimate = _Estimate(say, len(todo), len(tasks) - len(todo),
                         1 if n_workers <= 1 or len(todo) == 1 else min(n_workers, len(todo)))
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
        estimate(outcome, bar)
        if bar is not None:
            bar.update(1)

    try:
        if not todo:
            pass
        elif scheduler is not None:
            _run_dask(scheduler, mission, tube, ctx.settings, todo, done, connect_timeout=connect_timeout,
                      stall_timeout=stall_timeout, estimate=estimate, cached=cache.folder is not None)
        elif n_workers <= 1 or len(todo) == 1:
            for task in todo:
                done(run_pair(ctx, task))
        else:
            _run_local(n_workers, mission, tube, ctx.settings, todo, done)
    finally:
        if bar is not None:
            bar.close()
    ctx.finish_compile()  # the compiled solver is in the cache for the next run
    wall = time.perf_counter() - t_start
    return _wts(mission, tube, ctx, tasks, refused, outcomes, {
        "wall_s": round(wall, 3), "pairs": len(tasks), "simulated": len(todo),
        "cached": len(tasks) - len(todo), "cache_invalid": len(cache.invalid),
        "workers": None if scheduler else n_workers,
        "scheduler": scheduler, "compiled_solver": ctx.solver.compiled,
    })


def _run_local(n_workers, mission, tube, settings, todo, done) -> None:
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = cf.ProcessPoolExecutor(max_workers=min(n_workers, len(todo)), mp_context=multiprocessing.get_context(method),
                                  initializer=_worker_init, initargs=(os.getpid(), mission, tube, settings))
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


def _least_to_simulate(mission: Mission, cache_dir) -> int:
    """A lower bound of the pairs an abstraction of every pair simulates, from the mission alone.

    The ordered pairs of distinct regions that are not skipped (stay loops not counted: a region
    that cannot be held has none), less the entries of the pair cache (each may hold one of them).
    """
    kept = sum(not mission.skipped(r.id) for r in mission.regions)
    least = kept * (kept - 1)
    if cache_dir is not None and Path(cache_dir).is_dir():
        least -= sum(1 for _ in Path(cache_dir).glob("*.json"))
    return max(least, 0)


class _Estimate:
    """Says, when the first pair has been simulated, how many there are and about how long they take.

    The estimate is the first pair's simulation time times the pairs to simulate, over the workers
    that run them at once: rough (pairs differ, workers share cores), hence "about".
    """

    def __init__(self, say: Optional[Callable[[str], None]], todo: int, cached: int, slots: int):
        self.say, self.todo, self.cached, self.slots = say, todo, cached, slots
        self.said = say is None or todo < 2

    def __call__(self, outcome: PairOutcome, bar=None) -> None:
        if self.said or outcome.cached:
            return
        self.said = True
        if self.say is None:
            return
        slots = max(self.slots, 1)
        seconds = outcome.wall_s * self.todo / slots
        line = (f"abstract: {self.todo} pairs to simulate ({self.cached} from cache); about {_duration(seconds)} "
                f"with {slots} worker{'s' if slots > 1 else ''}")
        if bar is None:
            self.say(line)
        else:
            with bar.external_write_mode(file=sys.stderr):
                self.say(line)


def _duration(seconds: float) -> str:
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _check_address(address: str) -> None:
    """A malformed ``--scheduler`` address raises InputError before any connection.

    Checked here because ``Client()`` on such an address fails and then hangs 20 s on exit.
    """
    from distributed.comm import get_address_host_port, parse_address
    from distributed.comm.registry import get_backend

    try:
        scheme = parse_address(address)[0]
        get_backend(scheme)
        if scheme in ("tcp", "tls"):
            get_address_host_port(address)
    except ValueError as exc:
        raise InputError(f"`scheduler`: {exc} (expected tcp://HOST:PORT)") from None


def _probe(address: str, timeout: float) -> None:
    """Connect to the scheduler once and read its greeting, all within ``timeout`` seconds.

    ``Client()`` waits forever for the greeting of a server that accepts connections and never
    answers; this probe runs in a thread of its own (with its own event loop) and gives up in time.
    """
    import asyncio

    from distributed.comm import connect
    from distributed.security import Security

    failure: list = []
    arguments = Security().get_connection_args("client")  # TLS settings of the Dask configuration, as Client's

    async def attempt():
        comm = await asyncio.wait_for(connect(address, timeout=timeout, **arguments), timeout)
        await comm.close()

    def run():
        try:
            asyncio.run(attempt())
        except BaseException as exc:  # noqa: BLE001 - reported by the caller
            failure.append(exc)

    thread = threading.Thread(target=run, name="tubeplan-scheduler-probe", daemon=True)
    thread.start()
    thread.join(timeout + 5)
    if thread.is_alive() or (failure and isinstance(failure[0], asyncio.TimeoutError)):
        raise InputError(f"`scheduler`: {address} did not answer within {timeout:g} s (`connect_timeout`)")
    if failure:
        raise InputError(f"`scheduler`: cannot connect to {address}: {_first_line(failure[0])}")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _run_dask(address, mission, tube, settings, todo, done, *, connect_timeout: float, stall_timeout: float,
              estimate: _Estimate, cached: bool) -> None:
    try:
        from distributed import Client
    except ModuleNotFoundError:
        raise InputError("`scheduler` needs Dask distributed: pip install 'tubeplan[dask]'") from None
    _check_address(address)
    _probe(address, connect_timeout)
    # Ctrl-C is held back during the client's own calls, which are bounded by a timeout: interrupted,
    # a call can leave the client unable to close (then it waits a minute at exit) or make Dask
    # print a traceback of its own. It is taken while the pairs are awaited.
    try:
        with deferred_sigint():
            client = Client(address, timeout=connect_timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"`scheduler`: cannot connect to {address}: {_first_line(exc)}") from None
    futures = []
    try:
        finished: queue.Queue = queue.Queue()
        with deferred_sigint():
            estimate.slots = _threads(client, connect_timeout) or estimate.slots
            futures = [client.submit(_dask_run, mission, tube, settings, task, pure=False) for task in todo]
            for fut in futures:
                fut.add_done_callback(finished.put)
        for count in range(len(futures)):
            try:
                fut = finished.get(timeout=stall_timeout)
                with deferred_sigint():  # the future is done: its result comes at once
                    outcome = fut.result(timeout=stall_timeout)
            except (queue.Empty, TimeoutError):
                raise ClusterError(_stalled(client, stall_timeout, count, len(futures), cached)) from None
            except Exception as exc:  # noqa: BLE001 - a task that failed or a lost scheduler
                kept = _kept(cached, count)
                if isinstance(exc, cf.CancelledError):
                    raise ClusterError(f"`scheduler`: lost the connection to the scheduler; {count} of "
                                       f"{len(futures)} pairs finished{kept}") from None
                raise ClusterError(f"`scheduler`: a pair failed on the cluster ({_first_line(exc)}); {count} of "
                                   f"{len(futures)} pairs finished{kept}") from None
            done(outcome)
    except BaseException:
        try:
            with deferred_sigint():
                client.cancel(futures)
        except Exception:  # noqa: BLE001 - best effort while stopping
            pass
        raise
    finally:
        try:
            with deferred_sigint():
                client.close(timeout=min(connect_timeout, 10))
        except Exception:  # noqa: BLE001 - the scheduler may be gone
            pass


def _threads(client, timeout: float) -> Optional[int]:
    """Worker threads of the cluster now (None when the scheduler does not say)."""
    try:
        return int(sum(client.nthreads(callback_timeout=min(timeout, 10)).values()))
    except Exception:  # noqa: BLE001 - only for the estimate and the messages
        return None


def _kept(cached: bool, finished: int) -> str:
    if not finished:
        return ""
    return " (kept in the pair cache)" if cached else " (not kept: no pair cache)"


def _stalled(client, stall_timeout: float, finished: int, total: int, cached: bool) -> str:
    threads = _threads(client, 5)
    why = ("the scheduler does not answer" if threads is None else "the cluster has no workers" if threads == 0
           else f"the cluster has {threads} worker threads")
    return (f"`scheduler`: no pair finished in {stall_timeout:g} s (`stall_timeout`); {why}; "
            f"{finished} of {total} pairs finished{_kept(cached, finished)}")


# ---------------------------------------------------------------------------------------------
# the WTS


def _wts(mission: Mission, tube: Tube, ctx: MissionContext, tasks, refused, outcomes: dict, run_stats: dict) -> WTS:
    transitions, rejected = [], []
    for o in list(outcomes.values()) + list(refused):
        if o.accepted:
            transitions.append(Transition(o.source, o.target, Fraction(o.duration), o.stats))
        else:
            rejected.append({"source": o.source, "target": o.target, "reason": o.reason})
    transitions.sort(key=lambda t: (t.source, t.target))
    rejected.sort(key=lambda t: (t["source"], t["target"]))
    cached = sum(o.cached for o in outcomes.values())
    solve_ms = [ms for o in outcomes.values() for ms in o.solve_ms]
    nm = mission.nmpc
    P_doc = ctx.P_label if nm.P == "auto" else [list(row) for row in nm.P]
    return WTS(
        states=tuple(State(r.id, frozenset(r.labels), tuple(r.center), r.radius) for r in mission.regions),
        initial=(mission.initial_region,),
        transitions=tuple(transitions),
        rejected=tuple(rejected),
        mission={"name": mission.name, "sha256": mission.sha256, "specification": mission.specification,
                 "decision": decision_hash(mission, tube),
                 **({"time_margin": decimal_number(mission.time_margin)} if mission.time_margin else {})},
        tube=tube.to_dict(),
        nmpc={
            "sampling_time": nm.sampling_time, "horizon": nm.horizon, "terminal": nm.terminal,
            "terminal_epsilon": nm.terminal_epsilon,
            "terminal_penalty": ctx.settings.terminal_penalty if nm.terminal == "soft" else None,
            "P": P_doc, "nominal_reset": nm.nominal_reset, "max_transition_time": nm.max_transition_time,
            "stage_cost": "h (|xi|_Q^2 + |u - u_hold(target)|_R^2), RK4 multiple shooting",
            "solver": ctx.settings.solver.backend, "substeps": ctx.substeps,
            "obstacle_corridor": ctx.settings.corridor,
            "obstacle_slots": ctx.ocp.n_slots,
        },
        abstraction={
            "dwell": mission.abstraction.dwell, "skip_labels": list(mission.abstraction.skip_labels),
            "pairs": len(tasks) + len(refused),
            "start": "rest at the source centre; pairs leaving the initial region also from the robot's initial "
                     "state (both must succeed, the longer duration is kept)",
        },
        generator={"tubeplan": __version__},
        stats=dict(run_stats, cache_hits=cached,
                      solves=len(solve_ms), median_solve_ms=round(float(np.median(solve_ms)), 4) if solve_ms else None,
                      max_solve_ms=round(float(np.max(solve_ms)), 4) if solve_ms else None,
                      solver_fallbacks=sum(int(o.stats.get("solver_fallbacks", 0) or 0) for o in outcomes.values()
                                           if isinstance(o.stats, dict))),
    )


def write_wts(wts: WTS, path) -> WTS:
    """Write ``wts`` atomically (``-``: stdout), deterministic apart from ``stats``; return it with its sha256."""
    text = dumps(wts.to_dict())
    write_text_atomic(path, text)
    return dataclasses.replace(wts, sha256=sha256_text(text))


def abstract_file(mission_path, output="-", *, workers: Optional[int] = None, scheduler: Optional[str] = None,
                  cache_dir=None, pairs: Optional[str] = None, progress: bool = False, max_pairs: int = MAX_PAIRS,
                  connect_timeout: float = CONNECT_TIMEOUT, stall_timeout: float = STALL_TIMEOUT,
                  say: Optional[Callable[[str], None]] = None) -> WTS:
    """``tubeplan abstract``: load and check the mission, simulate its pairs, write the WTS.

    Raises :class:`~tubeplan.core.errors.MissionError` for a malformed mission (exit 2) and
    :class:`InfeasibleError` when ``check`` finds errors (exit 1).
    """
    from tubeplan.model.missionfile import load_mission
    from tubeplan.stages.check import check_mission
    from tubeplan.stages.checkreport import check_errors_summary

    only = parse_pairs(pairs) if pairs is not None else None
    mission = load_mission(mission_path)
    ensure_writable(output)
    report = check_mission(mission)
    if report.errors:
        raise InfeasibleError(f"{mission.source or 'mission'}: {check_errors_summary(report)} "
                              "(run `tubeplan check` for all)")
    wts = abstract_mission(mission, report.tube, workers=workers, scheduler=scheduler, cache_dir=cache_dir,
                                pairs=only, progress=progress, max_pairs=max_pairs, connect_timeout=connect_timeout,
                                stall_timeout=stall_timeout, say=say)
    return write_wts(wts, output)
