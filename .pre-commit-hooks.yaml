# pre-commit (https://pre-commit.com) hooks that this repository offers to others: lint actsense
# task files in your own repository. See docs/cli.md, "As a pre-commit hook".
- id: actsense-validate
  name: actsense validate
  description: Check actsense task-graph files; every problem as FILE:LINE:COL (exit 2 on an error).
  entry: actsense validate
  language: python
  types: [yaml]
  files: (^|/)tasks/.*\.ya?ml$
  require_serial: false
