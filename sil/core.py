"""The firmware control core in Python: ctypes binding (libgear_core_{float,fixed,double}.so), and the
core fed in CAN counts exactly as the application layer (firmware/app/gear_app.c) feeds it.

The shared libraries are the same sources as the application images' static libraries, built by
the host CMake build (``firmware/core/CMakeLists.txt``). This module mirrors the config, input and
output structs of ``gear_ctrl.h`` and checks the mirror against ``gear_core_abi()`` at load time,
so a change of the C structs fails loudly instead of corrupting memory.

Variants: ``float`` (single precision, the FPU images), ``fixed`` (Q4.27 int32, no floating
point in the step) and ``double`` (host-only reference of the float code in double precision).
Values cross the boundary in physical units: ``Controller.step`` converts to the core's type
(``float`` / ``double`` as is, ``fixed`` by rounding to Q4.27 with saturation, exactly as
``gear_num_from_double`` does) and back.
"""

from __future__ import annotations

import ctypes as C
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("float", "fixed", "double")
MODE_OFF, MODE_GPC, MODE_SMC = 0, 1, 2
SMC_SAT, SMC_TANH, SMC_SIGN = 0, 1, 2
FLAG_SATURATED, FLAG_FAULT, FLAG_QP_CAPPED, FLAG_QP_ACTIVE, FLAG_INFEASIBLE = 0x01, 0x02, 0x04, 0x08, 0x10
EINVAL, ESINGULAR, ENONFINITE, ERANGE = 1, 2, 3, 4


class CoreError(RuntimeError):
    """The core library is missing, mismatched, or returned an error code."""


#: Controller settings a run may change (gear_fw --gpc-d ... and the offline loop): key ->
#: (controller, field of gear_gpc_cfg_t / gear_smc_cfg_t below). The GPC's model delay d, control
#: weight lambda (the paper's alpha) and outer x gain, its constraints; the SMC's reaching gain k and
#: boundary layer phi. The firmware checks every value at init (gear_ctrl_init).
TUNING_FIELDS: dict[str, tuple[str, str]] = {
    "gpc_d": ("gpc", "d"),
    "gpc_lambda": ("gpc", "lambda_"),
    "gpc_x_gain": ("gpc", "x_gain"),
    "gpc_constrained": ("gpc", "constrained"),
    "gpc_u_max": ("gpc", "u_max"),
    "gpc_du_max": ("gpc", "du_max"),
    "gpc_qp_iter_max": ("gpc", "qp_iter_max"),
    "smc_k": ("smc", "k"),
    "smc_phi": ("smc", "phi"),
}
#: The tuning keys whose values are whole numbers.
TUNING_INTEGERS = frozenset({"gpc_d", "gpc_constrained", "gpc_qp_iter_max"})


def build_dir() -> Path:
    """The CMake build holding the libraries: $GEAR_BUILD, else <repo>/build."""
    return Path(os.environ.get("GEAR_BUILD", ROOT / "build"))


class _Limits:
    def __init__(self, lib: C.CDLL) -> None:
        abi = lib.gear_core_abi
        self.na = abi(9)
        self.nb = abi(10)
        self.d = abi(11)
        self.n2 = abi(12)
        self.nu = abi(13)
        self.qp_iter = abi(14)


