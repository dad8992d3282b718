"""Compiled per-sample integration of the independent arm (the inner loop of :func:`.physics.simulate_truth`).

One call advances the state over one sample: ``substeps`` classical Runge-Kutta steps of ``h = Ts /
substeps``, each taking the drive torque from the input delay line (a first-in-first-out ring of ``nd``
sub-steps), clipped to the drive's limit and scaled by the torque-constant factor. The right-hand side is
:func:`.physics.simulate_truth`'s ``deriv`` operation for operation (same formulas, same order of the
floating-point operations), so the compiled path reproduces the pure-Python reference to rounding (see
``tests/experiments/test_independent_kernel.py``). The controller and the sensors stay Python and are
called once per sample by the caller.

Compiled by numba (``nopython``, cached on disk) when it is installed; :data:`HAVE_NUMBA` is ``False``
otherwise and :mod:`.physics` runs its pure-Python reference instead. Deliberately imports nothing from
the library under test (``smpc``, ``plants``, the gap code): numpy, numba and math only.

Parameter layout (``prm``, float64; built by :func:`.physics._kernel_params`)::

    [0] J (arm-side hub inertia [kg m^2])  [1] gain  [2] tau_max [N m]
    [3:8]   friction   Fc, Fs, vs, b, v_eps
    [8:13]  backlash   half_gap, J_m, k_c, c_c, d_0
    [13:15] softening  a, w_s
    [15:17] cogging    amp, n
    [17:19] LuGre      sigma0, sigma1 (bristle stiffness [N m/rad] and damping [N m s/rad]; Fc, Fs, vs, b above)

Flags (``flg``, int64): ``[N, backlash, friction (0 none, 1 regularised Stribeck, 2 LuGre), softening law
(0 none, 1 duffing, 2 exponential), cogging]``. With LuGre the state ends with the bristle deflection ``z``.
"""

from __future__ import annotations

import math
from typing import Callable, TypeVar

try:  # optional: the ``fast`` extra (not imported from the library under test: this simulator shares no code)
    import numba
except ImportError:  # pragma: no cover - exercised where numba is missing
    numba = None

HAVE_NUMBA = numba is not None
_F = TypeVar("_F", bound=Callable)


def _compiled(func: _F) -> _F:
    """``func`` compiled by numba (nopython, cached on disk), or ``func`` itself without numba."""
    return numba.njit(cache=True)(func) if numba is not None else func


__all__ = ["HAVE_NUMBA", "N_PARAMS", "advance_sample"]

#: Length of the parameter vector ``prm``.
N_PARAMS = 19


@_compiled
def _deriv(x, tau, w, s, g, xi, prm, flg, out):  # noqa: ANN001, ANN202
    """``out = dx/dt`` at state ``x`` (n,) under drive torque ``tau`` [N m] (see :mod:`.physics`)."""
    N = flg[0]
    th = x[0]
    om = x[N + 1]
    ds = 0.0
    dds = 0.0
    for i in range(N):
        ds += s[i] * x[1 + i]
        dds += s[i] * x[N + 2 + i]
    th = th + ds
    om = om + dds
    f = 0.0
    tau_m = tau
    if flg[1]:
        half_gap, k_c, c_c, d_0 = prm[8], prm[10], prm[11], prm[12]
        rel = x[2 * N + 2] - th
        pen = rel - half_gap if rel > half_gap else (rel + half_gap if rel < -half_gap else 0.0)
        f = k_c * pen * (1.0 + abs(pen) / d_0) + c_c * (x[2 * N + 3] - om) if pen != 0.0 else 0.0
        vm = x[2 * N + 3]
    else:
        vm = om
    fric = 0.0
    if flg[2] == 1:
        Fc, Fs, vs, b, v_eps = prm[3], prm[4], prm[5], prm[6], prm[7]
        fric = (Fc + (Fs - Fc) * math.exp(-(vm / vs) ** 2)) * math.tanh(vm / v_eps) + b * vm
    elif flg[2] == 2:
        Fc, Fs, vs, b = prm[3], prm[4], prm[5], prm[6]
        z = x[x.shape[0] - 1]
        dz = vm - prm[17] * abs(vm) * z / (Fc + (Fs - Fc) * math.exp(-(vm / vs) ** 2))
        fric = prm[17] * z + prm[18] * dz + b * vm
        out[x.shape[0] - 1] = dz
    cog = prm[15] * math.sin(prm[16] * th) if flg[4] else 0.0
    for i in range(N + 1):
        out[i] = x[N + 1 + i]
    if flg[1]:
        out[2 * N + 2] = vm
        out[2 * N + 3] = (tau_m - fric - cog - f) / prm[9]
        tau_arm = f
    else:
        tau_arm = tau - fric - cog
    out[N + 1] = tau_arm / prm[0]
    fac = 1.0
    if flg[3]:
        wt = 0.0
        for i in range(N):
            wt += g[i] * x[1 + i]
        r2 = (wt / prm[14]) ** 2
        fac = max(1.0 - prm[13] * r2, 0.3) if flg[3] == 1 else 1.0 - prm[13] * (1.0 - math.exp(-r2))
    for i in range(N):
        stiff = w[i] ** 2 * x[1 + i]
        if i == 0 and flg[3]:
            stiff *= fac
        out[N + 2 + i] = -stiff - 2.0 * xi[i] * w[i] * x[N + 2 + i] + s[i] * tau_arm


@_compiled
def advance_sample(x, u, substeps, h, fifo, head, w, s, g, xi, prm, flg, work):  # noqa: ANN001, ANN201
    """Advance ``x`` (n,) in place over one sample under the command ``u`` [N m]; returns the new ``head``.

    Parameters
    ----------
    x : (n,) float64, the state ``[theta_hub, q (N), omega_hub, qdot (N), (theta_m, omega_m)]``
    u : float, the sample's command [N m] (before the drive's limit and gain)
    substeps : int, Runge-Kutta steps per sample; ``h`` [s] their length
    fifo : (nd,) float64, the delay line (commands of the last ``nd`` sub-steps, oldest at ``head``)
    head : int, the delay line's oldest slot
    w, s, g, xi : (N,) mode frequencies [rad/s], hub slopes [1/m], tip values, damping ratios
    prm, flg : the parameter vector and the flags (module text)
    work : (5, n) float64 scratch
    """
    nd = fifo.shape[0]
    gain, tau_max = prm[1], prm[2]
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    n = x.shape[0]
    for _ in range(substeps):
        if nd == 0:
            v = u
        else:
            v = fifo[head]
            fifo[head] = u
            head = (head + 1) % nd
        tau = gain * min(max(v, -tau_max), tau_max)
        _deriv(x, tau, w, s, g, xi, prm, flg, k1)
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k1[i]
        _deriv(xt, tau, w, s, g, xi, prm, flg, k2)
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k2[i]
        _deriv(xt, tau, w, s, g, xi, prm, flg, k3)
        for i in range(n):
            xt[i] = x[i] + h * k3[i]
        _deriv(xt, tau, w, s, g, xi, prm, flg, k4)
        for i in range(n):
            x[i] = x[i] + (h / 6.0) * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
    return head

