"""The regression gate (``rvd check``): a suite of cases run against a stored baseline, with a statistical rule.

- :mod:`harness.check.suite`: the SUITE file (cases, systems, metrics), validated;
- :mod:`harness.check.cache`: the drive cache (keyed by the scenario as run and the code that makes drives);
- :mod:`harness.check.evidence`: a case's per-image (and per-scan) evidence;
- :mod:`harness.check.metrics`: the metric keys and their values under bootstrap weights;
- :mod:`harness.check.compare`: the rule (tolerance + interval, paired or unpaired, Bonferroni);
- :mod:`harness.check.baseline`: the baseline file; :mod:`harness.check.report`: ``check.md``;
- :mod:`harness.check.run`: the check end to end.

docs/ci.md is the user's page.
"""
