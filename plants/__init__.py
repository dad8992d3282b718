"""plants: physics of real plants, built on :mod:`smpc`'s model types only.

The first plant is the single-link flexible arm of Bossi (Pavia, 2009),
:mod:`plants.flexible_arm`.
"""
