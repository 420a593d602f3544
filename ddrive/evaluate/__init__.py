"""Judging a policy: validation tests and their indicators, scenario suites, reference
controllers and the statistics that compare them. Policies come in as functions; nothing here
trains or reads the store."""
