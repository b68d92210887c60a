"""The constrained GPC's QP against two independent solvers (quadprog: Goldfarb-Idnani in
Fortran; DAQP: dual active set in C), on the QPs the core itself builds.

Each instance is the QP a constrained step solves, as the core holds it (U*, u_prev and the
bounds rounded to its numeric type, exported by gear_gpc_qp_solve_batch / gear_gpc_qp_last; H
from the double design): min 0.5 (U - U*)' H (U - U*) s.t. lo <= A U <= hi, A = [e_0 (the merged
first move); e_1..e_{nu-1} (du rows); cumulative sums (u rows)]. Instances:
  - random feasible states: 60 limit pairs, u_max log-uniform in [0.02, 0.5], du_max in
    [0.001, 0.05]; U* from the design's gains on random signals on the attractor's scale; half of
    them solved warm (each from the previous one's working set), half cold;
  - infeasible starts (|u_prev| > u_max + du_max) mixed in: the documented reaction exactly;
  - the paper's closed loop (f_e = 30, engaged at tau = 500) with tight limits, every active step:
    the rig's loop (sil.loop.OfflineLoop: the lock-step bus loop with the core in place of the
    firmware process, sensor and torque quantised to CAN counts).
Asserted: every step that is not capped gives the first move within 1 LSB (1e-5) of quadprog
and of DAQP; every feasible step keeps |u| <= u_max and |du| <= du_max; every infeasible one is
flagged and moves du_max towards the u box. The capped share is printed (and bounded).

Cost: the core solves all instances of a batch in one C call; quadprog and DAQP take ~10-20 us
per instance, so the ~1.3e5 instances per build take a few seconds.
"""

from __future__ import annotations

import itertools

import daqp
import numpy as np
import pytest
import quadprog

from sil.contract.dbc import quantise
from sil.core import FLAG_INFEASIBLE, FLAG_QP_ACTIVE, FLAG_QP_CAPPED, MODE_GPC, Controller, Core, configure
from sil.loop import OfflineLoop
from sil.model.plant import SAMPLE_TIME
from sil.scenario import Scenario

LSB = 1e-5
N_LIMITS = 60
N_PER_LIMIT = 1000  # per limit pair: 60 x 1000 x 2 (warm, cold) = 1.2e5 random instances
# The output limits hold exactly in the fixed build (integer bounds); in float u = u_applied + du
# is one rounding away from the bound.
LIMIT_TOL = {"float": 4e-7, "fixed": 0.0, "double": 1e-12}


def constrained(core: Core, u_max: float, du_max: float) -> Controller:
    """A constrained GPC (the defaults otherwise), OFF until set_mode."""
    return Controller(core, configure(core, {"gpc_constrained": 1, "gpc_u_max": u_max, "gpc_du_max": du_max}))


def a_matrix(nu: int) -> np.ndarray:
    rows = [np.eye(nu)[i] for i in range(nu)]
    rows += [np.r_[np.ones(i + 1), np.zeros(nu - i - 1)] for i in range(1, nu)]
    return np.array(rows)


