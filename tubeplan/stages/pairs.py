"""The pairs of an abstraction: which are simulated, from which starts, under which cache key, and their outcomes.

A pair's key (:func:`pair_key`) is the sha256 of everything that decides its result: the dynamics,
bounds, tube, NMPC settings, workspace, robot, the source and target regions, the geometry of the
pair's obstacle regions, the number of regions, every loop and solver setting
(:class:`~tubeplan.model.settings.LoopSettings`), the solver and tubeplan versions; not the
mission file as a whole, nor whether the WTS keeps trajectories (which decides no result). A
:class:`PairOutcome` is what the WTS keeps of a pair (:meth:`PairOutcome.trajectory` its nominal
trajectory), and :meth:`PairOutcome.to_cache` its entry in the pair cache
(:mod:`tubeplan.stages.paircache`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Optional

import casadi as ca
import numpy as np

from tubeplan import __version__
from tubeplan.control.fhocp import INACTIVE
from tubeplan.control.missioncontext import pair_obstacles
from tubeplan.control.tube import Tube
from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import InputError
from tubeplan.core.tolerances import GEOMETRY_TOL, TIME_TOL
from tubeplan.model.mission import Mission
from tubeplan.model.settings import LoopSettings
from tubeplan.model.wts import Trajectory

__all__ = ["CACHE_VERSION", "AbstractOptions", "PairTask", "PairOutcome", "parse_pairs", "plan_pairs", "pair_key"]

CACHE_VERSION = 4


@dataclass(frozen=True)
class AbstractOptions:
    """How the closed loops are computed: the loop's settings, whole in every pair's cache key.

    ``solver`` and ``compile`` are shorthands for ``loop.solver.backend`` and
    ``loop.solver.compile`` (None: as in ``loop``; a backend of None is the mission's
    ``nmpc.solver``). ``trajectories`` keeps every accepted transition's nominal trajectory and
    tube radius in the WTS; it decides no pair's result, so it is not part of the cache key.
    """

    solver: Optional[str] = None
    compile: Optional[bool] = None
    loop: LoopSettings = LoopSettings()
    trajectories: bool = False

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
    velocities: bool = False  # keep the nominal velocities too (for the WTS's trajectories; not in the key)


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
    velocities: tuple = ()  # per start: the nominal velocities there (accepted pairs whose task asks)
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
        velocities = [list(map(list, t)) for t in self.velocities]
        if not all(finite) or not all(math.isfinite(x) for t in velocities for p in t for x in p):
            if self.accepted:
                return None
            trajectories = [t for t, ok in zip(trajectories, finite) if ok]
        entry = {"version": CACHE_VERSION, "key": self.key, "source": self.source, "target": self.target,
                 "accepted": self.accepted, "reason": self.reason,
                 "duration": None if self.duration is None else decimal_number(self.duration),
                 "stats": _json_safe(self.stats), "trajectories": trajectories}
        if velocities and self.accepted:
            entry["velocities"] = velocities
        entry["checksum"] = entry_checksum(entry)
        return entry

    @classmethod
    def from_cache(cls, data: dict) -> "PairOutcome":
        duration = None if data["duration"] is None else Fraction(repr(data["duration"]))  # checked: on the grid
        return cls(data["source"], data["target"], bool(data["accepted"]), data["reason"], duration,
                   dict(data["stats"]), data["key"], tuple(tuple(map(tuple, t)) for t in data["trajectories"]),
                   tuple(tuple(map(tuple, t)) for t in data.get("velocities", ())), cached=True)

    def trajectory(self, step: Fraction, substeps: int, tube_radius: float,
                   path_deviation: Optional[float]) -> Trajectory:
        """The WTS's trajectory of an accepted pair: its nominal from rest at the source's centre.

        The nominal from the last start (rest at the centre: the one every later visit makes), at
        the sampling times ``0, step, ...`` up to the duration. A start that ends earlier than the
        duration (a pair with two starts keeps the longer) is held at its end, at rest at the
        target's centre, as a plan's replay holds it.
        """
        assert self.accepted and self.duration is not None and self.velocities, "an accepted pair with velocities"
        chi, v = self.trajectories[-1][::substeps], self.velocities[-1][::substeps]
        steps = int(self.duration / step)
        chi = tuple(chi) + (chi[-1],) * (steps + 1 - len(chi))
        v = tuple(v) + (v[-1],) * (steps + 1 - len(v))
        return Trajectory(tuple(k * step for k in range(steps + 1)), chi, v, tube_radius, path_deviation)


def _json_safe(value):
    """``value`` with every float that is not finite replaced by None (JSON's null)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def entry_checksum(entry: dict) -> str:
    """sha256 of a cache entry's content without its checksum (canonical JSON)."""
    body = {k: v for k, v in entry.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=False).encode()).hexdigest()


def from_start(task: PairTask, label: str, reason: str) -> str:
    """``reason`` saying which start it comes from, when the pair has several."""
    if len(task.starts) == 1:
        return reason
    return (f"from the robot's initial state: {reason}" if label == "initial"
            else f"from rest at the centre of {task.source}: {reason}")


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
        task = PairTask(s, t, _starts(mission, s), obstacles, dwell if s == t else None,
                        velocities=options.trajectories)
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
