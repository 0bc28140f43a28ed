"""What a reader sees: the figures, the check preview and the HTML report.

Owns the drawing of a replay (workspace, timeline, tube, inputs), the preview that ``check`` can
draw of a mission, and the self-contained HTML page of a report. It reads the stages' results,
never their files.

May import: tubeplan.core, tubeplan.model, tubeplan.logic, tubeplan.control, tubeplan.stages.
"""
