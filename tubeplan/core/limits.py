"""The limits on input size that keep every command quick to refuse what it cannot handle.

A malformed or hostile input (a YAML "billion laughs", a formula nested a thousand levels deep,
a time bound of 10^12 s on a 0.1 s grid) would otherwise hang a command, exhaust memory or end in
a Python ``RecursionError``. Each limit is checked before the work it protects and refused with a
located message (exit status 2). The defaults leave every example mission far inside; where a
user could need more, a command-line option raises the limit (named in the message).

=========================  =========  ====================================================
limit                      default    what it bounds (option)
=========================  =========  ====================================================
``MAX_NESTING``            100        nesting depth of YAML and JSON documents, formulas and
                                      expressions (the readers recurse once per level)
``MAX_YAML_ALIAS_NODES``   10,000     nodes a mission file reaches through YAML aliases
``MAX_FORMULA_SIZE``       500        operators and propositions of a formula
                                      (``--max-formula-size`` of synth and evaluate)
``MAX_CLOCK_TICKS``        10^6       a time bound of the formula in ticks of synth's time
                                      unit (``--max-clock-ticks`` of synth)
``MAX_PRODUCT_NODES``      100,000    nodes of the product synth builds
                                      (``--max-product-nodes`` of synth)
``MAX_EXPORT_EDGES``       200,000    edges of an automaton or product that synth exports
                                      (``--max-export-edges`` of synth)
``MAX_LASSO_SEARCH``       50,000     paths and candidates synth examines in its search for a
                                      WTS lasso shorter than the product's (``--max-lasso-search``
                                      of synth); past it, the product's least lasso is kept and
                                      the run file says so under ``least``, with a lower bound
``MAX_TEAM_PRODUCT_NODES`` 100,000    states of a team's joint WTS, and nodes of its product
                                      with the team's automaton (the exact team mode)
``MAX_CBS_NODES``          2,000      nodes of the conflict tree of the decoupled team mode
``MAX_HORIZON_STEPS``      200        sampling steps of the FHOCP horizon, ``T / h``
``MAX_REPLAY_SECONDS``     10^5       mission time execute replays
``MAX_REPLAY_STEPS``       15,000     sampling steps execute replays, trials included
                                      (``--max-replay-steps`` of execute)
=========================  =========  ====================================================

The limits on work are set so that every command ends within about a minute and a GiB on one
core. The product keeps its nodes and edges, about 2.6 kB per node with its edges, measured as the
peak memory of ``synth`` (231,000 nodes and 918,000 edges of ``F[0,60] c`` on a 400-state WTS
took 26 s of CPU and 590 MB; 100,000 nodes of the same took 10 s and 250 MB); a product with more
edges per node costs more. The largest product of the benchmarks (``benchmarks/synth_scale.py``)
has about 41,000 nodes. A replay step costs about 4 ms (a warm FHOCP solve and the checks of its
interval), so 15,000 steps are about a minute. The FHOCP's cost grows with its horizon: two
pairs of a small mission take 16 s of CPU with 50 steps, 28 s with 100 and 61 s (600 MB) with 200,
against about 1 s with the examples' 12 to 15.
"""
from __future__ import annotations

__all__ = [
    "MAX_NESTING",
    "MAX_YAML_ALIAS_NODES",
    "MAX_FORMULA_SIZE",
    "MAX_CLOCK_TICKS",
    "MAX_PRODUCT_NODES",
    "MAX_EXPORT_EDGES",
    "MAX_LASSO_SEARCH",
    "MAX_TEAM_PRODUCT_NODES",
    "MAX_CBS_NODES",
    "MAX_HORIZON_STEPS",
    "MAX_REPLAY_SECONDS",
    "MAX_REPLAY_STEPS",
]

MAX_NESTING = 100
MAX_YAML_ALIAS_NODES = 10_000
MAX_FORMULA_SIZE = 500
MAX_CLOCK_TICKS = 1_000_000
MAX_PRODUCT_NODES = 100_000
MAX_EXPORT_EDGES = 200_000
MAX_LASSO_SEARCH = 50_000
#: states of a team's joint WTS and nodes of its product (tubeplan.logic.teamproduct)
MAX_TEAM_PRODUCT_NODES = 100_000
MAX_CBS_NODES = 2_000
MAX_HORIZON_STEPS = 200
MAX_REPLAY_SECONDS = 100_000
MAX_REPLAY_STEPS = 15_000
