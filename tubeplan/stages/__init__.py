"""The pipeline's stages, each a library function: check, abstract, synth and execute.

Owns what each command computes: ``check`` (the tube, tightened sets and findings on a mission),
``abstract`` (the WTS, one closed loop per pair of regions), ``synth`` (the least accepting run)
and ``execute`` (the replay of a run, its verdicts and margins). Figures and pages are not made
here.

May import: tubeplan.core, tubeplan.model, tubeplan.logic, tubeplan.control.
"""
