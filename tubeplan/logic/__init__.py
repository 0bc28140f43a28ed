"""Timed logic on runs: the reference evaluator, timed automata, the product, lassos and time robustness.

Owns the meaning of a formula on a run (:mod:`~tubeplan.logic.evaluator`), the timed Büchi
automaton of a formula, its product with a WTS, the search for accepting lassos of least
duration, the time robustness of a run, plans with a time margin, and the exports of automata
and products to other tools. Nothing here knows about dynamics.

May import: tubeplan.core, tubeplan.model.
"""
