"""The pair cache: one JSON file per pair, named by the pair's key and trusted only once checked whole.

With a cache folder, each finished pair is written at once to its own file, named by its key
(:func:`tubeplan.stages.pairs.pair_key`), so an edit recomputes only the pairs it affects and an
interrupted run keeps what it finished. An entry is checked whole before it is used
(:func:`cache_entry_problem`), and a cached result is re-checked against the current regions
outside its obstacle corridor (:func:`recheck`: the stored nominal path, its ball grown by the
tube, must still keep clear of them).
"""
from __future__ import annotations

import dataclasses
import json
import math
from fractions import Fraction
from pathlib import Path
from typing import Optional

import numpy as np

from tubeplan.control.missioncontext import MissionContext
from tubeplan.control.motionbounds import path_region_clearance
from tubeplan.core.errors import InputError
from tubeplan.core.tempfiles import remove_stale, write_atomic
from tubeplan.core.tolerances import GEOMETRY_TOL
from tubeplan.stages.pairs import CACHE_VERSION, PairOutcome, PairTask, entry_checksum, from_start

__all__ = ["PairCache", "cache_entry_problem", "recheck"]


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def cache_entry_problem(data, task: PairTask, h: float, max_steps: int, n: int) -> Optional[str]:
    """Why a cache entry cannot be trusted for ``task``, or None when it can.

    Checked: the schema and every type, the version, its own key, the pair's ids, a duration that is
    a finite positive multiple of ``h`` within the loop's step limit (null exactly when rejected),
    trajectories of finite ``n``-vectors, one per start, velocities (kept for ``--trajectories``, an
    accepted pair's only) of the same shape, and the checksum of the whole content.
    """
    if not isinstance(data, dict):
        return "not a JSON object"
    fields = {"version", "key", "source", "target", "accepted", "reason", "duration", "stats", "trajectories",
              "checksum"}
    if set(data) - {"velocities"} != fields:
        return f"keys {sorted((set(data) - {'velocities'}) ^ fields)} missing or unknown"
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
    if any(not _finite_vectors(traj, n) for traj in trajectories):
        return "a trajectory that is not a list of finite positions"
    if "velocities" in data:
        velocities = data["velocities"]
        if not data["accepted"] or not isinstance(velocities, list) or len(velocities) != len(trajectories) or any(
                not _finite_vectors(v, n) or len(v) != len(t) for v, t in zip(velocities, trajectories)):
            return "velocities that are not a list of finite vectors, one per position"
    if data["checksum"] != entry_checksum(data):
        return "its checksum does not match its content"
    return None


def _finite_vectors(value, n: int) -> bool:
    """Whether ``value`` is a list of lists of ``n`` finite JSON numbers."""
    return isinstance(value, list) and all(isinstance(p, list) and len(p) == n for p in value) and all(
        not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for p in value for x in p)


class PairCache:
    """The pair cache in ``folder`` (None: no cache), and the entries found untrustworthy on the way."""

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
        """The cached outcome of ``task``; None when absent or untrustworthy (then noted in ``invalid``).

        An accepted entry made without velocities is absent for a task that asks for them: the pair is
        simulated again (velocities are not re-derived from the positions), and its new entry serves both.
        """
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
        if task.velocities and data["accepted"] and "velocities" not in data:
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


def recheck(ctx: MissionContext, task: PairTask, outcome: PairOutcome) -> PairOutcome:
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
            return dataclasses.replace(outcome, accepted=False, reason=from_start(task, label, why), duration=None)
    return outcome
