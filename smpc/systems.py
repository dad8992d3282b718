"""Linear time-invariant models: the one model type every layer shares.

An :class:`LTISystem` is

    continuous (``Ts is None``):  x' = A x + B u + F w,   y = C x + D u
    discrete   (``Ts > 0``):      x+ = A x + B u + F w,   y = C x + D u

with ``w`` the process disturbance (the stochastic MPC of chapter 6 writes
``x+ = A x + B u + F w``, thesis (6.1)). Matrices are stored as read-only
float arrays; construction checks every shape and names the wrong argument.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.validation import as_matrix, positive_int, real_scalar, square_matrix

__all__ = ["LTISystem", "StateInputSizes", "IntegralAugmentation", "augment_integral", "zoh_discretize"]

# the default of LTISystem's metadata: read-only, so one shared default cannot be changed (it is copied)
_NO_METADATA: Mapping[str, Any] = MappingProxyType({})


def _names(field_name: str, given: Sequence[str] | None, count: int, prefix: str) -> tuple[str, ...]:
    if given is None:
        return tuple(f"{prefix}{i}" for i in range(count))
    names = tuple(str(s) for s in given)
    if len(names) != count:
        raise ValidationError(field_name, f"expected {count} names, got {len(names)}")
    if len(set(names)) != len(names):
        raise ValidationError(field_name, "names must be unique")
    return names


class StateInputSizes:
    """``n_states`` and ``n_inputs`` read off a model's ``A`` (n, n) and ``B`` (n, m), for the classes that hold
    them (:class:`LTISystem`, :class:`smpc.qp.condensed.MPCProblem`)."""

    A: NDArray[np.float64]
    B: NDArray[np.float64]

    @property
    def n_states(self) -> int:
        """Number of states ``n``."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of control inputs ``m``."""
        return self.B.shape[1]


