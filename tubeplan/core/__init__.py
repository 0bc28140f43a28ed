"""Foundations: errors and exit statuses, limits, tolerances, exact decimals, streams and files.

Owns what every stage leans on and nothing about missions: the error classes and their exit
statuses (:mod:`~tubeplan.core.errors`), size limits, numeric tolerances, exact decimal text,
checked output streams and atomic file writes, the cache folder, the packaged grammars and the
guarded calls into CasADi.

May import: nothing else in tubeplan.
"""
