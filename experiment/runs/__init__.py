"""What the commands run: studies, the lab session with a person, sweeps, the participants' fit.

The top of :mod:`dyrac.experiment`: builds on every other sub-package, and none imports it.
"""
