"""Closed-loop simulation of the FE arm with the blind check's effects (see the package docstring)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from experiments.blind_arm.beam import ARM, ArmData, BeamArm, build_arm

__all__ = ["Effects", "Experiment", "Loop", "simulate", "arm_energy_run"]

_ADC_STEP = 20.0 / 2**16  # V: 16-bit converter over +-10 V
_POT_GAIN, _POT_OFFSET = 68.1027, -109.0188  # deg per V, deg (thesis 2.3.1)
_GAUGE_GAIN = 7.506e-3  # m per V (thesis 4.4: 7.506 mm/V)


@dataclass(frozen=True)
class Effects:
    """Deviations of the 'real' arm from the thesis's linear arm (all off by default).

    Attributes
    ----------
    coulomb, stiction : float
        Sliding and breakaway friction torque [N m]; the breakaway excess decays as
        ``exp(-|v| / v_stribeck)`` and the sign is regularised by ``tanh(v / v_eps)``.
    viscous : float
        Viscous friction [N m s/rad].
    v_stribeck, v_eps : float
        Stribeck and regularisation velocities [rad/s].
    backlash : float
        Half play between the motor shaft and the hub [rad] (0: rigid coupling).
    backlash_sensor : str
        ``"arm"`` (potentiometer on the hub) or ``"motor"`` (on the motor shaft).
    j_motor, contact_hz, contact_zeta : float
        Motor-side inertia behind the play [kg m^2] (taken out of J0), contact
        frequency on the shaft [Hz] and the contact's damping ratio.
    delay : float
        Input transport delay [s], a multiple of the integration step.
    torque_gain : float
        Drive gain (applied torque = gain * saturated command).
    gauge_offset : float
        Strain-gauge offset in tip-deflection units [m].
    extra_payload : float
        Mass added to the tip payload [kg] (a point mass: Jp unchanged).
    hub_noise_ar : float
        AR(1) coefficient of the hub-angle noise (0: white); the marginal standard
        deviation stays ``Loop.hub_noise``.
    flex_modes : int or None
        Flexural modes of the FE arm kept (1: the thesis's control model's modal content,
        the no-effect reference; None: all below 2500 rad/s, i.e. the second, third... modes
        present as on a real arm).
    """

    coulomb: float = 0.0
    stiction: float = 0.0
    viscous: float = 0.0
    v_stribeck: float = 0.02
    v_eps: float = 0.005
    backlash: float = 0.0
    backlash_sensor: str = "arm"
    j_motor: float = 1.0e-4
    contact_hz: float = 100.0
    contact_zeta: float = 0.2
    delay: float = 0.0
    torque_gain: float = 1.0
    gauge_offset: float = 0.0
    extra_payload: float = 0.0
    hub_noise_ar: float = 0.0
    flex_modes: int | None = 1


@dataclass(frozen=True)
class Loop:
    """Sampling, PD law, sensor noise and integration step.

    ``u = kp (ref - theta_m) - kd v_f + dither``; ``v_f`` is the backward difference of the
    measured angle through a first-order low-pass at ``deriv_hz``.
    """

    Ts: float = 0.005
    kp: float = 0.3  # N m / rad
    kd: float = 0.06  # N m s / rad
    deriv_hz: float = 25.0
    hub_noise: float = 6.0e-4  # rad, standard deviation before quantisation
    gauge_noise: float = 2.0e-5  # m
    substeps: int = 40  # RK4 steps per sample: h = 0.125 ms


@dataclass(frozen=True)
class Experiment:
    """One logged experiment: reference steps and a linear chirp dither.

    ``steps`` are ``(time [s], level [rad])`` pairs (the reference is 0 before the first);
    the chirp sweeps ``f0 -> f1`` [Hz] over the whole log with amplitude ``chirp_amp`` [N m].
    """

    duration: float
    steps: tuple[tuple[float, float], ...]
    f0: float = 0.5
    f1: float = 15.0
    chirp_amp: float = 0.01
    seed: int = 0
    bias: float = 0.0  # constant torque added to the command [N m] (tests: the loop's static gain)

    def reference(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        r = np.zeros_like(t)
        for ts, lev in self.steps:
            r[t >= ts - 1e-12] = lev
        return r

    def dither(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        T = self.duration
        phase = 2 * np.pi * (self.f0 * t + 0.5 * (self.f1 - self.f0) * t**2 / T)
        return self.chirp_amp * np.sin(phase) + self.bias


@dataclass
class _Plant:
    arm: BeamArm
    eff: Effects
    k_c: float = 0.0
    c_c: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.arm.omega.size

    def friction(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        e = self.eff
        level = e.coulomb + (e.stiction - e.coulomb) * np.exp(-np.abs(v) / e.v_stribeck)
        return level * np.tanh(v / e.v_eps) + e.viscous * v

    def deriv(self, x: NDArray[np.float64], tau: NDArray[np.float64]) -> NDArray[np.float64]:
        """dx/dt for a batch ``x`` (B, 2n[+2]); ``tau`` (B,) is the torque the drive applies."""
        a, n = self.arm, self.n
        q, qd = x[:, :n], x[:, n:2 * n]
        w_hub = qd @ a.hub
        tau_hub = -self.friction(w_hub)
        dx = np.empty_like(x)
        dx[:, :n] = qd
        if self.eff.backlash > 0:
            th_hub = q @ a.hub
            dm, wm = x[:, 2 * n] - th_hub, x[:, 2 * n + 1] - w_hub
            b = self.eff.backlash
            pen = np.where(dm > b, dm - b, np.where(dm < -b, dm + b, 0.0))
            tc = np.where(pen != 0.0, self.k_c * pen + self.c_c * wm, 0.0)
            tc = np.where(pen > 0, np.maximum(tc, 0.0), np.where(pen < 0, np.minimum(tc, 0.0), 0.0))
            tau_hub = tau_hub + tc
            dx[:, 2 * n] = x[:, 2 * n + 1]
            dx[:, 2 * n + 1] = (tau - tc) / self.eff.j_motor
        else:
            tau_hub = tau_hub + tau
        dx[:, n:2 * n] = -(a.omega**2) * q - a.damping * qd + tau_hub[:, None] * a.hub[None, :]
        return dx


def _make_plant(eff: Effects, data: ArmData = ARM) -> _Plant:
    d = data
    if eff.extra_payload:
        d = replace(d, Mp=d.Mp + eff.extra_payload)
    if eff.backlash > 0:
        d = replace(d, J0=d.J0 - eff.j_motor)
    p = _Plant(build_arm(d, flex_modes=eff.flex_modes), eff)
    if eff.backlash > 0:
        jm = eff.j_motor
        p.k_c = jm * (2 * np.pi * eff.contact_hz) ** 2
        p.c_c = 2 * eff.contact_zeta * np.sqrt(p.k_c * jm)
    return p


def _quantise(volts: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.round(np.clip(volts, -10.0, 10.0) / _ADC_STEP) * _ADC_STEP


def _measure(theta: NDArray[np.float64], w: NDArray[np.float64], n_hub: NDArray[np.float64],
             n_gauge: NDArray[np.float64], eff: Effects) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Potentiometer and strain-gauge readings through the 16-bit converter (rad, m)."""
    deg = np.degrees(theta + n_hub)
    v_pot = _quantise((deg - _POT_OFFSET) / _POT_GAIN)
    theta_m = np.radians(_POT_GAIN * v_pot + _POT_OFFSET)
    v_g = _quantise((w + eff.gauge_offset + n_gauge) / _GAUGE_GAIN)
    return theta_m, _GAUGE_GAIN * v_g