def oracle_quadprog(h: np.ndarray, ustar: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    # quadprog: min 0.5 x'Gx - a'x s.t. C'x >= b
    c = np.vstack([-a, a]).T
    b = np.r_[-hi, lo]
    return float(quadprog.solve_qp(h, h @ ustar, c, b)[0][0])


def oracle_daqp(h: np.ndarray, ustar: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    x, _, exitflag, _ = daqp.solve(h, -h @ ustar, a, hi.copy(), lo.copy())
    assert exitflag == 1, exitflag
    return float(x[0])


def random_ustar(core: Core, ctl: Controller, rng: np.random.Generator, n: int, du_max: float) -> np.ndarray:
    """U* of the design's folded law (gear_gpc.h) for random signals on the attractor's scale."""
    des = core.design(ctl.cfg.gpc)
    nu = des.kw.size
    kdy = np.array([[-des.ky[i, k + 1 :].sum() for k in range(des.ky.shape[1] - 1)] for i in range(nu)])
    x = rng.uniform(-2.0, 2.0, n)
    y = rng.uniform(-0.5, 0.5, n)
    dy = rng.normal(0.0, 0.005, (n, kdy.shape[1]))
    da = rng.normal(0.0, du_max, (n, des.kdu.shape[1]))
    w = rng.choice([0.0, 0.001], n)
    xg = ctl.cfg.gpc.x_gain
    return np.outer(w - y - xg * x, des.kw) + dy @ kdy.T + da @ des.kdu.T  # n x nu


def check_batch(
    variant: str, h: np.ndarray, u_max: float, du_max: float, res, u_prev: np.ndarray, stats: dict
) -> None:
    nu = h.shape[0]
    a = a_matrix(nu)
    tol = LIMIT_TOL[variant]
    for k in range(res.du.size):
        du, fl = res.du[k], int(res.flags[k])
        up = float(u_prev[k])  # as the core held it: the bounds are exported
        lo, hi = res.lo[k], res.hi[k]
        stats["n"] += 1
        if lo[0] > hi[0]:
            stats["infeasible"] += 1
            assert fl & FLAG_INFEASIBLE, (k, fl)
            assert du == pytest.approx(-np.sign(up) * du_max, abs=tol + 1e-8)  # du_max rounded to Q27
            continue
        assert not fl & FLAG_INFEASIBLE
        assert abs(du) <= du_max + tol + 1e-8, (k, du)
        assert abs(up + du) <= u_max + tol + 1e-8, (k, up + du)  # u_max rounded to Q27
        if not fl & FLAG_QP_ACTIVE:
            if res.iterations[k] == 0 and np.all(a @ res.ustar[k] <= hi) and np.all(a @ res.ustar[k] >= lo):
                # the unconstrained move itself (the export holds U* in the QP's Q23 in fixed point)
                assert abs(du - res.ustar[k, 0]) <= 2.0**-23
                continue
        stats["active"] += 1
        if fl & FLAG_QP_CAPPED:
            stats["capped"] += 1
            continue
        ref = oracle_quadprog(h, res.ustar[k], a, lo, hi)
        ref2 = oracle_daqp(h, res.ustar[k], a, lo, hi)
        err = max(abs(du - ref), abs(du - ref2))
        stats["max_err"] = max(stats["max_err"], err)
        stats["max_changes"] = max(stats["max_changes"], int(res.iterations[k]))
        assert err <= LSB, (variant, k, du, ref, ref2, res.ustar[k], up)


@pytest.mark.parametrize("variant", ["float", "fixed"])
def test_random_qps_match_quadprog_and_daqp(build_dir, variant: str) -> None:
    core = Core(variant, build_dir)
    rng = np.random.default_rng(20240610)
    stats = dict(n=0, active=0, capped=0, infeasible=0, max_err=0.0, max_changes=0)
    for u_max, du_max in zip(
        np.exp(rng.uniform(np.log(0.02), np.log(0.5), N_LIMITS)),
        np.exp(rng.uniform(np.log(0.001), np.log(0.05), N_LIMITS)),
        strict=True,
    ):
        ctl = constrained(core, u_max, du_max)
        h = core.design(ctl.cfg.gpc).h
        for warm in (True, False):
            ustar = random_ustar(core, ctl, rng, N_PER_LIMIT, du_max)
            # u_prev: 90 % within reach of the u box (feasible), 10 % beyond (infeasible start)
            reach = u_max + du_max
            u_prev = rng.uniform(-reach, reach, N_PER_LIMIT)
            bad = rng.random(N_PER_LIMIT) < 0.1
            u_prev[bad] = np.sign(u_prev[bad]) * rng.uniform(reach * 1.001, 2 * reach, bad.sum())
            res = ctl.qp_solve_batch(ustar, u_prev, warm=warm)
            # the bounds the core used, and its u_prev (lo[0] of a u row is -u_max - u_prev)
            nu = h.shape[0]
            up_core = -(res.lo[:, nu] + res.hi[:, nu]) / 2.0
            check_batch(variant, h, u_max, du_max, res, up_core, stats)
    share = stats["capped"] / max(1, stats["active"])
    print(
        f"{variant}: {stats['n']} QPs, {stats['active']} active, {stats['infeasible']} infeasible, "
        f"capped {stats['capped']} ({100 * share:.3f} % of active), max |du - oracle| "
        f"{stats['max_err'] / LSB:.4f} LSB, max working-set changes {stats['max_changes']}"
    )
    assert stats["n"] >= 100_000 and stats["active"] > 20_000 and stats["infeasible"] > 5_000
    assert share < 0.01


def closed_loop_qps(core: Core, u_max: float, du_max: float, tau_end: float = 1500.0):
    """The paper's closed loop with the constrained GPC, in the rig's offline loop; per active step
    the QP (qp_last), the first move and the flags. Returns the loop's controller and the rows."""
    tuning = {"gpc_constrained": 1, "gpc_u_max": u_max, "gpc_du_max": du_max}
    loop = OfflineLoop(Scenario(numeric=core.variant, duration=tau_end, tuning=tuning), core.path.parents[2])
    s = loop.new_state()
    rows = []
    for k in range(loop.scenario.samples):
        u_before = s.u_raw
        loop.step(k, s)
        r = s.core.last
        if s.mode != 0 and r is not None and r.flags & (FLAG_QP_ACTIVE | FLAG_INFEASIBLE):
            q = s.core.ctrl.qp_last()
            u = core.from_real(r.u)
            assert q.u_prev == pytest.approx(u_before * 1e-5, abs=1e-7)  # the applied torque
            rows.append((q, u - q.u_prev, r.flags, r.iterations))
        s.plant.advance(k * SAMPLE_TIME)
    return s.core.ctrl, rows


@pytest.mark.parametrize("variant", ["float", "fixed"])
@pytest.mark.parametrize("u_max,du_max", [(0.05, 0.002), (0.1, 0.01)])
def test_closed_loop_qps_match_quadprog(build_dir, variant: str, u_max: float, du_max: float) -> None:
    core = Core(variant, build_dir)
    ctl, rows = closed_loop_qps(core, u_max, du_max)
    h = ctl.core.design(ctl.cfg.gpc).h
    a = a_matrix(h.shape[0])
    capped = 0
    worst = 0.0
    changes = 0
    for q, du, fl, it in rows:
        assert not q.infeasible  # engaged from u = 0: the loop never starts outside the box
        assert abs(du) <= du_max + 1e-6 and abs(q.u_prev + du) <= u_max + 1e-6
        if fl & FLAG_QP_CAPPED:
            capped += 1
            continue
        ref = oracle_quadprog(h, q.ustar, a, q.lo, q.hi)
        worst = max(worst, abs(du - ref))
        changes = max(changes, it)
    share = capped / max(1, len(rows))
    print(
        f"{variant} u_max={u_max} du_max={du_max}: {len(rows)} active steps, capped {capped} "
        f"({100 * share:.3f} %), max |du - quadprog| {worst / LSB:.4f} LSB, max changes {changes}"
    )
    assert len(rows) > 50
    # du is read back as u - u_prev in physical units (float: one more rounding of u)
    assert worst <= LSB
    assert share <= 0.001  # the target: exact in >= 99.9 % of the active steps


def test_infeasible_engage_reacts_and_recovers(build_dir) -> None:
    """A bumpless engage at u_applied = 0.3 with u_max = 0.05, du_max = 0.002: the step moves
    du_max towards the box and flags INFEASIBLE until |u| <= u_max + du_max, then the QP solves
    exactly again (no wound-up state: the old Hildreth multipliers stayed capped for hundreds of
    steps)."""
    for variant in ("float", "fixed"):
        core = Core(variant, build_dir)
        ctl = constrained(core, 0.05, 0.002)
        ctl.set_mode(MODE_GPC)
        u = 0.3
        n_inf = 0
        for _ in range(400):
            r = ctl.step(0.5, 0.1, 0.0, u)
            if r.flags & FLAG_INFEASIBLE:
                n_inf += 1
                assert r.u == pytest.approx(u - 0.002, abs=1e-7)
                assert not r.flags & FLAG_QP_CAPPED
            else:
                assert abs(r.u) <= 0.05 + 1e-7 and abs(r.u - u) <= 0.002 + 1e-7
            u = quantise(r.u, LSB)
        # (0.3 - 0.052) / 0.002 = 124 infeasible steps, then feasible for good
        assert 120 <= n_inf <= 126, n_inf
        assert not (r.flags & (FLAG_INFEASIBLE | FLAG_QP_CAPPED))


def test_dual_pivots_of_independent_working_sets(build_dir) -> None:
    """The dependence threshold (normalised pivot < 2^-10, gear_gpc.h) separates the dependent
    working sets (pivot 0) from the independent ones with a margin, over the designs the header
    validates (lambda >= 1e-3): by enumeration of every working set."""
    core = Core("double", build_dir)
    for lam, nu, n2 in [(0.1, 5, 20), (1e-3, 5, 20), (10.0, 5, 20), (0.1, 8, 32), (1e-2, 8, 32)]:
        cfg = core.default_config().gpc
        cfg.lambda_, cfg.nu, cfg.n2 = lam, nu, n2
        a = a_matrix(nu)
        d = a @ core.design(cfg).hinv @ a.T
        s = np.sqrt(np.diag(d))
        dn = d / np.outer(s, s)
        smallest = 1.0
        for k in range(1, nu + 1):
            for ws in itertools.combinations(range(a.shape[0]), k):
                if np.linalg.matrix_rank(a[list(ws)]) < k:
                    continue
                piv = np.linalg.cholesky(dn[np.ix_(ws, ws)]).diagonal() ** 2
                smallest = min(smallest, float(piv.min()))
        print(f"lambda={lam} nu={nu}: smallest pivot of an independent working set {smallest:.4g}")
        assert smallest >= 2 * 2**-10
