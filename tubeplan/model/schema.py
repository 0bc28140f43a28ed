"""JSON Schemas (draft 2020-12) of the mission file and of the files tubeplan writes.

The schemas ship inside the package (``tubeplan/model/schemas``); ``tubeplan schema NAME`` prints one.
The mission schema checks the shape of a mission file (keys, types, choices) and is kept in step
with :mod:`tubeplan.model.missionfile` by the tests; whatever depends on the number of coordinates or on
the geometry is left to ``tubeplan check``.
"""
from __future__ import annotations

from importlib import resources

from tubeplan.core.errors import InputError

__all__ = ["SCHEMAS", "schema_text"]

#: Schema name -> the file format it describes.
SCHEMAS = {
    "mission": "the mission file (YAML), format 1",
    "wts": "the weighted transition system of abstract, tubeplan-wts/1",
    "run": "the timed run of synth, tubeplan-run/1",
    "report": "the report of execute, tubeplan-report/1",
}


def schema_text(name: str) -> str:
    """The JSON text of the schema called ``name`` (one of :data:`SCHEMAS`).

    An unknown name is an :class:`~tubeplan.core.errors.InputError` (exit status 2) listing the known ones.
    """
    if name not in SCHEMAS:
        raise InputError(f"unknown schema {name!r}; known: {', '.join(SCHEMAS)}")
    return resources.files("tubeplan.model").joinpath("schemas", f"{name}.schema.json").read_text(encoding="utf-8")
