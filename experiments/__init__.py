"""experiments: the studies users run, composed from :mod:`smpc` and :mod:`plants`.

Holds the command-line interface (:mod:`experiments.cli`, entry point ``smpc``)
and, as the project grows, the shipped study configurations, the chapter 5/6
reproductions and the benchmarks (``experiments/benchmarks/``).
"""
