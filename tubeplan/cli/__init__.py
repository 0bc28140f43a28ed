"""The command line: the click commands, ``tubeplan run``'s pipeline, mission templates and the pre-commit hook.

Owns what a shell user touches: the commands and their options, exit statuses and messages
(:mod:`~tubeplan.cli.commands`), the whole-pipeline run into one output folder
(:mod:`~tubeplan.cli.pipeline`), ``tubeplan init``'s templates and examples, and the pre-commit
entry point (``python -m tubeplan.cli.precommit``).

May import: tubeplan.core, tubeplan.model, tubeplan.logic, tubeplan.control, tubeplan.stages,
tubeplan.report.
"""
