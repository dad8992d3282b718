"""rt: deployment to the rig.

* :mod:`rt.codegen`, :mod:`rt.build`, ``rt/templates/``: ``smpc rt build`` writes a self-contained C
  bundle of the offline-tightened SMPC (:mod:`smpc.tightened`): static problem data, a dense dual
  active-set QP solver, the steady-state Kalman filter, clamp and safety logic, a ``main.c`` real-time
  loop with absolute deadlines, and a Makefile (``gcc -O2 -Wall -Wextra -Werror``);
* :mod:`rt.binding`: the same sources as a shared library loaded with ctypes (tests run the rig's code);
* :mod:`rt.protocol`: the UDP packets (version 2: sessions, optional HMAC-SHA256 tags); :mod:`rt.rig_server`: ``smpc rt rig-server``, the virtual
  rig served over UDP in real time;
* :mod:`rt.rig`: the ``Rig`` protocol with ``InProcessRig`` (the virtual rig paced by the wall clock)
  and ``UDPRig`` (client of the rig server);
* :mod:`rt.safety`: the safety supervisor (same flags as the C controller);
* :mod:`rt.loop`: ``run_loop``, the periodic loop with absolute deadlines, a primary controller (the
  SDP SMPC) within a time budget, the compiled QP as fallback, incremental flushed rig logs; its parts are
  :mod:`rt.loop_config`, :mod:`rt.fallback`, :mod:`rt.loop_estimator`, :mod:`rt.primary_workers` and
  :mod:`rt.loop_log` (every public name importable from :mod:`rt.loop`).
"""
