# pre-commit hooks of tubeplan (https://pre-commit.com); see docs/ci.md.
- id: tubeplan-check
  name: tubeplan check
  description: Validate tubeplan mission files and check that the method can work on them.
  entry: python -m tubeplan.cli.precommit
  language: python
  types: [yaml]
  pass_filenames: true
  require_serial: true
