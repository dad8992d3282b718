"""experiments: the studies users run, composed from :mod:`smpc` and :mod:`plants`.

Holds the command groups of the command line (composed with the figure commands of
:mod:`paper_figs` in :mod:`smpc_cli`, entry point ``smpc``) and, as the project grows, the shipped study configurations, the chapter 5/6
reproductions and the benchmarks (``experiments/benchmarks/``).
"""
