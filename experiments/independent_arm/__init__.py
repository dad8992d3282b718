"""An independent simulator of the flexible arm: the second benchmark generator of the gap diagnosis.

It shares no code with :mod:`plants.flexible_arm` (rig, effects, model, modes) or :mod:`smpc.gap`: its
own modal model from the characteristic equation (:mod:`.beam`), its own integrator and effect forms
(:mod:`.physics`), its own sensors with quantised, slightly coloured noise and a 200 Hz PD loop with a
chirp dither (:mod:`.experiments`). Only the interchange format of the logs is shared
(:func:`plants.flexible_arm.logs.write_log`), because a real rig would write that format too.

It lives under ``experiments/`` (not ``plants/``) because it is a data generator that composes a
controller, an experiment schedule and the physics, and so that "no shared code" can be checked by
its imports alone (``tests/experiments/test_gap_independent.py``).
"""

