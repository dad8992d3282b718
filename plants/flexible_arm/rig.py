"""The virtual rig: the arm plus any set of switchable unmodelled effects.

Signal path of the commanded torque ``u`` (N m, before the drive's saturation)::

    u(t) -> time_delay -> saturation (tau_max) -> torque_gain -> backlash (play between shaft and fork)
         -> + disturbance torque w + cable spring -> friction (stick/slip) -> modes (1 or 2 flexural,
            stiffness_softening on the first) ; payload_mismatch changes the modes themselves
    measured theta = potentiometer(shaft angle = fork angle + play position)   (sensor_nonlinearity, sensor_scale,
                                                                                 sensor_offset)
    measured w_tip = strain gauge(flexural tip deflection + torsional_mode)    (sensor_nonlinearity, sensor_scale,
                                                                                 sensor_offset)

Integration. Without friction, backlash or softening the rig is linear between
input changes and is propagated exactly (ZOH matrix exponential). Otherwise it
uses fixed-step RK4 (``max_step``) with an exact stick/slip hybrid for the
friction: while slipping the friction is the slip law in the direction of
motion; a zero crossing of the hub velocity is located inside the step by
bisection, the velocity set to zero, and the hub sticks if the torque needed
to hold it is within the breakaway torque (otherwise it reverses); while
stuck the friction equals that holding torque, and breakaway is located the
same way. This is the ``d -> 0`` limit of Karnopp's dead zone (3.61), which a
fixed step cannot resolve for this hub: the friction torque changes the hub
acceleration by ``tau_c (1/J + phi'^2)`` ~ 7 rad/s^2, far more than d / h.
With pre-sliding (``Friction.presliding > 0``) the stuck hub is not held
rigidly but by the bristles' spring and damper about the angle where it
stopped; breakaway is located when their torque reaches ``tau_s``, and the
step shrinks to resolve the hub ringing on them.

The rig implements :class:`smpc.simulation.Plant`, so the generic sampled-data
loop drives it in simulated time.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plants.flexible_arm.effects import (
    Backlash,
    CableSpring,
    Effect,
    Friction,
    PayloadMismatch,
    SecondMode,
    SensorNonlinearity,
    SensorOffset,
    SensorScale,
    StiffnessSoftening,
    TimeDelay,
    TorqueGain,
    TorsionalMode,
)
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import ArmParameters, resolve_parameters
from plants.flexible_arm.sensors import potentiometer, strain_gauge
from smpc.errors import ValidationError
from smpc.systems import zoh_discretize
from smpc.validation import real_scalar

__all__ = ["VirtualRig"]

_MAX_EVENTS_PER_STEP = 8


class VirtualRig:
    """The flexible arm with switchable effects, as a :class:`smpc.simulation.Plant`.

    Parameters
    ----------
    params : str, path or ArmParameters, optional
        Parameter set of the *true* plant before effects (default set when omitted).
    effects : iterable of Effect
        At most one of each id (see :mod:`plants.flexible_arm.effects`).
    saturation : bool
        Apply the drive's torque limit ``params.tau_max`` (on by default: it is the drive, not an effect).
    theta_noise_std, w_noise_std : float
        Voltage noise on the potentiometer and strain-gauge channels [V].
    quantize : bool
        Pass the measurements through the 16-bit +-10 V ADC.
    max_step : float
        RK4 step when the rig is nonlinear [s].
    integrator : {"auto", "rk4"}
        ``auto``: exact ZOH when the configuration is linear, RK4 otherwise; ``rk4``: always RK4
        (for convergence checks).
    """

    output_names = ("theta", "w_tip")
    n_inputs = 1
    n_outputs = 2
    n_disturbances = 1

    def __init__(
        self,
        params: str | ArmParameters | None = None,
        effects: Iterable[Effect] = (),
        *,
        saturation: bool = True,
        theta_noise_std: float = 0.0,
        w_noise_std: float = 0.0,
        quantize: bool = True,
        max_step: float = 2e-4,
        integrator: str = "auto",
    ) -> None:
        base = resolve_parameters(params)
        eff: dict[str, Effect] = {}
        for e in effects:
            if not isinstance(e, Effect):
                raise ValidationError("effects", f"expected Effect objects, got {type(e).__name__}")
            if e.id in eff:
                raise ValidationError("effects", f"effect {e.id!r} given twice")
            eff[e.id] = e
        self.effects: dict[str, Effect] = eff
        self.base_params = base
        pm = eff.get("payload_mismatch")
        p = base
        if isinstance(pm, PayloadMismatch):
            p = base.replace(Mp=base.Mp + pm.delta_mass, Jp=base.Jp + pm.delta_inertia, name=f"{base.name}+payload")
        self.params = p
        sm = eff.get("second_mode")
        N = 2 if sm is not None else 1
        self.model = ArmModel(p, N)
        self.max_step = real_scalar("max_step", max_step, positive=True)
        if integrator not in ("auto", "rk4"):
            raise ValidationError("integrator", f"expected 'auto' or 'rk4', got {integrator!r}")
        self._force_rk4 = integrator == "rk4"
        self.saturation = saturation
        self._sensors = (
            potentiometer(real_scalar("theta_noise_std", theta_noise_std, nonnegative=True)),
            strain_gauge(real_scalar("w_noise_std", w_noise_std, nonnegative=True)),
        )
        self.quantize = bool(quantize)
        self._build(N, sm)
        self._rng = np.random.default_rng(0)
        self.reset(None, self._rng)

    def with_effects(self, effects: Iterable[Effect]) -> "VirtualRig":
        """A copy of this rig with more effects, reusing its computed mode shapes.

        Only effects that leave the modes unchanged may be added (not ``second_mode`` or
        ``payload_mismatch``, which need new modes: build a new rig for those). The copy is
        reset to rest.
        """
        import copy

        extra: dict[str, Effect] = {}
        for e in effects:
            if not isinstance(e, Effect):
                raise ValidationError("effects", f"expected Effect objects, got {type(e).__name__}")
            if e.id in ("second_mode", "payload_mismatch"):
                raise ValidationError("effects", f"{e.id!r} changes the modes: build a new VirtualRig instead")
            if e.id in self.effects or e.id in extra:
                raise ValidationError("effects", f"effect {e.id!r} given twice")
            extra[e.id] = e
        rig = copy.copy(self)
        rig.effects = {**self.effects, **extra}
        rig._build(self.N, self.effects.get("second_mode"))
        rig.reset(None, self._rng)
        return rig

    # ------------------------------------------------------------------ construction
    def _build(self, N: int, sm: Effect | None) -> None:
        sysc = self.model.continuous
        A = np.array(sysc.A)
        B = np.array(sysc.B[:, 0])
        if isinstance(sm, SecondMode) and sm.xi is not None:
            A[N + 3, N + 3] = -2.0 * sm.xi * self.model.omegas[1]
        s = self.model.hub_slopes
        g = self.model.tip_gains
        self.N = N
        self.i_alpha_dot = N + 1
        n_mod = 2 * N + 2
        tor = self.effects.get("torsional_mode")
        n = n_mod + (2 if tor is not None else 0)
        Af = np.zeros((n, n))
        Af[:n_mod, :n_mod] = A
        Bf = np.zeros(n)
        Bf[:n_mod] = B
        theta_row = np.zeros(n)
        theta_row[0] = 1.0
        theta_row[1:N + 1] = s
        vel_row = np.zeros(n)
        vel_row[N + 1] = 1.0
        vel_row[N + 2:2 * N + 2] = s
        wflex_row = np.zeros(n)
        wflex_row[1:N + 1] = g
        wgauge_row = wflex_row.copy()
        if isinstance(tor, TorsionalMode):
            wt = 2 * math.pi * tor.frequency_hz
            Af[n_mod, n_mod + 1] = 1.0
            Af[n_mod + 1, n_mod] = -wt * wt
            Af[n_mod + 1, n_mod + 1] = -2 * tor.zeta * wt
            Bf[n_mod + 1] = wt * wt * tor.gain
            wgauge_row[n_mod] = 1.0
        self._const_torque = 0.0
        cs = self.effects.get("cable_spring")
        if isinstance(cs, CableSpring):
            Af += np.outer(Bf, -cs.stiffness * theta_row - cs.damping * vel_row)
            self._const_torque = cs.stiffness * cs.theta0
        self.A, self.B = Af, Bf
        self.theta_row, self.vel_row, self.wflex_row, self.wgauge_row = theta_row, vel_row, wflex_row, wgauge_row
        self.n_model_states = n
        self._b_fric = float(vel_row @ Bf)  # d(theta'')/d(-tau_f) = 1/J + sum phi'^2 > 0
        soft = self.effects.get("stiffness_softening")
        self._soft = None
        if isinstance(soft, StiffnessSoftening):
            self._soft = (soft.epsilon, soft.w_ref, float(g[0]), float(self.model.omegas[0] ** 2), N + 2)
        fric = self.effects.get("friction")  # keyed by Effect.id: a Friction when present
        self._friction: Friction | None = fric if isinstance(fric, Friction) else None
        self._elastic = self._friction is not None and self._friction.presliding > 0
        self._bristle_step = (self._bristle_step_for(self._friction)
                              if self._friction is not None and self._elastic else math.inf)
        bl = self.effects.get("backlash")
        self._backlash = bl if isinstance(bl, Backlash) else None
        td = self.effects.get("time_delay")
        self.input_delay = td.delay if isinstance(td, TimeDelay) else 0.0
        tg = self.effects.get("torque_gain")
        self._gain = tg.gain if isinstance(tg, TorqueGain) else 1.0
        so = self.effects.get("sensor_offset")
        sc = self.effects.get("sensor_scale")
        self._offset = np.array([so.theta, so.w_tip]) if isinstance(so, SensorOffset) else np.zeros(2)
        self._scale = np.array([sc.theta, sc.w_tip]) if isinstance(sc, SensorScale) else np.ones(2)
        sn = self.effects.get("sensor_nonlinearity")
        self._sensor_map = sn if isinstance(sn, SensorNonlinearity) else None
        self.linear = self._friction is None and self._backlash is None and self._soft is None and not self._force_rk4
        self._zoh_cache: dict[float, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}

    # ------------------------------------------------------------------ Plant protocol
    def reset(self, x0: NDArray[np.float64] | None, rng: np.random.Generator) -> None:
        """Initial state: ``None`` (rest at zero), the rig's full state, or the 1-mode control state
        ``[alpha, delta1, alpha', delta1']`` (other states start at zero)."""
        z = np.zeros(self.n_model_states)
        if x0 is not None:
            x = np.asarray(x0, dtype=float).reshape(-1)
            N = self.N
            if x.size == 4:
                z[0], z[1], z[N + 1], z[N + 2] = x
            elif x.size == self.n_model_states:
                z[:] = x
            else:
                raise ValidationError("x0", f"expected 4 (control model) or {self.n_model_states} (rig) states, got {x.size}")
        self._z = z
        self._rng = rng
        self._t = 0.0
        self._hist: list[tuple[float, float]] = [(-math.inf, 0.0)]  # (time commanded, command)
        self._play = 0.0      # shaft angle minus fork angle [rad], within +-half_gap
        self._play_rate = 0.0
        self._mode: int | None = None  # None: undecided, 0: stuck, +1/-1: slipping in that direction
        self._anchor = 0.0  # fork angle at which a pre-sliding contact's bristles are unloaded [rad]
        self._tau_in = 0.0
        self._tau_t = 0.0
        self._tau_f = 0.0
        self._u = 0.0
        self._w = 0.0

    def state(self) -> NDArray[np.float64]:
        return self._z.copy()

    def outputs(self) -> NDArray[np.float64]:
        """True ``[theta at the potentiometer (rad), w_tip at the gauge (m)]``, before sensor errors."""
        return np.array([float(self.theta_row @ self._z) + self._play, float(self.wgauge_row @ self._z)])

    def measure(self) -> NDArray[np.float64]:
        y = self.outputs()
        if self._sensor_map is not None:
            y[0] = self._sensor_map.apply_theta(y[0])
            y[1] = self._sensor_map.apply(y[1])
        y = y * self._scale + self._offset
        out = np.empty(2)
        for i, sens in enumerate(self._sensors):
            if self.quantize:
                out[i] = float(sens.measure(y[i], self._rng))
            elif sens.noise_std > 0:
                volts = sens.calibration.si_to_volts(y[i]) + self._rng.normal(0.0, sens.noise_std)
                out[i] = float(sens.calibration.volts_to_si(volts))
            else:
                out[i] = y[i]
        return out

    def signals(self) -> dict[str, float]:
        return {
            "theta_fork": float(self.theta_row @ self._z),
            "w_flex": float(self.wflex_row @ self._z),
            "hub_velocity": float(self.vel_row @ self._z),
            "tau_applied": self._tau_in,
            "tau_transmitted": self._tau_t,
            "tau_friction": self._tau_f,
            "stuck": 1.0 if self._mode == 0 else 0.0,
        }

    @property
    def time(self) -> float:
        return self._t

    def describe(self) -> dict[str, object]:
        """Configuration for logs: parameters, effects and their values."""
        return {"params": self.base_params.name, "effects": [e.describe() for e in self.effects.values()],
                "saturation": self.saturation, "quantize": self.quantize,
                "noise_std_V": [s.noise_std for s in self._sensors]}

    def advance(self, u: ArrayLike, w: ArrayLike, h: float) -> None:
        """Integrate over ``h`` [s] with command ``u`` [N m] and disturbance torque ``w`` [N m] held."""
        if h <= 0:
            return
        uc = float(np.asarray(u, dtype=float).reshape(-1)[0])
        wa = np.asarray(w, dtype=float).reshape(-1)
        self._w = float(wa[0]) if wa.size else 0.0
        if uc != self._hist[-1][1]:
            self._hist.append((self._t, uc))
            # keep only what the delay can still reach
            cut = self._t - self.input_delay
            while len(self._hist) > 2 and self._hist[1][0] <= cut:
                self._hist.pop(0)
        self._u = uc
        t_end = self._t + h
        while self._t < t_end - 1e-15:
            ud, t_next = self._delayed_command(self._t)
            seg = min(t_end, t_next) - self._t
            tau = ud
            if self.saturation:
                tau = min(max(tau, -self.params.tau_max), self.params.tau_max)
            self._tau_in = self._gain * tau
            self._integrate(seg)
            self._t += seg

    # ------------------------------------------------------------------ internals
    def _delayed_command(self, t: float) -> tuple[float, float]:
        """Command acting at ``t`` (issued at ``t - delay``) and the next time it changes."""
        td = t - self.input_delay + 1e-15
        val, nxt = self._hist[0][1], math.inf
        for i, (ti, ui) in enumerate(self._hist):
            if ti <= td:
                val = ui
                nxt = self._hist[i + 1][0] + self.input_delay if i + 1 < len(self._hist) else math.inf
        return val, nxt

    def _zoh(self, h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        key = round(h, 15)
        if key not in self._zoh_cache:
            Ad, (Bd,) = zoh_discretize(self.A, [self.B[:, None]], h)
            if len(self._zoh_cache) > 64:
                self._zoh_cache.clear()
            self._zoh_cache[key] = (Ad, Bd[:, 0])
        return self._zoh_cache[key]

    def _integrate(self, h: float) -> None:
        if self.linear:
            Ad, Bd = self._zoh(h)
            self._tau_t = self._tau_in
            self._z = Ad @ self._z + Bd * (self._tau_in + self._w + self._const_torque)
            return
        n = max(1, int(math.ceil(h / min(self.max_step, self._bristle_step) - 1e-9)))
        hs = h / n
        for _ in range(n):
            self._tau_t = self._backlash_step(hs)
            self._friction_step(self._tau_t + self._w + self._const_torque, hs)

    def _rhs(self, z: NDArray[np.float64], tau_net: float, tau_f: float) -> NDArray[np.float64]:
        dz = self.A @ z + self.B * (tau_net - tau_f)
        if self._soft is not None:
            eps, wref, g1, w1sq, row = self._soft
            r2 = (g1 * z[1] / wref) ** 2
            dz[row] += w1sq * z[1] * eps * r2 / (1.0 + r2)
        return dz

    def _hold(self, z: NDArray[np.float64], tau_net: float) -> float:
        """Friction torque that keeps the hub acceleration at zero."""
        return float(self.vel_row @ self._rhs(z, tau_net, 0.0)) / self._b_fric

    def _bristle_step_for(self, fr: Friction) -> float:
        """The RK4 step that resolves the hub on pre-sliding bristles [s]: the hub's local inertia ``1 / b``
        (``b = d(theta'')/d tau``, the flexural modes included) on ``k_b`` rings at ``sqrt(k_b b)`` and ``c_b``
        damps it at the rate ``c_b b``; a step of at most ``1 / sqrt(k_b b)`` and ``1 / (c_b b)`` keeps both
        well inside RK4's stability region (``|h lambda| < 2.8``)."""
        b = self._b_fric
        return 1.0 / max(math.sqrt(fr.bristle_stiffness * b), fr.bristle_damping * b)

    def _bristle_torque(self, x: NDArray[np.float64]) -> float:
        """``k_b (theta_fork - anchor) + c_b theta'`` [N m] while stuck with pre-sliding."""
        fr = self._friction
        assert fr is not None, "called only with pre-sliding friction (self._elastic)"
        return (fr.bristle_stiffness * (float(self.theta_row @ x) - self._anchor)
                + fr.bristle_damping * float(self.vel_row @ x))

    def _rk4(self, z: NDArray[np.float64], tau_net: float, h: float, mode: int) -> NDArray[np.float64]:
        fr = self._friction
        elastic = self._elastic

        def f(x: NDArray[np.float64]) -> NDArray[np.float64]:
            if fr is None:
                tf = 0.0
            elif mode == 0:
                tf = self._bristle_torque(x) if elastic else self._hold(x, tau_net)
            else:
                tf = mode * fr.slip_magnitude(abs(float(self.vel_row @ x)))
            return self._rhs(x, tau_net, tf)

        k1 = f(z)
        k2 = f(z + 0.5 * h * k1)
        k3 = f(z + 0.5 * h * k2)
        k4 = f(z + h * k3)
        return z + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)

    def _decide_mode(self, z: NDArray[np.float64], tau_net: float) -> int:
        fr = self._friction
        assert fr is not None, "called only with friction (_friction_step)"
        v = float(self.vel_row @ z)
        if abs(v) > 1e-12:
            return 1 if v > 0 else -1
        if self._elastic:  # at rest after a reset: the bristles start unloaded and take the torque elastically
            self._anchor = float(self.theta_row @ z)
            return 0
        th = self._hold(z, tau_net)
        if abs(th) <= fr.tau_s:
            return 0
        return 1 if th > 0 else -1

    def _stick(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        z = z.copy()
        z[self.i_alpha_dot] -= float(self.vel_row @ z)
        return z

    def _friction_step(self, tau_net: float, h: float) -> None:
        fr = self._friction
        if fr is None:
            self._z = self._rk4(self._z, tau_net, h, 1)
            self._tau_f = 0.0
            return
        z = self._z
        elastic = self._elastic
        rigid = not elastic
        if self._mode is None:
            self._mode = self._decide_mode(z, tau_net)
            if self._mode == 0 and rigid:
                z = self._stick(z)
        remaining = h
        for _ in range(_MAX_EVENTS_PER_STEP):
            mode = self._mode
            z1 = self._rk4(z, tau_net, remaining, mode)
            if mode == 0 and elastic:
                event = lambda x: abs(self._bristle_torque(x)) - fr.tau_s  # noqa: E731  (breakaway)
            elif mode == 0:
                event = lambda x: abs(self._hold(x, tau_net)) - fr.tau_s  # noqa: E731
                z1 = self._stick(z1)
            else:
                event = lambda x: -mode * float(self.vel_row @ x)  # noqa: E731, B023  (> 0 once reversed; called in this iteration only)
            if event(z1) <= 0:
                z = z1
                break
            # locate the event inside the step by bisection on the step fraction
            lo, hi = 0.0, 1.0
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                zm = self._rk4(z, tau_net, mid * remaining, mode)
                if mode == 0 and rigid:
                    zm = self._stick(zm)
                if event(zm) > 0:
                    hi = mid
                else:
                    lo = mid
            z = self._rk4(z, tau_net, hi * remaining, mode)
            if mode == 0:
                th = self._bristle_torque(z) if elastic else self._hold(z, tau_net)
                self._mode = 1 if th > 0 else -1  # breakaway
            elif elastic:  # the hub stops on the bristles, loaded with the slip torque
                self._anchor = (float(self.theta_row @ z)
                                - mode * fr.slip_magnitude(0.0) / fr.bristle_stiffness)
                self._mode = 0
            else:
                z = self._stick(z)  # velocity exactly zero at the reversal
                th = self._hold(z, tau_net)
                self._mode = 0 if abs(th) <= fr.tau_s else (1 if th > 0 else -1)
            remaining *= 1.0 - hi
            if remaining <= 1e-15:
                break
        self._z = z
        if self._mode == 0:
            self._tau_f = self._bristle_torque(z) if elastic else self._hold(z, tau_net)
        else:
            self._tau_f = self._mode * fr.slip_magnitude(abs(float(self.vel_row @ z)))

    def _backlash_step(self, h: float) -> float:
        """Advance the play between shaft and fork over ``h``; return the torque reaching the fork."""
        bl = self._backlash
        tau = self._tau_in
        if bl is None:
            return tau
        b = bl.half_gap
        in_contact = (self._play >= b and tau > 0) or (self._play <= -b and tau < 0)
        if in_contact:
            self._play_rate = 0.0
            return tau
        a = tau / bl.motor_inertia
        p = self._play + self._play_rate * h + 0.5 * a * h * h
        v = self._play_rate + a * h
        if p >= b:
            p, v = b, 0.0
        elif p <= -b:
            p, v = -b, 0.0
        self._play, self._play_rate = p, v
        return 0.0
