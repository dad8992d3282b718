"""``smpc rt build --config FILE --out DIR``: a TOML configuration -> the C bundle of :mod:`rt.codegen`.

Configuration (every table and key optional; the defaults are the arm example of thesis 6.6,
:class:`experiments.chapter6.Chapter6Config`)::

    [problem]
    example = "chapter6"     # the only problem shipped: the one-mode arm of 6.6
    params = "default"       # arm parameter set (name or file)
    Ts = 0.02                # s
    W = 4e-4                 # (N m)^2, torque noise variance
    N = 20                   # horizon
    p = 0.6                  # every chance-constraint probability
    p_xf = 0.6               # terminal probability (6.4)

    [kalman]
    Rn = [1e-6, 1e-6]        # measurement variances: theta [rad^2], w_tip [m^2]
    Qn_scale = 1.0           # process noise Qn = Qn_scale F W F' + 1e-12 I (state form)

    [codegen]
    tau_max = 0.124          # N m, output clamp
    max_iter = 400           # QP iteration cap per level
    max_bad = 3              # stale / non-finite samples before the safe state latches
    max_fail = 25            # consecutive fallbacks before the safe state latches
    certificates = 8         # Farkas certificates the ladder stores per level at run time
    offline_certificates = 32  # at most this many per level computed at build time (rt/certificates.py)
    certificate_rays = 128   # directions tried per level for them
    certificate_seed = 0     # seed of those directions

An unknown table or key, or a bad value, is refused with a :class:`~smpc.errors.ValidationError`
naming it (``problem.W``).
"""

from __future__ import annotations

import math
import shutil
import subprocess
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rt.binding import CFLAGS, BuildError, compile_shared
from rt.codegen import CodegenOptions, generate_bundle
from smpc.constraints import ChanceConstraint
from smpc.errors import ValidationError
from smpc.kalman import KalmanGains, steady_state_kalman
from smpc.tightened import TightenedConfig, TightenedSMPC

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ["ProblemConfig", "KalmanConfig", "BuildConfig", "BuildResult", "load_build_config", "make_controller",
           "build_bundle", "compile_bundle"]