def _noise(rng: np.random.Generator, K: int, sd: float, ar: float) -> NDArray[np.float64]:
    e = rng.standard_normal(K) * sd * np.sqrt(1.0 - ar**2)
    out = np.empty(K)
    s = rng.standard_normal() * sd
    for k in range(K):
        s = ar * s + e[k]
        out[k] = s
    return out


def simulate(exps: list[Experiment], eff: Effects = Effects(), loop: Loop = Loop(),
             data: ArmData = ARM) -> list[dict[str, NDArray[np.float64]]]:
    """Run every experiment of ``exps`` in one batch; one dict of log columns per experiment.

    Columns ``t, u, theta, w_tip, ref`` (s, N m commanded before saturation, rad, m, rad),
    plus the true ``theta_true``, ``w_true`` and the applied torque ``tau``.
    """
    p = _make_plant(eff, data)
    a, n, B = p.arm, p.n, len(exps)
    Ts, S = loop.Ts, loop.substeps
    h = Ts / S
    nd = int(round(eff.delay / h))
    if abs(nd * h - eff.delay) > 1e-9:
        raise ValueError(f"delay {eff.delay} s is not a multiple of the step {h} s")
    K = max(int(round(e.duration / Ts)) for e in exps)
    t = np.arange(K, dtype=np.float64) * Ts
    ref = np.stack([e.reference(t) for e in exps])
    dith = np.stack([e.dither(t) for e in exps])
    rngs = [np.random.default_rng(e.seed) for e in exps]
    n_hub = np.stack([_noise(r, K, loop.hub_noise, eff.hub_noise_ar) for r in rngs])
    n_g = np.stack([r.standard_normal(K) * loop.gauge_noise for r in rngs])
    x = np.zeros((B, 2 * n + (2 if eff.backlash > 0 else 0)))
    u = np.zeros((B, K))
    out = {k: np.zeros((B, K)) for k in ("theta", "w_tip", "theta_true", "w_true", "tau")}
    hist = np.zeros((B, nd + 1))  # applied-torque queue at the substep level
    vf = np.zeros(B)
    prev = None
    af = np.exp(-2 * np.pi * loop.deriv_hz * Ts)
    for k in range(K):
        th_hub = x[:, :n] @ a.hub
        th_sense = x[:, 2 * n] if (eff.backlash > 0 and eff.backlash_sensor == "motor") else th_hub
        w_true = x[:, :n] @ a.tipdef
        thm, wm = _measure(th_sense, w_true, n_hub[:, k], n_g[:, k], eff)
        if prev is not None:
            vf = af * vf + (1 - af) * (thm - prev) / Ts
        prev = thm
        u[:, k] = loop.kp * (ref[:, k] - thm) - loop.kd * vf + dith[:, k]
        applied = eff.torque_gain * np.clip(u[:, k], -data.tau_max, data.tau_max)
        out["theta"][:, k], out["w_tip"][:, k] = thm, wm
        out["theta_true"][:, k], out["w_true"][:, k] = th_hub, w_true
        out["tau"][:, k] = applied
        for _ in range(S):
            hist = np.roll(hist, -1, axis=1)
            hist[:, -1] = applied
            tau = hist[:, 0]
            k1 = p.deriv(x, tau)
            k2 = p.deriv(x + 0.5 * h * k1, tau)
            k3 = p.deriv(x + 0.5 * h * k2, tau)
            k4 = p.deriv(x + h * k3, tau)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    logs = []
    for i, e in enumerate(exps):
        Ki = int(round(e.duration / Ts))
        d = {"t": t[:Ki], "u": u[i, :Ki], "ref": ref[i, :Ki]}
        d.update({k: v[i, :Ki] for k, v in out.items()})
        logs.append(d)
    return logs


def arm_energy_run(q0: NDArray[np.float64], duration: float, h: float,
                   data: ArmData = ARM) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unforced, undamped arm from modal displacement ``q0``, integrated with :func:`simulate`'s
    RK4 step; returns the modal energy at the start and the end of the run [J]."""
    p = _make_plant(Effects(flex_modes=None), replace(data, zeta=0.0))
    n = p.n
    x = np.concatenate([q0, np.zeros(n)])[None, :]
    zero = np.zeros(1)

    def energy(xx: NDArray[np.float64]) -> NDArray[np.float64]:
        q, qd = xx[:, :n], xx[:, n:]
        return np.asarray(0.5 * np.sum(qd**2, axis=1) + 0.5 * np.sum((p.arm.omega * q) ** 2, axis=1))

    e0 = energy(x)
    for _ in range(int(round(duration / h))):
        k1 = p.deriv(x, zero)
        k2 = p.deriv(x + 0.5 * h * k1, zero)
        k3 = p.deriv(x + 0.5 * h * k2, zero)
        k4 = p.deriv(x + h * k3, zero)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return e0, energy(x)