@dataclass(frozen=True, eq=False, init=False)
class LTISystem(StateInputSizes):
    """A linear time-invariant state-space model, continuous or discrete.

    Parameters
    ----------
    A : (n, n) array
        State matrix.
    B : (n, m) array
        Control input matrix.
    C : (p, n) array, optional
        Output matrix; identity (all states measured) when omitted.
    D : (p, m) array, optional
        Feedthrough; zeros when omitted.
    F : (n, q) array, optional
        Disturbance input matrix of ``F w`` (thesis (6.1)); ``n x 0`` when omitted.
    Ts : float or None
        Sample time in seconds; ``None`` for a continuous-time model.
    state_names, input_names, output_names, disturbance_names : sequence of str, optional
        Labels used in tables, plots and error messages.
    """

    # the attributes as construction leaves them: every matrix and name tuple filled in (the defaults of
    # the optional arguments are applied in __init__), so only ``Ts`` can be None
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: NDArray[np.float64]
    F: NDArray[np.float64]
    Ts: float | None
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    metadata: dict[str, Any]

    def __init__(
        self, A: ArrayLike, B: ArrayLike, C: ArrayLike | None = None, D: ArrayLike | None = None,
        F: ArrayLike | None = None, Ts: float | None = None, state_names: Sequence[str] | None = None,
        input_names: Sequence[str] | None = None, output_names: Sequence[str] | None = None,
        disturbance_names: Sequence[str] | None = None, metadata: Mapping[str, Any] = _NO_METADATA,
    ) -> None:
        A_ = square_matrix("A", A)
        n = A_.shape[0]
        if n == 0:
            raise ValidationError("A", "the system needs at least one state")
        B_ = as_matrix("B", B, rows=n)
        m = B_.shape[1]
        C_ = as_matrix("C", np.eye(n) if C is None else C, cols=n)
        p = C_.shape[0]
        D_ = as_matrix("D", np.zeros((p, m)) if D is None else D, rows=p, cols=m)
        F_ = as_matrix("F", np.zeros((n, 0)) if F is None else F, rows=n)
        Ts_ = None if Ts is None else real_scalar("Ts", Ts, positive=True)
        set_ = object.__setattr__
        set_(self, "A", A_)
        set_(self, "B", B_)
        set_(self, "C", C_)
        set_(self, "D", D_)
        set_(self, "F", F_)
        set_(self, "Ts", Ts_)
        set_(self, "state_names", _names("state_names", state_names, n, "x"))
        set_(self, "input_names", _names("input_names", input_names, m, "u"))
        set_(self, "output_names", _names("output_names", output_names, p, "y"))
        set_(self, "disturbance_names", _names("disturbance_names", disturbance_names, F_.shape[1], "w"))
        set_(self, "metadata", dict(metadata))

    # --- sizes (n_states, n_inputs: StateInputSizes) ----------------------------
    @property
    def n_outputs(self) -> int:
        """Number of outputs ``p``."""
        return self.C.shape[0]

    @property
    def n_disturbances(self) -> int:
        """Number of disturbance inputs ``q`` (columns of ``F``)."""
        return self.F.shape[1]

    @property
    def is_discrete(self) -> bool:
        """True for a sampled model (``Ts`` set)."""
        return self.Ts is not None

    def poles(self) -> NDArray[np.inexact[Any]]:
        """Eigenvalues of ``A`` (rad/s for continuous, z-plane for discrete).

        A real array when every eigenvalue is real, a complex one otherwise (``numpy.linalg.eigvals``).
        """
        return np.linalg.eigvals(self.A)

    # --- transformations -------------------------------------------------------
    def discretize(self, Ts: float) -> "LTISystem":
        """Exact zero-order-hold discretisation at sample time ``Ts`` [s].

        Both ``u`` and ``w`` are held constant over a sample, so
        ``Ad = e^{A Ts}``, ``[Bd, Fd] = int_0^Ts e^{A s} ds [B, F]``, computed
        from one block matrix exponential (Van Loan). ``C`` and ``D`` are kept.
        """
        if self.is_discrete:
            raise ValidationError("Ts", "the system is already discrete; discretise the continuous model instead")
        Ts = real_scalar("Ts", Ts, positive=True)
        Ad, (Bd, Fd) = zoh_discretize(self.A, [self.B, self.F], Ts)
        return LTISystem(
            Ad, Bd, self.C, self.D, Fd, Ts,
            self.state_names, self.input_names, self.output_names, self.disturbance_names,
            {**self.metadata, "discretization": "zoh"},
        )

    def with_outputs(self, C: ArrayLike, D: ArrayLike | None = None, names: Sequence[str] | None = None) -> "LTISystem":
        """Same dynamics with another output map."""
        return LTISystem(self.A, self.B, C, D, self.F, self.Ts, self.state_names, self.input_names,
                         None if names is None else tuple(names), self.disturbance_names, self.metadata)

    def with_disturbance(self, F: ArrayLike, names: Sequence[str] | None = None) -> "LTISystem":
        """Same dynamics with another disturbance input matrix ``F``."""
        return LTISystem(self.A, self.B, self.C, self.D, F, self.Ts, self.state_names, self.input_names,
                         self.output_names, None if names is None else tuple(names), self.metadata)

    # --- python-control interoperability (optional dependency) ----------------
    def to_control(self) -> Any:
        """Convert to ``control.StateSpace`` (inputs ``u`` only; ``F`` is dropped).

        Raises
        ------
        ImportError
            When python-control is not installed (``pip install smpc-arm[control]``).
        """
        control = _import_control()
        dt = 0 if self.Ts is None else self.Ts
        return control.ss(self.A, self.B, self.C, self.D, dt,
                          inputs=list(self.input_names), outputs=list(self.output_names),
                          states=list(self.state_names))

    @classmethod
    def from_control(cls, sys: Any) -> "LTISystem":
        """Build from a ``control.StateSpace`` (``dt = 0`` means continuous)."""
        _import_control()
        dt = sys.dt
        Ts = None if (dt is None or dt == 0) else (None if dt is True else float(dt))
        if dt is True:
            raise ValidationError("sys.dt", "a discrete system with unspecified sample time (dt=True) cannot be converted")
        kw: dict[str, Any] = {}
        try:
            kw = dict(state_names=tuple(sys.state_labels), input_names=tuple(sys.input_labels),
                      output_names=tuple(sys.output_labels))
        except AttributeError:
            pass
        return cls(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D), None, Ts, **kw)

    def __repr__(self) -> str:  # pragma: no cover - cosmetic
        kind = "continuous" if self.Ts is None else f"discrete, Ts={self.Ts:g} s"
        return (f"LTISystem({kind}, n={self.n_states}, m={self.n_inputs}, p={self.n_outputs}, "
                f"q={self.n_disturbances}, states={list(self.state_names)})")


def _import_control() -> Any:
    try:
        import control
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("python-control is an optional dependency: pip install 'smpc-arm[control]'") from exc
    return control


