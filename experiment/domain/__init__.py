"""The study's domain: protocol, task, measures, the paper's results, the results store.

What the study is, with no participant and no engine in it; every other
sub-package of :mod:`dyrac.experiment` builds on this one, and it imports none of them.
"""
