"""``tubeplan abstract``: the WTS of a mission from closed-loop simulations of every pair (docs/formats.md).

Every ordered pair of regions is simulated with :func:`tubeplan.control.closedloop.simulate_transition`
(plus a stay self-loop per holdable region when ``abstraction.dwell`` is set; minus the pairs that
touch a region carrying one of ``abstraction.skip_labels``). A pair starts at rest at the source
region's centre. A pair leaving the *initial* region is simulated from the robot's real initial
state as well (when it differs from rest at the centre): the run starts there, and later visits come
in near rest at the centre, so the transition is kept only when both starts succeed, with the longer
duration.

Which pairs, from which starts and under which cache key, is :mod:`tubeplan.stages.pairs`'s. The
pairs run in parallel, in local worker processes or on an existing Dask distributed cluster
(:mod:`tubeplan.stages.simulate`), and with a cache folder each finished pair is kept in the pair
cache (:mod:`tubeplan.stages.paircache`), so that an edit recomputes only the pairs it affects and
an interrupted run keeps what it finished. More pairs to simulate than ``max_pairs`` are refused
before any simulation.

The WTS is the same file for the same mission: keys sorted, transitions sorted by (source, target),
everything that varies between runs (timings, cache hits) under ``stats``.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
import time
from fractions import Fraction
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from tubeplan import __version__
from tubeplan.control.dynamics import HOLD_TOLERANCE
from tubeplan.control.missioncontext import MissionContext, build_context
from tubeplan.control.motionbounds import chord_deviation
from tubeplan.control.tube import Tube
from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import InfeasibleError, InputError
from tubeplan.core.outputs import ensure_writable, write_text_atomic
from tubeplan.core.tolerances import steps_covering, steps_within
from tubeplan.model.formats import dumps, sha256_text
from tubeplan.model.mission import Mission
from tubeplan.model.provenance import decision_hash
from tubeplan.model.wts import TRAJECTORY_DECIMALS, WTS, State, Transition
from tubeplan.stages.paircache import PairCache, recheck
from tubeplan.stages.pairs import AbstractOptions, PairOutcome, parse_pairs, plan_pairs
from tubeplan.stages.simulate import CONNECT_TIMEOUT, STALL_TIMEOUT, Estimate, run_dask, run_local, run_pair

__all__ = ["abstract_mission", "write_wts", "abstract_file", "path_deviation", "MAX_PAIRS"]

log = logging.getLogger(__name__)

#: Most pairs one run simulates (``--max-pairs``): 200 regions make 39,800 pairs, hours of work.
MAX_PAIRS = 10_000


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
        How the closed loops are computed (solver, compile, loop settings), and whether every
        accepted transition keeps its nominal trajectory (``trajectories``, docs/formats.md).
    progress : bool
        Show a progress bar on stderr.
    on_outcome : callable, optional
        Called with each pair's outcome as it finishes.
    max_pairs : int
        More pairs to simulate than this (cached ones not counted) raise :class:`InputError`
        before any simulation.
    connect_timeout, stall_timeout : float
        Seconds after which a scheduler that does not answer, or a cluster that finishes no
        pair, ends the run with :class:`~tubeplan.core.errors.ClusterError` (finished pairs stay in the cache).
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
    cache = PairCache(cache_dir)
    outcomes: dict = {}
    todo = []
    max_steps = steps_within(mission.nmpc.max_transition_time, ctx.h)
    if mission.abstraction.dwell is not None:
        max_steps = max(max_steps, steps_covering(mission.abstraction.dwell, ctx.h))
    for task in tasks:
        hit = cache.get(task, ctx.h, max_steps, mission.n)
        if hit is not None:
            outcomes[(task.source, task.target)] = recheck(ctx, task, hit)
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
    estimate = Estimate(say, len(todo), len(tasks) - len(todo),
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
            run_dask(scheduler, mission, tube, ctx.settings, todo, done, connect_timeout=connect_timeout,
                      stall_timeout=stall_timeout, estimate=estimate, cached=cache.folder is not None)
        elif n_workers <= 1 or len(todo) == 1:
            for task in todo:
                done(run_pair(ctx, task))
        else:
            run_local(n_workers, mission, tube, ctx.settings, todo, done)
    finally:
        if bar is not None:
            bar.close()
    ctx.finish_compile()  # the compiled solver is in the cache for the next run
    wall = time.perf_counter() - t_start
    return _wts(mission, tube, ctx, tasks, refused, outcomes, options.trajectories, {
        "wall_s": round(wall, 3), "pairs": len(tasks), "simulated": len(todo),
        "cached": len(tasks) - len(todo), "cache_invalid": len(cache.invalid),
        "workers": None if scheduler else n_workers,
        "scheduler": scheduler, "compiled_solver": ctx.solver.compiled,
    })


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


# ---------------------------------------------------------------------------------------------
# the WTS


def path_deviation(ctx: MissionContext) -> Optional[float]:
    """How far the continuous nominal path may lie from the segment between two written samples.

    At each time between two consecutive sampling times, the nominal position is within
    ``accel h^2 / 8`` of the linear interpolation of the computed samples (the chord deviation of
    :mod:`tubeplan.control.motionbounds`, valid where the acceptance criterion has shown the path
    stays in the motion bounds' domain), and the samples as written are each within ``sqrt(n)
    10^-TRAJECTORY_DECIMALS`` of the computed ones; the sum, rounded up. None (no bound) with
    ``nominal_reset`` (the nominal is reset to the real state, so it jumps at sampling times) or
    without finite motion bounds.
    """
    criterion = ctx.criterion
    if ctx.mission.nmpc.nominal_reset or criterion is None or not criterion.finite:
        return None
    rounding = math.sqrt(ctx.mission.n) * 10.0 ** -TRAJECTORY_DECIMALS
    return float(np.nextafter(float(chord_deviation(criterion.accel, ctx.h)) + rounding, math.inf))


def _wts(mission: Mission, tube: Tube, ctx: MissionContext, tasks, refused, outcomes: dict, trajectories: bool,
         run_stats: dict) -> WTS:
    transitions, rejected = [], []
    deviation = path_deviation(ctx) if trajectories else None
    for o in list(outcomes.values()) + list(refused):
        if o.accepted:
            trajectory = o.trajectory(ctx.step, ctx.substeps, tube.e_radius, deviation) if trajectories else None
            transitions.append(Transition(o.source, o.target, Fraction(o.duration), o.stats, trajectory))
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
    """Write ``wts`` atomically (``-``: stdout), deterministic apart from ``stats``; return it with its sha256.

    A transition's trajectory is written with each of its lists on one line.
    """
    text = dumps(wts.to_dict(), inline=("trajectory",))
    write_text_atomic(path, text)
    return dataclasses.replace(wts, sha256=sha256_text(text))


def abstract_file(mission_path, output="-", *, workers: Optional[int] = None, scheduler: Optional[str] = None,
                  cache_dir=None, pairs: Optional[str] = None, progress: bool = False, max_pairs: int = MAX_PAIRS,
                  connect_timeout: float = CONNECT_TIMEOUT, stall_timeout: float = STALL_TIMEOUT,
                  say: Optional[Callable[[str], None]] = None, trajectories: bool = False) -> WTS:
    """``tubeplan abstract``: load and check the mission, simulate its pairs, write the WTS.

    ``trajectories`` keeps every accepted transition's nominal trajectory and tube radius
    (:attr:`AbstractOptions.trajectories`).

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
                                stall_timeout=stall_timeout, say=say,
                                options=AbstractOptions(trajectories=trajectories))
    return write_wts(wts, output)
