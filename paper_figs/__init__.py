"""paper_figs: regenerates the thesis figures the project reproduces, with our numbers beside the thesis's.

``chapter5`` (Figures 5.1-5.25: PD, Comparisons 1-5, the sampling-time study), ``chapter6`` (Figures 6.1-6.5
and ``chapter6.md``: the flagship study), ``style`` (shared matplotlib settings), ``cli`` (``smpc figs chapter5``
and ``smpc study chapter6``, registered by :mod:`smpc_cli`).
"""
