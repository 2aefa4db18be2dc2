"""The paper's analysis of a study: statistics, tables and plots, read from the results store.

Builds on :mod:`dyrac.experiment.domain` only: an analysis reads trials, never runs them.
"""
