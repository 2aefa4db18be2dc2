"""The synthetic participants: the model of a person's hand and how it learns over the trials.

Builds on :mod:`dyrac.experiment.domain` only. (The scripted hands of the
simulated ECU are :mod:`dyrac.sim_ecu.operators`: fixed motions, no person.)
"""
