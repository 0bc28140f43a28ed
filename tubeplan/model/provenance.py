"""Which mission a WTS or a run was made from: a hash of everything that decided it.

``abstract`` writes ``mission.decision`` into the WTS: the sha256 of the mission's content as
parsed (dynamics, boxes, robot, bounds, tube settings, NMPC settings, abstraction settings, every
region with its labels, the initial region) and of the tube it computed (mode, gain, radii,
tightening, metric). Names, descriptions, comments, key order and the specification do not enter
it: they decide neither a transition nor a label. ``synth`` copies it into the run, and
``execute`` refuses a run whose hash differs from the mission it is given (unless told to go
ahead), so that a plan is never judged on a mission it was not planned on.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Optional

from tubeplan.core.errors import InputError
from tubeplan.model.formats import where

__all__ = ["decision_hash", "decision_record", "run_decision", "check_provenance"]


def _plain(x):
    if isinstance(x, (set, frozenset)):
        return sorted(x)
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(type(x).__name__)


def decision_hash(mission, tube) -> str:
    """sha256 of the mission content and the tube that decide the WTS (see the module docstring)."""
    content = {
        "workspace": dataclasses.asdict(mission.workspace), "robot": dataclasses.asdict(mission.robot),
        "dynamics": dataclasses.asdict(mission.dynamics), "velocity": dataclasses.asdict(mission.velocity),
        "input": dataclasses.asdict(mission.input), "bounds": dataclasses.asdict(mission.bounds),
        "tube_settings": dataclasses.asdict(mission.tube), "nmpc": dataclasses.asdict(mission.nmpc),
        "abstraction": dataclasses.asdict(mission.abstraction),
        "regions": [{"id": r.id, "center": list(r.center), "radius": r.radius, "labels": sorted(r.labels)}
                    for r in mission.regions],
        "initial_region": mission.initial_region,
        "tube": {"mode": tube.mode, "gain": tube.gain, "e_radius": tube.e_radius, "v_radius": tube.v_radius,
                 "tightening": tube.tightening, "metric": tube.metric, "level": tube.level},
    }
    text = json.dumps(content, sort_keys=True, default=_plain, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def decision_record(record) -> Optional[dict]:
    """``{"name", "decision"}`` of a ``mission`` record (of a WTS or a run file), or None when it has no decision."""
    if isinstance(record, dict) and isinstance(record.get("decision"), str):
        return {"name": record.get("name"), "decision": record["decision"]}
    return None


def run_decision(run) -> Optional[dict]:
    """The ``mission`` record a run carries (``name``, ``decision``), or None for a run without one."""
    return decision_record(run.extra.get("mission") if isinstance(run.extra, dict) else None)


def check_provenance(mission, tube, run, *, allow_mismatch: bool = False, run_name: str = "the run") -> dict:
    """Compare the run's provenance with ``mission``; raise :class:`InputError` on a mismatch.

    Returns the report's ``provenance`` record: ``status`` is ``"matches"``, ``"mismatch"`` (only with
    ``allow_mismatch``) or ``"unknown"`` (a run that does not say where it came from; its labels are
    still compared with the mission's regions).
    """
    here = decision_hash(mission, tube)
    record = run_decision(run)
    problems, located = [], None
    if record is not None and record["decision"] != here:
        located = where(run, "mission.decision")
        problems.append(f"{run_name} was planned on mission {record.get('name', '?')!r} (content "
                        f"{record['decision'][:12]}), but {mission.source or 'the mission'} is mission "
                        f"{mission.name!r} (content {here[:12]})")
    index = {r.id: i for i, r in enumerate(mission.regions)}
    steps = [("prefix", i, s) for i, s in enumerate(run.prefix)] + [("cycle", i, s) for i, s in enumerate(run.cycle)]
    for key, i, step in steps:
        region = mission.regions[index[step.state]] if step.state in index else None
        if region is not None and step.labels != region.labels:
            path = f"regions[{index[step.state]}].labels"
            line, column = mission.location(path)
            there = ":".join(str(x) for x in (mission.source or "the mission", line, column) if x)
            located = located or where(run, f"{key}[{i}].labels")
            problems.append(f"{run_name} labels state {step.state!r} with {{{', '.join(sorted(step.labels))}}}, "
                            f"but in {there} ({path}) it carries {{{', '.join(sorted(region.labels))}}}")
            break
    if problems and not allow_mismatch:
        raise InputError(f"{located}: " + "; ".join(problems) + ": the plan does not belong to this mission "
                         "(execute it anyway with `allow_mismatch`)")
    status = "mismatch" if problems else ("matches" if record is not None else "unknown")
    return {"status": status, "mission_decision": here,
            "run_decision": record["decision"] if record is not None else None,
            "run_mission": record.get("name") if record is not None else None, "problems": problems}
