"""The typed schema of every stage's output: column names (units in names), Arrow schemas, stage names and
schema versions. A leaf: imports nothing of the package, so that every stage and `workdir` can read it."""
