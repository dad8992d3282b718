"""rt: deployment to the rig.

* :mod:`rt.codegen`, :mod:`rt.build`, ``rt/templates/``: ``smpc rt build`` writes a self-contained C
  bundle of the offline-tightened SMPC (:mod:`smpc.tightened`): static problem data, a dense dual
  active-set QP solver, the steady-state Kalman filter, clamp and safety logic, a ``main.c`` real-time
  loop with absolute deadlines, and a Makefile (``gcc -O2 -Wall -Wextra -Werror``);
* :mod:`rt.binding`: the same sources as a shared library loaded with ctypes (tests run the rig's code);
* :mod:`rt.protocol`: the UDP packet layout; :mod:`rt.rig_server`: ``smpc rt rig-server``, the virtual
  rig served over UDP in real time.

Not yet here: the Python real-time loop with the SDP controller as primary (``rt/loop.py``) and its
safety module; see ARCHITECTURE.md.
"""