def _structs(lim: _Limits, real: type) -> dict[str, type]:
    ny, ndu, nc = lim.na + 1, lim.nb + lim.d, 2 * lim.nu - 1

    class GpcCfg(C.Structure):
        _fields_ = [
            ("na", C.c_uint8),
            ("nb", C.c_uint8),
            ("a", C.c_double * (lim.na + 1)),
            ("b", C.c_double * (lim.nb + 1)),
            ("d", C.c_uint8),
            ("n1", C.c_uint8),
            ("n2", C.c_uint8),
            ("nu", C.c_uint8),
            ("lambda_", C.c_double),
            ("x_gain", C.c_double),
            ("u_max", C.c_double),
            ("du_max", C.c_double),
            ("constrained", C.c_uint8),
            ("qp_iter_max", C.c_uint16),
        ]

    class SmcCfg(C.Structure):
        _fields_ = [
            ("lambda_", C.c_double),
            ("k", C.c_double),
            ("phi", C.c_double),
            ("u_max", C.c_double),
            ("c", C.c_double),
            ("k3", C.c_double),
            ("law", C.c_int),
        ]

    class CtrlCfg(C.Structure):
        _fields_ = [("mode", C.c_int), ("gpc", GpcCfg), ("smc", SmcCfg)]

    class Design(C.Structure):
        _fields_ = [
            ("rows", C.c_uint8),
            ("nu", C.c_uint8),
            ("ndy", C.c_uint8),
            ("ndu", C.c_uint8),
            ("k_row", C.c_double * lim.n2),
            ("kw", C.c_double * lim.nu),
            ("ky", (C.c_double * ny) * lim.nu),
            ("kdu", (C.c_double * ndu) * lim.nu),
            ("hinv", (C.c_double * lim.nu) * lim.nu),
            ("h", (C.c_double * lim.nu) * lim.nu),
        ]

    class Qp(C.Structure):  # gear_gpc_qp_t
        _fields_ = [
            ("nu", C.c_uint8),
            ("nc", C.c_uint8),
            ("ustar", C.c_double * lim.nu),
            ("u_prev", C.c_double),
            ("a", (C.c_double * lim.nu) * nc),
            ("lo", C.c_double * nc),
            ("hi", C.c_double * nc),
            ("infeasible", C.c_uint8),
        ]

    class Issue(C.Structure):  # gear_cfg_issue_t
        _fields_ = [
            ("param", C.c_char_p),
            ("value", C.c_double),
            ("min", C.c_double),
            ("max", C.c_double),
            ("why", C.c_char_p),
            ("code", C.c_int),
        ]

    class In(C.Structure):
        _fields_ = [("x", real), ("y", real), ("w", real), ("u_applied", real)]

    class Out(C.Structure):
        _fields_ = [("u", real), ("flags", C.c_uint16), ("iterations", C.c_uint16)]

    return {
        "GpcCfg": GpcCfg,
        "SmcCfg": SmcCfg,
        "CtrlCfg": CtrlCfg,
        "Design": Design,
        "In": In,
        "Out": Out,
        "Qp": Qp,
        "Issue": Issue,
    }


