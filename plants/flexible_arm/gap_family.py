"""The arm's model family for the sim-to-real gap diagnosis (:mod:`smpc.gap`): the control model augmented
with a set of rig effects, its segments simulated in batches.

The candidate library is the virtual rig's own effects: a model "augmented
with effect E" is the rig's physics with E switched on (quantisation and
noise off), so the diagnosis' model family and the data generator share one
implementation of each effect. Each effect exposes a few physical fit
parameters with bounds (:data:`plants.flexible_arm.gap_effect_table.EFFECT_SPECS`); the others keep their rig
defaults.

For speed the family does not step :class:`~plants.flexible_arm.rig.VirtualRig`
itself: it takes the rig's matrices (``A``, ``B``, the output and velocity
rows, which include the second and torsional modes, the cable spring and the
payload change) and propagates them exactly (ZOH, with the input delay as an
exact two-part hold) for many segments at once. The nonlinear effects are
integrated on sub-steps of at most 1 ms:

* friction: implicit (time-stepping) Coulomb/stiction law, the hub sticks when
  the torque that stops it within the step is below the breakaway torque; with
  a fitted pre-sliding displacement the stuck hub is held elastically by the
  contact's bristles (LuGre's pre-sliding in stick/slip form) until their
  torque reaches the breakaway torque;
* stiffness softening: the softening force at the sub-step's (linear) midpoint, held, of the law family
  ``w1^2 delta1 (1 - eps q / (1 + q^knee)^(1/knee))``, ``q = (w_tip1 / w_ref)^(2 shape)``: shape 1 and knee 1
  are the rig's law (it saturates at a depth eps); a large knee is the polynomial (Duffing, cubic-force) law
  ``1 - eps q`` up to a floor ``1 - eps``, which the rig's law cannot follow (measured on the independent
  arm's Duffing softening beside a torque gain: depth at its bound 0.9 and 1.49 floor units left with knee 1;
  depth 0.70, the truth's floor, and the pair named with a fitted knee of 5.3);
* backlash: depends on the input only (the rig's shaft-in-the-gap model), so the
  play and the torque reaching the fork are computed once per log on the rig's
  own 0.2 ms grid, then the fork is propagated exactly; the shaft stops at the
  other side of the gap and its momentum is lost (the rig's plastic stop). The
  shaft's inertia (the reflected inertia of rotor, gear and coupling, between
  J_hub and J0) and the contact's compliance are fitted; from 1e-5 kg m^2 on, the
  shaft is a second body (plants.flexible_arm.gap_backlash).

Unobservable parameters are not fitted: the potentiometer offset is absorbed
by the hub angle estimated at each segment start (a shift of the rigid mode),
so ``sensor_offset`` fits the gauge offset only; likewise ``sensor_nonlinearity`` fits the gauge's
characteristic only (the potentiometer's is absorbed the same way over these experiments' excursions).
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.effects import (
    Backlash,
    CableSpring,
    Effect,
    Friction,
    SensorNonlinearity,
    SensorOffset,
    SensorScale,
    StiffnessSoftening,
    make_effect,
)
from plants.flexible_arm.gap_backlash import MAX_SUBSTEP as _TWO_BODY_STEP
from plants.flexible_arm.gap_backlash import TWO_BODY_MIN_INERTIA, two_body_segments
from plants.flexible_arm.gap_effect_table import EFFECT_SPECS
from plants.flexible_arm.gap_kernels import HAVE_NUMBA, input_only_play, stepped_segments
from plants.flexible_arm.gap_kernels_jax import jax_ok, stepped_segments_jax
from plants.flexible_arm.gap_segment_config import SegmentConfig, linear_dynamics, measured
from plants.flexible_arm.gap_segments import V_STICK, linear_segment_tables, linear_segments, stepped_segments_numpy
from plants.flexible_arm.params import ArmParameters
from plants.flexible_arm.rig import VirtualRig
from smpc.errors import ValidationError
from smpc.gap.data import GapData
from smpc.systems import zoh_discretize

__all__ = ["ArmGapFamily"]

_MAX_SUBSTEP = 1e-3   # s, sub-step of the nonlinear effects
_BACKLASH_STEP = 2e-4  # s, the rig's max_step (backlash shaft dynamics)

_E = TypeVar("_E", bound=Effect)


def _effect(by: Mapping[str, Effect], cls: type[_E], eid: str) -> _E | None:
    """The effect ``eid`` of ``by`` as its class ``cls`` (:data:`plants.flexible_arm.effects.EFFECT_TYPES`);
    ``None`` when absent."""
    e = by.get(eid)
    return e if isinstance(e, cls) else None


class ArmGapFamily:
    """The control model augmented with a set of rig effects, as a :class:`smpc.gap.family.ModelFamily`.

    Parameters
    ----------
    params : ArmParameters
        The model's parameter set (before effects).
    effects : sequence of str
        Candidate effect ids whose parameters are fitted (order = order of ``theta``).
    base_effects : sequence of Effect
        Effects always present with fixed values (``--base full``: the thesis's friction);
        a candidate with the same id replaces them.
    """

    def __init__(self, params: ArmParameters, effects: Sequence[str] = (), base_effects: Sequence[Effect] = ()) -> None:
        for e in effects:
            if e not in EFFECT_SPECS:
                raise ValidationError("effects", f"unknown effect id {e!r}; expected one of {sorted(EFFECT_SPECS)}")
        if len(set(effects)) != len(effects):
            raise ValidationError("effects", f"an effect is listed twice: {list(effects)}")
        self.params = params
        self.effects = tuple(effects)
        self.base_effects = tuple(b for b in base_effects if b.id not in self.effects)
        specs = [EFFECT_SPECS[e] for e in self.effects]
        self.param_names = tuple(f"{s.id}.{p.name}" for s in specs for p in s.params)
        self.lower = np.array([p.lower for s in specs for p in s.params], dtype=float)
        self.upper = np.array([p.upper for s in specs for p in s.params], dtype=float)
        self.initial = np.array([p.start for s in specs for p in s.params], dtype=float)
        self.diff_step = np.array([s.diff_step for s in specs for _ in s.params], dtype=float)
        #: indices of the parameters that extend a nested form (:attr:`FitParameter.extends`)
        self.extension = tuple(i for i, p in enumerate(p for s in specs for p in s.params) if p.extends)
        #: indices of the structural choices between their bounds (:attr:`FitParameter.structural`)
        self.structural = tuple(i for i, p in enumerate(p for s in specs for p in s.params) if p.structural)
        self._configs: OrderedDict[tuple[float, ...], SegmentConfig] = OrderedDict()
        self._inputs: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._modal_rigs: dict[tuple[Any, ...], VirtualRig] = {}
        self._disc: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._lin: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._tau_sub: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._no_backlash: dict[int, tuple[SegmentConfig, SegmentConfig]] = {}
        self._forced: OrderedDict[tuple[Any, ...], Any] = OrderedDict()

    # ------------------------------------------------------------------ parameters -> effects
    def effect_objects(self, theta: NDArray[np.float64]) -> list[Effect]:
        """The rig effects at ``theta`` (base effects included); see :meth:`effects_and_extras`."""
        return self.effects_and_extras(theta)[0]

    def effects_and_extras(self, theta: NDArray[np.float64]) -> tuple[list[Effect], dict[str, float]]:
        """The rig effects at ``theta`` and the fitted quantities the rig's effects do not carry.

        The friction's viscous coefficient becomes the damping of a (stiffless) cable spring, which is
        the same hub torque ``-b theta_hub'`` (added to a fitted cable spring's damping when both are
        present); the friction's bristle damping is fitted as a damping ratio on the arm's inertia J,
        ``c_b = 2 zeta sqrt(k_b J)`` with ``k_b = tau_s / presliding`` (no pre-sliding without a breakaway
        torque); the backlash's inertia is fitted as its base-10 logarithm; the backlash's contact
        frequency [Hz] and damping ratio, the share of its play the angle sensor sees (1: motor side, 0: arm side)
        and the softening law's shape exponent and knee are returned in ``extras`` (``contact_frequency_hz``,
        ``contact_zeta``, ``backlash_sensor_side``, ``softening_shape``, ``softening_knee``).
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.size != len(self.param_names):
            raise ValidationError("theta", f"expected {len(self.param_names)} values {self.param_names}, got {theta.size}")
        out: list[Effect] = list(self.base_effects)
        extras: dict[str, float] = {}
        viscous = 0.0
        i = 0
        for eid in self.effects:
            spec = EFFECT_SPECS[eid]
            vals = {p.name: float(theta[i + j]) for j, p in enumerate(spec.params)}
            opts: dict[str, str] = {}  # the effect's non-numeric fields
            i += len(spec.params)
            if eid == "friction":
                vals["tau_s"] = max(vals["tau_s"], vals["tau_c"])
                viscous = vals.pop("viscous", 0.0)
                v_s = vals.pop("stribeck_velocity", 0.0)
                if v_s > 0:
                    opts["model"], vals["v_s"] = "stribeck", v_s
                zeta = vals.pop("bristle_zeta", 0.0)
                if vals.get("presliding", 0.0) > 0 and vals["tau_s"] > 0:
                    k_b = vals["tau_s"] / vals["presliding"]
                    vals["bristle_damping"] = 2.0 * zeta * math.sqrt(k_b * float(self.params.J))
                else:
                    vals["presliding"] = 0.0
            elif eid == "backlash":
                vals["motor_inertia"] = 10.0 ** vals.pop("log10_motor_inertia")
                extras["contact_frequency_hz"] = vals.pop("contact_frequency_hz")
                extras["contact_zeta"] = vals.pop("contact_zeta")
                extras["backlash_sensor_side"] = vals.pop("sensor_side", 1.0)
            elif eid == "stiffness_softening":
                extras["softening_shape"] = vals.pop("shape", 1.0)
                extras["softening_knee"] = vals.pop("knee", 1.0)
            elif eid == "payload_mismatch" and "delta_inertia" in vals:
                vals["delta_inertia"] = max(vals["delta_inertia"], -float(self.params.Jp))  # Jp + dJ >= 0
            out.append(make_effect(eid, **vals, **opts))
        if viscous > 0:
            cs = next((e for e in out if isinstance(e, CableSpring)), None)
            if cs is None:
                out.append(make_effect("cable_spring", stiffness=0.0, damping=viscous))
            else:
                out[out.index(cs)] = make_effect("cable_spring", stiffness=float(cs.stiffness),
                                                 damping=float(cs.damping) + viscous, theta0=float(cs.theta0))
        return out, extras

    def named(self, theta: NDArray[np.float64]) -> dict[str, float]:
        """``{"effect.parameter": value}``."""
        return {k: float(v) for k, v in zip(self.param_names, np.asarray(theta, dtype=float))}

    def _config(self, theta: NDArray[np.float64]) -> SegmentConfig:
        key = tuple(np.round(np.asarray(theta, dtype=float), 15))
        c = self._configs.get(key)
        if c is not None:
            self._configs.move_to_end(key)
            return c
        effs, extras = self.effects_and_extras(theta)
        rig = self._rig(effs)
        by = {e.id: e for e in effs}
        fr = _effect(by, Friction, "friction")
        soft = _effect(by, StiffnessSoftening, "stiffness_softening")
        bl = _effect(by, Backlash, "backlash")
        so, sc = _effect(by, SensorOffset, "sensor_offset"), _effect(by, SensorScale, "sensor_scale")
        sn = _effect(by, SensorNonlinearity, "sensor_nonlinearity")
        N = rig.N
        n = rig.n_model_states
        ss = np.ones(n)
        ss[0] = 1e-2
        ss[1:N + 1] = 1e-4
        ss[N + 1] = 1e-1
        ss[N + 2:2 * N + 2] = 1e-3 * np.maximum(rig.model.omegas, 1.0) / 45.0
        if n > 2 * N + 2:
            ss[2 * N + 2] = 1e-4
            ss[2 * N + 3] = 1e-2
        c = SegmentConfig(
            n=n, A=np.array(rig.A), B=np.array(rig.B), th_row=np.array(rig.theta_row), wg_row=np.array(rig.wgauge_row),
            vel_row=np.array(rig.vel_row),
            scale=(float(sc.theta), float(sc.w_tip)) if sc is not None else (1.0, 1.0),
            offset=(float(so.theta), float(so.w_tip)) if so is not None else (0.0, 0.0),
            tau_max=float(rig.params.tau_max), gain=float(getattr(by.get("torque_gain"), "gain", 1.0)),
            delay=float(getattr(by.get("time_delay"), "delay", 0.0)),
            friction=(float(fr.tau_c), float(fr.tau_s), float(fr.v_s) if fr.model == "stribeck" else 0.0,
                      float(fr.bristle_stiffness), float(fr.bristle_damping))
            if fr is not None else None,
            softening=(float(soft.epsilon), float(soft.w_ref), float(rig.model.tip_gains[0]),
                       float(rig.model.omegas[0] ** 2), N + 2, extras.get("softening_shape", 1.0),
                       extras.get("softening_knee", 1.0))
            if soft is not None else None,
            backlash=(float(bl.half_gap), float(bl.motor_inertia),
                      extras.get("contact_frequency_hz", 200.0), extras.get("contact_zeta", 0.3))
            if bl is not None else None,
            state_scale=ss,
            sensor_map=sn,
            play_seen=extras.get("backlash_sensor_side", 1.0),
        )
        self._configs[key] = c
        if len(self._configs) > 64:
            self._configs.popitem(last=False)
        return c

    def _rig(self, effs: Sequence[Effect]) -> VirtualRig:
        """The rig with the effects that shape its matrices (second mode, payload, torsional mode, cable spring).

        The mode shapes (the costly part) are computed once per payload and mode count; the torsional
        and cable-spring terms are added by :meth:`VirtualRig.with_effects`, which reuses them.
        """
        by = {e.id: e for e in effs}
        modal = tuple(by[k] for k in ("second_mode", "payload_mismatch") if k in by)
        params = self.params
        bl = _effect(by, Backlash, "backlash")
        if (bl is not None and float(bl.motor_inertia) >= TWO_BODY_MIN_INERTIA
                and "stiffness_softening" not in by):
            # two bodies: the shaft's reflected inertia is part of J0, the fork keeps the rest
            params = dataclasses.replace(params, J0=max(0.0, params.J0 - float(bl.motor_inertia)))
        key = (params.J0,) + tuple(e.describe().__repr__() for e in modal)
        base = self._modal_rigs.get(key)
        if base is None:
            base = VirtualRig(params, list(modal), quantize=False)
            self._modal_rigs[key] = base
            if len(self._modal_rigs) > 64:
                self._modal_rigs.pop(next(iter(self._modal_rigs)))
        extra = [by[k] for k in ("torsional_mode", "cable_spring") if k in by]
        if not extra:
            return base
        return base.with_effects(extra)

    # ------------------------------------------------------------------ ModelFamily protocol
    def n_states(self, theta: NDArray[np.float64]) -> int:
        c = self._config(theta)
        return c.n + 2 if c.two_body else c.n

    def state_scale(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        c = self._config(theta)
        return np.concatenate([c.state_scale, [1e-3, 1e-1]]) if c.two_body else c.state_scale

    def is_linear(self, theta: NDArray[np.float64]) -> bool:
        c = self._config(theta)
        return linear_dynamics(c) and c.sensor_map is None

    def state_fit_steps(self, theta: NDArray[np.float64]) -> int:
        """Gauss-Newton steps the segment-state fit needs at most (:class:`smpc.gap.family.ModelFamily`):
        2 when the only nonlinearity is the sensors' static map, which is near the identity (on the
        independent benchmark's logs 2 and 5 steps give the same fitted candidate and gaps to 6 digits,
        in 0.9 s against 2.1 s); otherwise no limit."""
        return 2 if linear_dynamics(self._config(theta)) else 1_000_000

    def starts(self, theta_hint: dict[str, float]) -> list[NDArray[np.float64]]:
        """The default start, the specs' grid (one effect varied at a time) and data-driven hints.

        ``theta_hint["peak_hz.w_tip"]`` (the base residual's spectral peak on the gauge) seeds the
        torsional mode's frequency.
        """
        out = [self.initial.copy()]
        i = 0
        for eid in self.effects:
            spec = EFFECT_SPECS[eid]
            k = len(spec.params)
            for g in spec.grid:
                th = self.initial.copy()
                th[i:i + k] = g
                out.append(th)
            if eid == "torsional_mode" and theta_hint.get("peak_hz.w_tip"):
                f = float(np.clip(theta_hint["peak_hz.w_tip"], spec.params[0].lower, spec.params[0].upper))
                for gain in (1e-3, -1e-3):
                    th = self.initial.copy()
                    th[i:i + k] = (f, 0.02, gain)
                    out.append(th)
            i += k
        return out

    def _input_arrays(self, c: SegmentConfig, data: GapData, nsub: int) -> tuple[Any, ...]:
        """Per-sub-step input sequences for one log (cached)."""
        key = (id(data), c.tau_max, c.gain, c.delay, c.backlash, nsub)
        hit = self._inputs.get(key)
        if hit is not None and hit[0] is data:
            return hit[1]
        Ts = data.Ts
        h = Ts / nsub
        a = c.gain * np.clip(data.u[:, 0], -c.tau_max, c.tau_max)
        K = a.size
        if c.backlash is None:
            pad = int(math.ceil(c.delay / Ts)) + 2
            ap = np.concatenate([np.zeros(pad), a])
            terms: list[tuple[tuple[float, NDArray[np.float64]], ...]] = []
            for j in range(nsub):
                cj = math.floor((j * h - c.delay) / Ts + 1e-12)
                tau_j = (cj + 1) * Ts + c.delay - j * h
                k_idx = np.arange(K) + pad + cj
                if tau_j >= h - 1e-12 * Ts:
                    terms.append(((1.0, ap[k_idx]),))
                else:
                    frac = max(0.0, tau_j) / h
                    terms.append(((frac, ap[k_idx]), (1.0 - frac, ap[k_idx + 1])))
            out: tuple[Any, ...] = ("delay", terms, np.zeros(K))
        else:
            half, Jm = c.backlash[0], c.backlash[1]
            nf = max(1, int(math.ceil(h / _BACKLASH_STEP - 1e-9)))
            hf = h / nf
            tf = (np.arange(K * nsub * nf) * hf)  # fine-step start times
            src = np.floor((tf - c.delay) / Ts + 1e-9).astype(np.int64)
            af = np.where(src >= 0, a[np.clip(src, 0, K - 1)], 0.0)
            trans, play = input_only_play(af, float(half), float(Jm), float(hf), nsub * nf)
            tr = trans.reshape(K, nsub, nf).mean(axis=2)
            out = ("held", [((1.0, tr[:, j]),) for j in range(nsub)], play)
        self._inputs[key] = (data, out)
        if len(self._inputs) > 256:
            self._inputs.popitem(last=False)
        return out

    def _discretized(self, c: SegmentConfig, h: float, nsub: int, terms: Any, soft: bool) -> tuple[Any, ...]:
        """ZOH matrices over a sub-step, the two-part delayed-hold input vectors, the softening vector (cached)."""
        fr = tuple(tuple(t[0] for t in terms[j]) for j in range(nsub))
        key = (c.dynamics_key, round(h, 15), fr, soft)
        hit = self._disc.get(key)
        if hit is not None:
            self._disc.move_to_end(key)
            return hit
        A, Bv = c.A, c.B
        n = c.n
        Ad, (Bd,) = zoh_discretize(A, [Bv[:, None]], h)
        Bd = Bd[:, 0]
        mats_v: list[list[tuple[int, NDArray[np.float64]]]] = []
        for j in range(nsub):
            row: list[tuple[int, NDArray[np.float64]]] = []
            if len(terms[j]) == 1:
                row.append((0, Bd))
            else:
                f0 = terms[j][0][0]
                if f0 > 0:
                    _, (G1,) = zoh_discretize(A, [Bv[:, None]], f0 * h)
                    A2 = zoh_discretize(A, [], (1 - f0) * h)[0]
                    row.append((0, A2 @ G1[:, 0]))
                f1 = terms[j][1][0]
                if f1 > 0:
                    _, (G2,) = zoh_discretize(A, [Bv[:, None]], f1 * h)
                    row.append((1, G2[:, 0]))
            mats_v.append(row)
        Ed = None
        if soft and c.softening is not None:
            e_row = np.zeros((n, 1))
            e_row[c.softening[4], 0] = 1.0
            Ed = zoh_discretize(A, [e_row], h)[1][0][:, 0]
        out = (Ad, Bd, mats_v, Ed)
        self._disc[key] = out
        if len(self._disc) > 128:
            self._disc.popitem(last=False)
        return out

    def simulate_segments(self, theta: NDArray[np.float64], data: GapData, starts: NDArray[np.int64], length: int,
                          x0: NDArray[np.float64], *, linearize: bool = False,
                          return_state: bool = False, stepped: bool = False) -> Any:
        """Batch simulation of segments (see :meth:`smpc.gap.family.ModelFamily.simulate_segments`).

        Outputs ``[theta (rad), w_tip (m)]`` as the sensors read them (scale, offset, backlash play);
        with ``return_state`` also the state after the last sample's step, shape (B, n).
        A linear configuration is evaluated in closed form (:meth:`_linear_segments`), a nonlinear
        one (friction, softening) by the same recurrence compiled with numba
        (:func:`plants.flexible_arm.gap_kernels.stepped_segments`; with JAX, :func:`plants.flexible_arm.gap_kernels_jax.stepped_segments_jax`,
        where numba is missing); ``stepped=True`` forces the numpy recurrence (the reference both
        are tested against).
        """
        c = self._config(theta)
        if c.two_body:
            return self._two_body(c, data, np.asarray(starts, dtype=np.int64), length, np.asarray(x0, dtype=float),
                                  linearize, return_state, stepped)
        return self.simulate_segments_config(c, data, starts, length, x0, linearize=linearize,
                                             return_state=return_state, stepped=stepped)

    def simulate_segments_config(self, c: SegmentConfig, data: GapData, starts: NDArray[np.int64], length: int,
                                 x0: NDArray[np.float64], *, linearize: bool = False, return_state: bool = True,
                                 stepped: bool = False) -> Any:
        """:meth:`simulate_segments` for a resolved configuration (no two-body backlash)."""
        fric = None if linearize else c.friction
        soft = None if linearize else c.softening
        nsub = 1 if (fric is None and soft is None) else max(1, int(math.ceil(data.Ts / _MAX_SUBSTEP - 1e-9)))
        h = data.Ts / nsub
        kind, terms, play = self._input_arrays(c, data, nsub)
        n = c.n
        Ad, Bd, mats_v, Ed = self._discretized(c, h, nsub, terms, soft is not None)
        mats = [[(vec, terms[j][part][1]) for part, vec in mats_v[j]] for j in range(nsub)]
        AdT = Ad.T
        starts = np.asarray(starts, dtype=np.int64)
        Bn = starts.size
        X = np.array(x0, dtype=float).reshape(Bn, n)
        if not (fric is None and soft is None and not stepped):
            F, has_f = self._forced_increments(c, data, nsub, mats, (c.dynamics_key, round(h, 15), tuple(
                tuple(t[0] for t in terms[j]) for j in range(nsub))))
        if fric is None and soft is None and not stepped:  # linear: closed form, no loop over time
            Y, X = self._linear_segments(c, Ad, mats[0], starts, length, X, (c.dynamics_key, round(h, 15), tuple(
                t[0] for t in terms[0]), tuple(part for part, _ in mats_v[0])))
        elif not stepped and HAVE_NUMBA:
            fr = np.array((*fric, h) if fric is not None else (0.0,) * 6, dtype=float)
            sp = np.array((*soft[:4], *soft[5:7]) if soft is not None else (0.0, 1.0, 0.0, 0.0, 1.0, 1.0), dtype=float)
            Y, X = stepped_segments(X, AdT.copy(), np.column_stack([c.th_row, c.wg_row]), F, has_f,
                                    Ed if Ed is not None else np.zeros(n), np.ascontiguousarray(c.vel_row, dtype=float),
                                    np.ascontiguousarray(Bd, dtype=float), fr, sp, fric is not None, soft is not None,
                                    starts, int(length), V_STICK)
        elif not stepped and jax_ok() and (fric is None or fric[3] == 0.0):  # the JAX scan: rigid stick only
            Y, X = stepped_segments_jax(c, Ad, Bd, F, Ed, fric, soft, starts, length, X)
        else:
            Y, X = stepped_segments_numpy(c, Bd, AdT, F, has_f, Ed, fric, soft, starts, length, X, h)
        if c.backlash is not None:
            idx = starts[:, None] + np.arange(length)[None, :]
            Y[:, :, 0] += c.play_seen * play[idx]
        measured(c, Y, linearize)
        return (Y, X) if return_state else Y

    def _forced_increments(self, c: SegmentConfig, data: GapData, nsub: int, mats: Sequence[Sequence[tuple[Any, Any]]],
                           disc_key: tuple[Any, ...]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Forced increment of each sub-step for every sample of the log, (nsub, K, n), and which sub-steps
        have one (cached per log, discretisation ``disc_key`` and input: the segment fit calls it thousands of
        times)."""
        key = (disc_key, id(data), nsub, c.tau_max, c.gain, c.delay, c.backlash)
        hit = self._forced.get(key)
        if hit is not None and hit[0] is data:
            self._forced.move_to_end(key)
            return hit[1]
        F = np.zeros((nsub, data.K, c.n))
        has = np.zeros(nsub, dtype=np.bool_)
        for j in range(nsub):
            for vec, arr in mats[j]:
                F[j] += arr[:, None] * vec[None, :]
                has[j] = True
        self._forced[key] = (data, (F, has))
        if len(self._forced) > 16:
            self._forced.popitem(last=False)
        return F, has

    def _two_body(self, c: SegmentConfig, data: GapData, starts: NDArray[np.int64], length: int, x0: NDArray[np.float64],
                  linearize: bool, return_state: bool, stepped: bool) -> Any:
        """Segments with two-body backlash (:mod:`plants.flexible_arm.gap_backlash`); ``linearize``: the fork
        alone, driven by the motor torque (the shaft's two states carried unchanged)."""
        n = c.n
        if linearize:
            c_lin = self._no_backlash.get(id(c))
            if c_lin is None or c_lin[0] is not c:
                c_lin = (c, dataclasses.replace(c, backlash=None, friction=None))  # the linear fork
                self._no_backlash[id(c)] = c_lin
            Y, X = self.simulate_segments_config(c_lin[1], data, starts, length, x0[:, :n])
            return (Y, np.column_stack([X, x0[:, n:]])) if return_state else Y
        nsub = max(1, int(math.ceil(data.Ts / _TWO_BODY_STEP - 1e-9)))
        key = (id(data), c.tau_max, c.gain, c.delay, nsub)
        hit = self._tau_sub.get(key)
        if hit is None or hit[0] is not data:
            a = c.gain * np.clip(data.u[:, 0], -c.tau_max, c.tau_max)
            h = data.Ts / nsub
            t = (np.arange(data.K * nsub) * h)
            src = np.floor((t - c.delay) / data.Ts + 1e-9).astype(np.int64)
            hit = (data, np.where(src >= 0, a[np.clip(src, 0, data.K - 1)], 0.0).reshape(data.K, nsub))
            self._tau_sub[key] = hit
            if len(self._tau_sub) > 64:
                self._tau_sub.popitem(last=False)
        if c.backlash is None:  # c.two_body says there is one
            raise ValidationError("backlash", "the two-body model needs the backlash's parameters, got None")
        half, Jm, fc, zeta = c.backlash
        Y, X = two_body_segments(c.A, c.B.reshape(-1), c.th_row, c.wg_row, c.vel_row, hit[1], nsub, data.Ts / nsub,
                                 (half, Jm, fc, zeta), starts, length, x0,
                                 backend="numba" if HAVE_NUMBA and not stepped else "numpy", side=c.play_seen,
                                 friction=None if c.friction is None else c.friction[:3])
        measured(c, Y, False)
        return (Y, X) if return_state else Y


    def _linear_segments(self, c: SegmentConfig, Ad: NDArray[np.float64],
                         terms: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]], starts: NDArray[np.int64],
                         length: int, X0: NDArray[np.float64], key: tuple[Any, ...]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Segments of a linear configuration in closed form (:func:`plants.flexible_arm.gap_segments.linear_segments`),
        its tables cached per linear part (:attr:`SegmentConfig.dynamics_key`), sub-step, input terms (``key``) and
        length."""
        L = int(length)
        ck = key + (L,)
        hit = self._lin.get(ck)
        if hit is not None:
            self._lin.move_to_end(ck)
            tables = hit
        else:
            tables = linear_segment_tables(c, Ad, [vec for vec, _arr in terms], L)
            self._lin[ck] = tables
            if len(self._lin) > 64:
                self._lin.popitem(last=False)
        return linear_segments(tables, terms, starts, L, X0)
