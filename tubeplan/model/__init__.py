"""The domain and its files: missions, weighted transition systems, runs, formulas and their formats.

Owns the mission (its data types, and reading and validating it from YAML), the loop and solver
settings, the expressions of the dynamics, MITL formulas (syntax and parsing), the WTS and run data
types, the JSON formats of the WTS, run and report files (reading, checking, locating errors), the
one way both kinds of file are checked and their errors located, their JSON schemas (``schemas/``)
and the provenance hash that ties a WTS or a run to its mission.

May import: tubeplan.core.
"""