def zoh_discretize(A: ArrayLike, inputs: Sequence[ArrayLike], Ts: float) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """Exact zero-order-hold discretisation of ``x' = A x + sum_k B_k u_k``.

    Parameters
    ----------
    A : (n, n) array
        Continuous state matrix.
    inputs : sequence of (n, m_k) arrays
        Input matrices, each discretised for a piecewise-constant input.
    Ts : float
        Sample time [s].

    Returns
    -------
    Ad : (n, n) array
        ``expm(A Ts)``.
    Bd : list of (n, m_k) arrays
        ``int_0^Ts expm(A s) ds @ B_k`` for each input matrix.
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    Bs = [as_matrix(f"inputs[{k}]", B, rows=n) for k, B in enumerate(inputs)]
    widths = [B.shape[1] for B in Bs]
    mtot = sum(widths)
    Ts = real_scalar("Ts", Ts, positive=True)
    M = np.zeros((n + mtot, n + mtot))
    M[:n, :n] = A
    if mtot:
        M[:n, n:] = np.hstack(Bs)
    E = scipy.linalg.expm(M * Ts)
    Ad = E[:n, :n].copy()
    out: list[NDArray[np.float64]] = []
    col = n
    for w in widths:
        out.append(E[:n, col:col + w].copy())
        col += w
    return Ad, out


@dataclass(frozen=True, eq=False)
class IntegralAugmentation:
    """A model augmented with the integral of a tracking error.

    The augmented state is ``[x; z]`` with ``z' = r - y_k`` (continuous) or the
    exact ZOH discretisation of it, where ``y_k = C[k] x`` is the integrated
    output and ``r`` the reference (held constant over a sample).

    Attributes
    ----------
    system : LTISystem
        Augmented model (n+1 states, same inputs). Its outputs are the original
        outputs (``C`` padded with a zero column) plus the integral state.
    ref_matrix : (n+1, 1) array
        Input matrix of the reference ``r`` (exact ZOH when discrete).
    output_index : int
        Index ``k`` of the integrated output.
    """

    system: LTISystem
    ref_matrix: NDArray[np.float64]
    output_index: int

    def discretize(self, Ts: float) -> "IntegralAugmentation":
        """Exact ZOH discretisation of the augmented model, reference included."""
        s = self.system
        if s.is_discrete:
            raise ValidationError("Ts", "the augmentation is already discrete")
        Ad, (Bd, Fd, Rd) = zoh_discretize(s.A, [s.B, s.F, self.ref_matrix], Ts)
        sysd = LTISystem(Ad, Bd, s.C, s.D, Fd, real_scalar("Ts", Ts, positive=True), s.state_names,
                         s.input_names, s.output_names, s.disturbance_names,
                         {**s.metadata, "discretization": "zoh"})
        return IntegralAugmentation(sysd, Rd, self.output_index)


def augment_integral(system: LTISystem, output_index: int = 0, *, name: str | None = None) -> IntegralAugmentation:
    """Append the integral of the tracking error of one output (used in 4.7.3, Comparison 5).

    Continuous ``system``: ``z' = r - C[k] x``. Discrete: the continuous
    augmentation cannot be recovered from a sampled model, so the forward-Euler
    accumulator ``z+ = z + Ts (r - C[k] x)`` is used; to get the exact one,
    augment the continuous model and then call :meth:`IntegralAugmentation.discretize`.

    Parameters
    ----------
    system : LTISystem
        Model to augment (``D[k]`` must be zero).
    output_index : int
        Which output's error to integrate (0 = the first output).
    name : str, optional
        Name of the new state (default ``"int_e_<output name>"``).
    """
    k = positive_int("output_index", output_index, minimum=0)
    if k >= system.n_outputs:
        raise ValidationError("output_index", f"expected 0..{system.n_outputs - 1}, got {k}")
    if np.any(system.D[k] != 0):
        raise ValidationError("output_index", "the integrated output must have no feedthrough (D row is nonzero)")
    n, m, q = system.n_states, system.n_inputs, system.n_disturbances
    ck = system.C[k:k + 1, :]
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = system.A
    B = np.vstack([system.B, np.zeros((1, m))])
    F = np.vstack([system.F, np.zeros((1, q))])
    R = np.zeros((n + 1, 1))
    if system.Ts is not None:  # discrete (is_discrete, spelled so that the type checker narrows Ts)
        Ts = float(system.Ts)
        A[n, :n] = -Ts * ck
        A[n, n] = 1.0
        R[n, 0] = Ts
    else:
        A[n, :n] = -ck
        R[n, 0] = 1.0
    zname = name or f"int_e_{system.output_names[k]}"
    C = np.vstack([np.hstack([system.C, np.zeros((system.n_outputs, 1))]), np.eye(1, n + 1, n)])
    D = np.vstack([system.D, np.zeros((1, m))])
    aug = LTISystem(A, B, C, D, F, system.Ts, system.state_names + (zname,), system.input_names,
                    system.output_names + (zname,), system.disturbance_names,
                    {**system.metadata, "integral_of_output": system.output_names[k]})
    R.setflags(write=False)
    return IntegralAugmentation(aug, R, k)
