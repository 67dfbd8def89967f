"""Headless CI: pass/fail checks of a run (:mod:`.checks`), and (to come) suites of cases with
JUnit XML and Monte Carlo sweeps."""
