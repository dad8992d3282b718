"""
The compiled QP against the rig server
======================================

Deployment in one script: ``smpc rt build`` writes the offline-tightened SMPC of the arm
(thesis 6.6) as self-contained C (static problem data, a dense dual active-set QP, the
Kalman filter, safety logic); its sources are compiled into a shared library, and the
Python real-time loop (``rt.loop.run_loop``, absolute deadlines every Ts = 20 ms) drives the
virtual rig served over the UDP protocol (``rt/protocol.py``) on loopback, exactly as it
would drive the real rig. The log is the rig-log CSV of the reference pages.
"""
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from plants.flexible_arm.logs import read_log
from rt.binding import CController, compile_shared
from rt.build import BuildConfig, build_bundle, make_controller
from rt.loop import make_estimator, run_loop
from rt.rig import UDPRig
from rt.rig_server import RigServerConfig, serve_in_thread

duration = 1.0 if os.environ.get("SMPC_EXAMPLE_SIZE") == "small" else 4.0
out = Path(os.environ.get("SMPC_EXAMPLE_OUT", "outputs/examples"))
cfg = BuildConfig()                                   # the arm example of 6.6 (Ts = 0.02 s)
tight, _ = make_controller(cfg)                       # the Python twin gives the estimator's model
with tempfile.TemporaryDirectory() as tmp:
    build_bundle(cfg, tmp, compile=False)             # C sources + bundle.json
    ctrl = CController(compile_shared(tmp))           # gcc -O2, loaded with ctypes
    server = RigServerConfig(port=0, max_sessions=1, Ts=cfg.problem.Ts)
    with serve_in_thread(server) as (port, _stop):
        r = run_loop(UDPRig("127.0.0.1", port, theta0=-np.pi / 2), None, ctrl, Ts=cfg.problem.Ts,
                     duration=duration, budget=0.6 * cfg.problem.Ts, log_path=Path(tmp) / "run.csv",
                     estimator=make_estimator(tight.system, cfg.problem.W))
    log = read_log(Path(tmp) / "run.csv")
s = r.summary()
print({k: s[k] for k in ("steps", "deadline_misses", "fallback_steps", "safe_steps", "compute_us")})

fig, ax = plt.subplots(2, 1, sharex=True, figsize=(6, 4.5))
ax[0].plot(log.t, np.degrees(log.theta), label="hub angle [deg]")
ax[0].plot(log.t, 1e3 * log.w_tip, label="tip deflection [mm]")
ax[0].legend()
ax[1].step(log.t, log.u, where="post")
ax[1].set(xlabel="t [s]", ylabel="torque [N m]")
fig.suptitle(f"compiled QP over UDP: {s['steps']} steps, {s['deadline_misses']} deadline misses")
out.mkdir(parents=True, exist_ok=True)
fig.savefig(out / "compiled_qp_rig.png", dpi=80)