class Core:
    """One loaded variant of the core library."""

    def __init__(self, variant: str = "float", build: Path | None = None) -> None:
        if variant not in VARIANTS:
            raise CoreError(f"variant must be one of {VARIANTS}, got {variant!r}")
        path = (build or build_dir()) / "firmware" / "core" / f"libgear_core_{variant}.so"
        if not path.exists():
            raise CoreError(f"{path} not found: build the firmware first (./gear build, or set GEAR_BUILD)")
        self.variant = variant
        self.path = path
        lib = C.CDLL(str(path))
        self.lib = lib
        lib.gear_core_abi.restype = C.c_uint32
        lib.gear_core_abi.argtypes = [C.c_uint]
        flags = lib.gear_core_abi(0)
        self.fixed = bool(flags & 1)
        want = {"float": 0, "fixed": 1, "double": 2}[variant]
        if flags != want:
            raise CoreError(f"{path}: build flags {flags} do not match variant {variant!r}")
        self.real = C.c_int32 if self.fixed else (C.c_double if flags & 2 else C.c_float)
        self.limits = _Limits(lib)
        self.q_sig = int(lib.gear_core_abi(15))  # GEAR_Q_SIG (fixed build), else 0
        self._scale = float(1 << self.q_sig)
        s = _structs(self.limits, self.real)
        self.GpcCfg, self.SmcCfg, self.CtrlCfg = s["GpcCfg"], s["SmcCfg"], s["CtrlCfg"]
        self.Design, self.In, self.Out = s["Design"], s["In"], s["Out"]
        self.Qp, self.Issue = s["Qp"], s["Issue"]
        checks = (
            (1, self.CtrlCfg),
            (3, self.In),
            (4, self.Out),
            (5, self.Design),
            (16, self.Qp),
            (17, self.Issue),
        )
        for what, cls in checks:
            if C.sizeof(cls) != lib.gear_core_abi(what):
                raise CoreError(
                    f"{path}: struct mirror {cls.__name__} is {C.sizeof(cls)} bytes, C says "
                    f"{lib.gear_core_abi(what)}: sil/core.py is out of date with gear_ctrl.h"
                )
        self.sizeof_ctrl = lib.gear_core_abi(2)
        self.sizeof_gpc = lib.gear_core_abi(6)
        self.sizeof_smc = lib.gear_core_abi(7)
        self.offsetof_gpc = lib.gear_core_abi(18)
        p = C.POINTER
        vp = C.c_void_p
        lib.gear_ctrl_default_cfg.argtypes = [p(self.CtrlCfg)]
        lib.gear_ctrl_default_cfg.restype = None
        lib.gear_ctrl_init.argtypes = [vp, p(self.CtrlCfg)]
        lib.gear_ctrl_step.argtypes = [vp, p(self.In), p(self.Out)]
        lib.gear_ctrl_set_mode.argtypes = [vp, C.c_int]
        lib.gear_ctrl_reset.argtypes = [vp]
        lib.gear_ctrl_reset.restype = None
        lib.gear_ctrl_memory_size.argtypes = [vp]
        lib.gear_ctrl_memory_size.restype = C.c_uint
        lib.gear_ctrl_memory_get.argtypes = [vp, p(C.c_double), C.c_uint]
        lib.gear_ctrl_memory_set.argtypes = [vp, p(C.c_double), C.c_uint]
        lib.gear_gpc_design.argtypes = [p(self.GpcCfg), p(self.Design)]
        lib.gear_ctrl_fault_count.argtypes = [vp]
        lib.gear_ctrl_fault_count.restype = C.c_uint32
        for name in ("gear_ctrl_init", "gear_ctrl_step", "gear_ctrl_set_mode", "gear_gpc_design"):
            getattr(lib, name).restype = C.c_int
        for name in ("gear_ctrl_memory_get", "gear_ctrl_memory_set"):
            getattr(lib, name).restype = C.c_int
        lib.gear_ctrl_cfg_check.argtypes = [p(self.CtrlCfg), p(self.Issue)]
        lib.gear_ctrl_cfg_check.restype = C.c_int
        lib.gear_gpc_qp_last.argtypes = [vp, p(self.Qp)]
        lib.gear_gpc_qp_last.restype = C.c_int
        real_p = p(self.real)
        lib.gear_gpc_qp_solve.argtypes = [vp, real_p, self.real, p(C.c_uint16), p(C.c_uint16)]
        lib.gear_gpc_qp_solve.restype = self.real
        dp = p(C.c_double)
        u16p = p(C.c_uint16)
        lib.gear_gpc_qp_solve_batch.argtypes = [vp, C.c_uint, dp, dp, C.c_int, dp, u16p, u16p, dp, dp, dp]
        lib.gear_gpc_qp_solve_batch.restype = C.c_int

    # -- conversions (mirror gear_num_from_double / gear_num_to_double) --
    def to_real(self, v: float) -> float | int:
        if not self.fixed:
            return v
        s = v * self._scale
        if math.isnan(s):
            return 0
        if s >= 2147483647.0:
            return 2147483647
        if s <= -2147483648.0:
            return -2147483648
        return int(s + 0.5) if s >= 0 else -int(-s + 0.5)

    def from_real(self, v: float | int) -> float:
        return v / self._scale if self.fixed else float(v)

    def check_config(self, cfg: C.Structure) -> CfgIssue | None:
        """gear_ctrl_cfg_check: None when gear_ctrl_init accepts cfg, else the refused parameter."""
        issue = self.Issue()
        rc = self.lib.gear_ctrl_cfg_check(C.byref(cfg), C.byref(issue))
        if rc == 0:
            return None
        return CfgIssue(
            param=(issue.param or b"?").decode(),
            value=issue.value,
            min=issue.min,
            max=issue.max,
            why=(issue.why or b"").decode(),
            code=rc,
        )

    def default_config(self) -> C.Structure:
        cfg: C.Structure = self.CtrlCfg()
        self.lib.gear_ctrl_default_cfg(C.byref(cfg))
        return cfg

    def design(self, gpc_cfg: C.Structure) -> GpcDesign:
        """The double-precision design of ``gear_gpc_design`` as numpy arrays."""
        d = self.Design()
        rc = self.lib.gear_gpc_design(C.byref(gpc_cfg), C.byref(d))
        if rc != 0:
            raise CoreError(f"gear_gpc_design returned {rc}")
        nu, ndy, ndu = d.nu, d.ndy, d.ndu
        return GpcDesign(
            k_row=np.array(d.k_row[: d.rows]),
            kw=np.array(d.kw[:nu]),
            ky=np.array([list(d.ky[i])[: ndy + 1] for i in range(nu)]),
            kdu=np.array([list(d.kdu[i])[:ndu] for i in range(nu)]).reshape(nu, ndu),
            hinv=np.array([list(d.hinv[i])[:nu] for i in range(nu)]),
            h=np.array([list(d.h[i])[:nu] for i in range(nu)]),
        )