def _pos(field_name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ValidationError(field_name, f"expected a positive finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class ProblemConfig:
    """Which problem is exported (fields: module docstring, ``[problem]``)."""

    example: str = "chapter6"
    params: str = "default"
    Ts: float = 0.02
    W: float = 4e-4
    N: int = 20
    p: float = 0.6
    p_xf: float = 0.6

    def __post_init__(self) -> None:
        if self.example != "chapter6":
            raise ValidationError("problem.example", f"only 'chapter6' is shipped, got {self.example!r}")
        if not isinstance(self.params, str):
            raise ValidationError("problem.params", f"expected a parameter-set name or file, got {self.params!r}")
        _pos("problem.Ts", self.Ts)
        _pos("problem.W", self.W)
        if isinstance(self.N, bool) or not isinstance(self.N, int) or self.N < 1:
            raise ValidationError("problem.N", f"expected a positive integer, got {self.N!r}")
        for name in ("p", "p_xf"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 1:
                raise ValidationError(f"problem.{name}", f"expected a probability in (0, 1], got {v!r}")


@dataclass(frozen=True)
class KalmanConfig:
    """Steady-state filter (``[kalman]``)."""

    Rn: tuple[float, ...] = (1e-6, 1e-6)
    Qn_scale: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.Rn, tuple) or not self.Rn:
            raise ValidationError("kalman.Rn", f"expected a list of variances, got {self.Rn!r}")
        for v in self.Rn:
            _pos("kalman.Rn", v)
        _pos("kalman.Qn_scale", self.Qn_scale)


@dataclass(frozen=True)
class BuildConfig:
    """The whole build configuration."""

    problem: ProblemConfig = field(default_factory=ProblemConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    codegen: CodegenOptions = field(default_factory=CodegenOptions)


@dataclass(frozen=True)
class BuildResult:
    """What :func:`build_bundle` produced (``library`` / ``executable`` are None when not compiled)."""

    out: Path
    controller: TightenedSMPC
    kalman: KalmanGains
    library: Path | None
    executable: Path | None
    authentication: bool = False  # smpc_rt was linked with OpenSSL: the rig protocol's tags (--key-file)


_TABLES = {"problem": ProblemConfig, "kalman": KalmanConfig, "codegen": CodegenOptions}


def _from_table(name: str, cls: type[DataclassInstance], data: Any) -> Any:
    if not isinstance(data, dict):
        raise ValidationError(name, f"expected a table, got {type(data).__name__}")
    known = set(cls.__dataclass_fields__)
    for k in data:
        if k not in known:
            raise ValidationError(f"{name}.{k}", f"unknown key; expected one of {sorted(known)}")
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()}
    try:
        return cls(**kw)
    except ValidationError as exc:
        if exc.field.startswith(name + "."):
            raise
        raise ValidationError(f"{name}.{exc.field}", str(exc).split(": ", 1)[-1]) from exc


def load_build_config(path: str | Path | None) -> BuildConfig:
    """Read a TOML build configuration (``None``: the defaults)."""
    if path is None:
        return BuildConfig()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError as exc:
        raise ValidationError("config", f"{p} does not exist") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ValidationError("config", f"{p} is not valid TOML: {exc}") from exc
    for k in data:
        if k not in _TABLES:
            raise ValidationError(k, f"unknown table; expected one of {sorted(_TABLES)}")
    parts = {k: _from_table(k, cls, data.get(k, {})) for k, cls in _TABLES.items()}
    return BuildConfig(**parts)


#: The example of thesis 6.6 (REFERENCE.md section 3): weights and bounds of the exported problem. The same
#: numbers as :class:`experiments.chapter6.Chapter6Config`'s defaults (tested), kept here because rt does not
#: import experiments.
CHAPTER6_EXAMPLE: dict[str, Any] = {"Qdiag": (50.0, 1.0, 1.0, 1.0), "R": 100.0, "chi1_min": -math.pi,
                                    "chi1_max": 0.5236, "chi2_max": 0.0021, "chi4_max": 0.02, "tau_max": 0.124}


def make_controller(cfg: BuildConfig) -> tuple[TightenedSMPC, KalmanGains]:
    """The :class:`TightenedSMPC` and the steady-state Kalman filter of a configuration."""
    from plants.flexible_arm.model import ArmModel
    from plants.flexible_arm.params import resolve_parameters

    pc = cfg.problem
    params = resolve_parameters(pc.params)  # a set's name or a .toml/.json file (a str: ProblemConfig checks it)
    sysd = ArmModel(params, 1).discrete(pc.Ts)
    ex = CHAPTER6_EXAMPLE
    cons = (ChanceConstraint.box(0, ex["chi1_min"], ex["chi1_max"], pc.p, size=4)
            + ChanceConstraint.box(1, -ex["chi2_max"], ex["chi2_max"], pc.p, size=4)
            + ChanceConstraint.box(3, -ex["chi4_max"], ex["chi4_max"], pc.p, size=4)
            + ChanceConstraint.box(0, -ex["tau_max"], ex["tau_max"], pc.p, size=1, on="input"))
    ctrl = TightenedSMPC(sysd, [[pc.W]], np.diag(ex["Qdiag"]), [[ex["R"]]], cons, TightenedConfig(N=pc.N, p_xf=pc.p_xf))
    Rn = cfg.kalman.Rn
    if len(Rn) != sysd.n_outputs:
        raise ValidationError("kalman.Rn", f"expected {sysd.n_outputs} variances (one per output), got {len(Rn)}")
    Qn = cfg.kalman.Qn_scale * sysd.F @ (pc.W * np.eye(sysd.n_disturbances)) @ sysd.F.T + 1e-12 * np.eye(sysd.n_states)
    kf = steady_state_kalman(sysd.A, sysd.C, Qn, np.diag(Rn))
    return ctrl, kf


_OPENSSL_PROBE = ('#include <openssl/hmac.h>\nint main(void){unsigned char m[32];unsigned int n;'
                  'return !HMAC(EVP_sha256(),"k",1,(const unsigned char*)"",0,m,&n);}\n')
#: what the build says when smpc_rt is built without authentication
NO_OPENSSL = ("OpenSSL's libcrypto (openssl/hmac.h, -lcrypto) was not found: smpc_rt is built WITHOUT the rig "
              "protocol's authentication (--key-file is refused); install libssl-dev to have it")


def openssl_flags(cc: str) -> tuple[str, ...]:
    """``("-DRIG_HAVE_OPENSSL", "-lcrypto")`` when ``cc`` compiles and links an HMAC-SHA256 call, else ``()``."""
    proc = subprocess.run([cc, "-x", "c", "-", "-o", "/dev/null", "-lcrypto"], input=_OPENSSL_PROBE,
                          capture_output=True, text=True)
    return ("-DRIG_HAVE_OPENSSL", "-lcrypto") if proc.returncode == 0 else ()


def compile_bundle(out: str | Path) -> tuple[Path, Path]:
    """Build ``smpc_rt`` and ``libsmpc_ctrl.so`` with ``make`` (or gcc directly when make is missing).

    ``smpc_rt`` is linked with OpenSSL's libcrypto when the compiler finds it (the rig protocol's tags);
    otherwise a warning (:data:`NO_OPENSSL`) says it is built without authentication.
    """
    o = Path(out)
    if shutil.which("make"):
        proc = subprocess.run(["make", "-C", str(o)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"make failed:\n{proc.stdout}\n{proc.stderr}")
        if "libcrypto NOT found" in proc.stdout:
            warnings.warn(NO_OPENSSL, stacklevel=2)
        return o / "libsmpc_ctrl.so", o / "smpc_rt"
    lib = compile_shared(o)
    from rt.binding import c_compiler

    exe = o / "smpc_rt"
    srcs = ["main.c", "rig_udp.c", "problem_data.c", "smpc_qp.c", "smpc_ctrl.c"]
    auth = openssl_flags(c_compiler())
    if not auth:
        warnings.warn(NO_OPENSSL, stacklevel=2)
    proc = subprocess.run([c_compiler(), *CFLAGS, *auth[:1], "-o", str(exe), *[str(o / s) for s in srcs], "-lm", *auth[1:]],
                          capture_output=True, text=True)
    if proc.returncode != 0 or proc.stderr.strip():
        raise BuildError(f"compilation of smpc_rt failed:\n{proc.stderr}")
    return lib, exe


def build_bundle(cfg: BuildConfig, out: str | Path, *, compile: bool = True) -> BuildResult:
    """Write (and by default compile) the bundle of ``cfg`` into ``out``."""
    ctrl, kf = make_controller(cfg)
    o = generate_bundle(ctrl, kf, out, cfg.codegen, metadata={"problem": cfg.problem.__dict__,
                                                               "kalman": {"Rn": list(cfg.kalman.Rn),
                                                                          "Qn_scale": cfg.kalman.Qn_scale}})
    lib = exe = None
    if compile:
        lib, exe = compile_bundle(o)
    return BuildResult(o, ctrl, kf, lib, exe, exe is not None and _linked_with_libcrypto(exe))


def _linked_with_libcrypto(exe: Path) -> bool:
    """Whether ``smpc_rt`` carries the tag code (its ``rig_udp.c`` was compiled with ``RIG_HAVE_OPENSSL``)."""
    return b"HMAC" in exe.read_bytes()
