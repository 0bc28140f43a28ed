"""tubeplan: tube-based NMPC abstraction, MITL synthesis and verified execution for uncertain robots.

The public API follows the pipeline, one function per stage, each taking the previous one's result::

    mission = tubeplan.load_mission("missions/paper-feasible.yaml")
    team = tubeplan.load_team_mission("missions/swap.yaml")      # robots: each robot's own Mission
    report = tubeplan.check_mission(mission)                       # tube, tightened sets, findings
    wts = tubeplan.abstract_mission(mission, report.tube)          # the WTS
    result = tubeplan.synthesize(wts, mission.formula())           # a run, or why there is none
    execution = tubeplan.execute_run(mission, result.run)          # replay and verdicts
    verdict = tubeplan.evaluate(mission.formula(), result.run)     # the formula on a run

The stage functions are imported on first use, so ``import tubeplan`` stays light.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

from tubeplan.core.errors import (  # noqa: E402
    ClusterError,
    FormatError,
    InfeasibleError,
    InputError,
    MissionError,
    NoAcceptingRun,
    OutputError,
    SpecSyntaxError,
    TubeplanError,
)

#: the public functions, by the module that defines them
API = {
    "load_mission": "tubeplan.model.missionfile",
    "load_team_mission": "tubeplan.model.teamfile",
    "check_mission": "tubeplan.stages.check",
    "abstract_mission": "tubeplan.stages.abstract",
    "synthesize": "tubeplan.stages.synth",
    "execute_run": "tubeplan.stages.execute",
    "evaluate": "tubeplan.logic.evaluator",
}

__all__ = [
    "__version__",
    *API,
    "TubeplanError",
    "InputError",
    "OutputError",
    "MissionError",
    "SpecSyntaxError",
    "FormatError",
    "InfeasibleError",
    "NoAcceptingRun",
    "ClusterError",
]


def __getattr__(name: str):
    module = API.get(name)
    if module is None:
        raise AttributeError(f"module 'tubeplan' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(API))