@dataclass(frozen=True)
class GpcDesign:
    """GPC gains in double: K's first row, and per control move the folded law's coefficients."""

    k_row: NDArray[np.float64]
    kw: NDArray[np.float64]
    ky: NDArray[np.float64]
    kdu: NDArray[np.float64]
    hinv: NDArray[np.float64]
    h: NDArray[np.float64]  # the QP's Hessian G'G + lambda I


@dataclass(frozen=True)
class CfgIssue:
    """A parameter gear_ctrl_init refuses (gear_cfg_issue_t): its name, value and allowed range."""

    param: str
    value: float
    min: float
    max: float
    why: str
    code: int

    def __str__(self) -> str:
        return f"{self.param} = {self.value:g} is out of range [{self.min:g}, {self.max:g}]: {self.why}"


@dataclass(frozen=True)
class QpData:
    """The QP of one constrained step (gear_gpc_qp_t): min 0.5 U'HU + f'U, lo <= A U <= hi."""

    ustar: NDArray[np.float64]
    u_prev: float
    a: NDArray[np.float64]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    infeasible: bool


@dataclass(frozen=True)
class QpBatch:
    """Results of Controller.qp_solve_batch: per instance the first move, GEAR_FLAG_* flags,
    working-set changes, and the QP's U* and bounds as the core held them."""

    du: NDArray[np.float64]
    flags: NDArray[np.uint16]
    iterations: NDArray[np.uint16]
    ustar: NDArray[np.float64]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]


@dataclass(frozen=True)
class StepResult:
    u: float
    flags: int
    iterations: int
    rc: int


