"""Blocks of the study in lockstep simulation: on the bus path and on the batch engines.

Builds on :mod:`dyrac.experiment.domain` and :mod:`dyrac.experiment.participants`.
"""