class Controller:
    """A gear_ctrl_t in a caller-owned buffer (the core allocates nothing)."""

    def __init__(self, core: Core, cfg: C.Structure | None = None) -> None:
        self.core = core
        self._buf = (C.c_uint64 * ((core.sizeof_ctrl + 7) // 8))()
        self._ptr = C.cast(self._buf, C.c_void_p)
        self.cfg = cfg if cfg is not None else core.default_config()
        rc = core.lib.gear_ctrl_init(self._ptr, C.byref(self.cfg))
        if rc != 0:
            issue = core.check_config(self.cfg)
            raise CoreError(f"gear_ctrl_init returned {rc}" + (f": {issue}" if issue else ""))
        self._gpc = C.c_void_p(self._ptr.value + core.offsetof_gpc)
        self._in = core.In()
        self._out = core.Out()
        self._in_ref = C.byref(self._in)
        self._out_ref = C.byref(self._out)
        self._step = core.lib.gear_ctrl_step
        self._n_mem = core.lib.gear_ctrl_memory_size(self._ptr)
        self._mem = (C.c_double * max(1, self._n_mem))()

    def step_raw(self, x: float | int, y: float | int, w: float | int, u_applied: float | int) -> StepResult:
        """One step with inputs already in the core's type (fixed: Q4.27 ints)."""
        i = self._in
        i.x, i.y, i.w, i.u_applied = x, y, w, u_applied
        rc = self._step(self._ptr, self._in_ref, self._out_ref)
        o = self._out
        return StepResult(o.u, o.flags, o.iterations, rc)

    def step(self, x: float, y: float, w: float, u_applied: float) -> StepResult:
        """One step in physical units; the result's u is in physical units too."""
        c = self.core
        r = self.step_raw(c.to_real(x), c.to_real(y), c.to_real(w), c.to_real(u_applied))
        return StepResult(c.from_real(r.u), r.flags, r.iterations, r.rc)

    def set_mode(self, mode: int) -> None:
        rc = self.core.lib.gear_ctrl_set_mode(self._ptr, mode)
        if rc != 0:
            raise CoreError(f"gear_ctrl_set_mode returned {rc}")

    def reset(self) -> None:
        self.core.lib.gear_ctrl_reset(self._ptr)

    @property
    def fault_count(self) -> int:
        """Rejected inputs so far (gear_ctrl_fault_count)."""
        return int(self.core.lib.gear_ctrl_fault_count(self._ptr))

    def memory(self) -> list[float]:
        """The controller memory as doubles (gear_ctrl_memory_get)."""
        n = self._n_mem
        rc = self.core.lib.gear_ctrl_memory_get(self._ptr, self._mem, n)
        if rc != 0:
            raise CoreError(f"gear_ctrl_memory_get returned {rc}")
        return list(self._mem[:n])

    def set_memory(self, values: list[float] | NDArray[np.float64]) -> None:
        n = self._n_mem
        if len(values) != n:
            raise CoreError(f"memory vector must have {n} values, got {len(values)}")
        self._mem[:n] = [float(v) for v in values]
        rc = self.core.lib.gear_ctrl_memory_set(self._ptr, self._mem, n)
        if rc != 0:
            raise CoreError(f"gear_ctrl_memory_set returned {rc}")

    def qp_last(self) -> QpData:
        """The QP the last constrained step built (gear_gpc_qp_last), in double."""
        q = self.core.Qp()
        rc = self.core.lib.gear_gpc_qp_last(self._gpc, C.byref(q))
        if rc != 0:
            raise CoreError(f"gear_gpc_qp_last returned {rc} (not a constrained GPC?)")
        nu, nc = q.nu, q.nc
        return QpData(
            ustar=np.array(q.ustar[:nu]),
            u_prev=q.u_prev,
            a=np.array([list(q.a[c])[:nu] for c in range(nc)]),
            lo=np.array(q.lo[:nc]),
            hi=np.array(q.hi[:nc]),
            infeasible=bool(q.infeasible),
        )

    def qp_solve_batch(
        self, ustar: NDArray[np.float64], u_prev: NDArray[np.float64], warm: bool = True
    ) -> QpBatch:
        """Runs the core's QP solver (gear_gpc_qp_solve_batch: the step's code) on each row of
        ustar (n x nu, physical units) with u_prev[k], in one C call; warm: each instance from the
        previous one's working set (as in a closed loop), else from an empty one."""
        n, nu = ustar.shape
        nc = 2 * nu - 1
        us = np.ascontiguousarray(ustar, dtype=np.float64)
        up = np.ascontiguousarray(u_prev, dtype=np.float64)
        out = QpBatch(
            du=np.empty(n),
            flags=np.empty(n, dtype=np.uint16),
            iterations=np.empty(n, dtype=np.uint16),
            ustar=np.empty((n, nu)),
            lo=np.empty((n, nc)),
            hi=np.empty((n, nc)),
        )

        def ptr(a: NDArray[Any], t: type) -> object:
            return a.ctypes.data_as(C.POINTER(t))

        d = C.c_double
        rc = self.core.lib.gear_gpc_qp_solve_batch(
            self._gpc,
            n,
            ptr(us, d),
            ptr(up, d),
            int(warm),
            ptr(out.du, d),
            ptr(out.flags, C.c_uint16),
            ptr(out.iterations, C.c_uint16),
            ptr(out.ustar, d),
            ptr(out.lo, d),
            ptr(out.hi, d),
        )
        if rc != 0:
            raise CoreError(f"gear_gpc_qp_solve_batch returned {rc} (not a constrained GPC?)")
        return out

    @property
    def memory_size(self) -> int:
        return int(self._n_mem)

    def snapshot(self) -> bytes:
        """The whole gear_ctrl_t (for cloning a controller)."""
        return bytes(self._buf)

    def restore(self, snap: bytes) -> None:
        C.memmove(self._buf, snap, len(snap))


def check_tuning(core: Core, tuning: dict[str, float]) -> None:
    """ParameterError naming the tuning key (e.g. gpc_lambda) and its allowed range when
    gear_ctrl_init would refuse the configuration with this tuning (gear_ctrl_cfg_check)."""
    from sil.errors import ParameterError

    issue = core.check_config(configure(core, tuning))
    if issue is not None:
        key = issue.param.replace(".", "_")
        raise ParameterError(str(issue), key if key in TUNING_FIELDS else issue.param)


def configure(core: Core, tuning: dict[str, float] | None = None, mode: int = MODE_OFF) -> C.Structure:
    """The default configuration (gear_ctrl_default_cfg) with a run's tuning applied as gear_fw
    applies its --gpc-* / --smc-* options (d also resets N1 to d + 1)."""
    cfg = core.default_config()
    cfg.mode = mode
    for key, value in (tuning or {}).items():
        part, name = TUNING_FIELDS[key]
        setattr(getattr(cfg, part), name, int(value) if key in TUNING_INTEGERS else float(value))
        if key == "gpc_d":
            cfg.gpc.n1 = 0  # N1 = d + 1
    return cfg


class AppCore:
    """One controller fed in CAN counts as firmware/app/gear_app.c feeds it: counts converted with
    gear_num_from_raw, the torque with gear_num_to_raw and clamped to the torque frame's range."""

    def __init__(self, core: Core, cfg: C.Structure, torque_raw_max: int) -> None:
        if core.fixed and core.q_sig <= 0:
            raise CoreError(f"{core.path}: a fixed-point build must report its GEAR_Q_SIG, got {core.q_sig}")
        self.fixed = core.fixed
        self.q_sig = core.q_sig
        self.raw_max = torque_raw_max
        self.ctrl = Controller(core, cfg)
        self._step_raw = self.ctrl.step_raw
        self.last: StepResult | None = None

    def from_raw(self, raw: int) -> float | int:
        """gear_num_from_raw."""
        if self.fixed:  # raw * 2^Q / 1e5, ties away from zero, saturated to int32
            num = raw * (1 << self.q_sig)
            q = (num + 50_000) // 100_000 if num >= 0 else -((-num + 50_000) // 100_000)
            return max(-(2**31), min(2**31 - 1, q))
        return float(np.float32(raw) / np.float32(100_000))  # (float)raw / (float)1e5

    def to_raw(self, v: float | int) -> int:
        """gear_num_to_raw."""
        if self.fixed:  # gear_rshift_round(v * 1e5, Q): ties away from zero
            num = int(v) * 100_000
            half = 1 << (self.q_sig - 1)
            return (num + half) >> self.q_sig if num >= 0 else -((-num + half) >> self.q_sig)
        s = np.float32(v) * np.float32(100_000)
        if not math.isfinite(float(s)):
            return 0
        s = s + np.float32(0.5) if s >= 0 else s - np.float32(0.5)
        return int(max(-(2**31), min(2**31 - 1, math.trunc(float(s)))))

    def step(self, x_raw: int, y_raw: int, w_raw: int, u_applied_raw: int) -> int:
        """One step in counts; returns the torque in counts, clamped to the frame's range."""
        fr = self.from_raw
        r = self._step_raw(fr(x_raw), fr(y_raw), fr(w_raw), fr(u_applied_raw))
        self.last = r
        u = self.to_raw(r.u)
        m = self.raw_max
        return m if u > m else -m if u < -m else u

    def set_mode(self, mode: int) -> None:
        self.ctrl.set_mode(mode)

    def clone_from(self, other: AppCore) -> None:
        self.ctrl.restore(other.ctrl.snapshot())

    def memory(self) -> list[float]:
        return self.ctrl.memory()

    def set_memory(self, values: list[float]) -> None:
        self.ctrl.set_memory(values)
