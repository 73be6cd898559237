"""Arm IK benchmark: toolpuppet's solver against Pinocchio on the identical problem.

Protocol (shared/bench/IK_ANCHORS.md), chain 0.30 / 0.27 / 0.08 m:
- cold: 1,000 targets = FK of uniform random in-limit configurations (seed 0). Ours gets no seed
  (analytic swivel seed from the natural elbow); Pinocchio starts from the neutral seed (elbow 15 deg).
- warm: 1,000 targets along a random walk, each <= 2 cm / <= 5 deg from the last, each solve seeded
  by the solver's own previous answer.
- unreachable: 100 targets at 1.5 x reach (best achievable position error = 0.5 x reach).
Success = position error < 1 mm and orientation error < 1 deg and all joints inside the limits,
measured for both solvers by the same forward kinematics (core.arm.arm_fk).

Pinocchio's loop is the tuned one of IK_ANCHORS.md: DT = 1, damping 1e-6, <= 100 iterations, q
clipped to the URDF limits each step, error log6(oMf^-1 oMdes) in the tip's LOCAL frame with the
LOCAL frame Jacobian mapped through Jlog6, on the URDF exported from our chain.

Run: .venv/bin/python bench/bench_ik.py [--before REV --repeats 2]   (prints figures; not a test).
With --before the solver of that git revision runs in the same process, interleaved. Timings are per solve, one
target at a time (N = 1), medians and p99 in microseconds; the machine is noisy, quote ratios.
"""

from __future__ import annotations

import math
import time

import numpy as np

from toolpuppet.core.arm import arm_chain, arm_fk, arm_urdf
from toolpuppet.core.arm_ik import solve_arm_ik

TOL_POS = 1e-3
TOL_ROT = math.radians(1.0)


def _pose_errors(chain, q, p, r):
    fk = arm_fk(chain, q)
    pe = np.linalg.norm(fk.points[:, 3] - p, axis=1)
    tr = np.einsum("nij,nij->n", fk.tip_rot, r)
    re = np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))
    # 1e-9 rad: the URDF writes limits with 10 decimals, so a q clipped to them may sit 1e-11 outside
    inside = np.all((q >= chain.lower - 1e-9) & (q <= chain.upper + 1e-9), axis=1)
    return pe, re, inside


def _success(chain, q, p, r):
    pe, re, inside = _pose_errors(chain, q, p, r)
    return (pe < TOL_POS) & (re < TOL_ROT) & inside, pe, re


def cold_targets(chain, n=1000, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, (n, 7))
    fk = arm_fk(chain, q)
    return fk.points[:, 3].copy(), fk.tip_rot.copy()


def walk_targets(chain, n=1000, seed=0, max_step=0.02, max_ang=math.radians(5.0)):
    """Random walk in joint space (reflected at the limits), each step scaled so that the tip moves
    <= max_step and turns <= max_ang; returns targets (n, 3), (n, 3, 3) and the walk's q (n, 7)."""
    rng = np.random.default_rng(seed + 1)
    lo, hi = chain.lower, chain.upper
    q = rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
    qs = [q]
    vel = rng.normal(0.0, 1.0, 7)
    prev = arm_fk(chain, q)
    p_prev, r_prev = prev.points[0, 3], prev.tip_rot[0]
    while len(qs) < n:
        vel = 0.8 * vel + 0.6 * rng.normal(0.0, 1.0, 7)
        step = np.radians(1.5) * vel
        for _ in range(30):
            qn = q + step
            qn = np.where(qn > hi, 2 * hi - qn, qn)
            qn = np.where(qn < lo, 2 * lo - qn, qn)
            qn = np.clip(qn, lo, hi)
            f = arm_fk(chain, qn)
            dp = np.linalg.norm(f.points[0, 3] - p_prev)
            da = math.acos(np.clip(0.5 * (np.trace(r_prev.T @ f.tip_rot[0]) - 1.0), -1.0, 1.0))
            if dp <= max_step and da <= max_ang:
                break
            step *= 0.5
        q, p_prev, r_prev = qn, f.points[0, 3], f.tip_rot[0]
        qs.append(q)
    qs = np.array(qs)
    fk = arm_fk(chain, qs)
    return fk.points[:, 3].copy(), fk.tip_rot.copy(), qs


def unreachable_targets(chain, n=100, seed=0, factor=1.5):
    p, r = cold_targets(chain, n, seed + 2)
    d = np.linalg.norm(p, axis=1, keepdims=True)
    return p / d * (factor * chain.reach), r


# ----------------------------------------------------------------------------- Pinocchio


class PinocchioIK:
    """Pinocchio 4.x CLIK, tuned as IK_ANCHORS.md: DT = 1, damping 1e-6, <= 100 iterations, clip."""

    def __init__(self, chain, damp=1e-6, max_iter=100, eps_pos=1e-4, eps_rot=1e-3):
        import pinocchio as pin

        self.pin = pin
        self.model = pin.buildModelFromXML(arm_urdf(chain))
        self.data = self.model.createData()
        self.fid = self.model.getFrameId("hand_tip")
        self.lo = np.array(self.model.lowerPositionLimit)
        self.hi = np.array(self.model.upperPositionLimit)
        self.damp, self.max_iter = damp, max_iter
        self.eps_pos2, self.eps_rot2 = eps_pos * eps_pos, eps_rot * eps_rot

    def solve(self, p, r, q0):
        pin, model, data, fid = self.pin, self.model, self.data, self.fid
        o_m_des = pin.SE3(r, p)
        q = np.array(q0, dtype=float)
        eye6 = np.eye(6)
        it = 0
        for it in range(self.max_iter):
            pin.framesForwardKinematics(model, data, q)
            i_m_d = data.oMf[fid].actInv(o_m_des)
            err = pin.log6(i_m_d).vector  # desired pose seen from the tip, LOCAL frame
            # stop well inside the success tolerances (1 mm, 1 deg)
            if err[:3] @ err[:3] < self.eps_pos2 and err[3:] @ err[3:] < self.eps_rot2:
                break
            jac = pin.computeFrameJacobian(model, data, q, fid)  # LOCAL frame (default)
            jac = -pin.Jlog6(i_m_d.inverse()) @ jac
            v = -jac.T @ np.linalg.solve(jac @ jac.T + self.damp * eye6, err)
            q = np.clip(pin.integrate(model, q, v), self.lo, self.hi)  # DT = 1
        return q, it


def _stats(ts):
    ts = np.asarray(ts) * 1e6
    return float(np.median(ts)), float(np.percentile(ts, 99))


def _bench_ours(chain, pc, rc, pw, rw, qw, pu, ru, solve_arm_ik=solve_arm_ik):
    out = {}
    # cold: no seed at all
    qs, ts = [], []
    for i in range(len(pc)):
        a, b = pc[i : i + 1], rc[i : i + 1]
        t = time.perf_counter()
        res = solve_arm_ik(chain, a, b)
        ts.append(time.perf_counter() - t)
        qs.append(res.q[0])
    ok, pe, re = _success(chain, np.array(qs), pc, rc)
    out["cold_us"], out["cold_p99_us"] = _stats(ts)
    out["cold_success"] = float(ok.mean())
    # warm: seeded by our own previous answer (the first by the walk's true start)
    qs, ts, sw = [], [], []
    q_prev, s_prev = qw[:1], None
    for i in range(len(pw)):
        a, b = pw[i : i + 1], rw[i : i + 1]
        t = time.perf_counter()
        res = solve_arm_ik(chain, a, b, q_seed=q_prev, swivel_seed=s_prev)
        ts.append(time.perf_counter() - t)
        q_prev, s_prev = res.q, res.swivel
        qs.append(res.q[0])
        sw.append(res.swivel[0])
    ok, pe, re = _success(chain, np.array(qs), pw, rw)
    out["warm_us"], out["warm_p99_us"] = _stats(ts[1:])
    out["warm_success"] = float(ok.mean())
    dsw = np.abs(np.angle(np.exp(1j * np.diff(np.array(sw)))))
    out["warm_max_swivel_step_deg"] = float(np.degrees(dsw.max()))
    out["_warm_q"] = np.array(qs)
    # unreachable
    qs, ts, flags = [], [], []
    for i in range(len(pu)):
        a, b = pu[i : i + 1], ru[i : i + 1]
        t = time.perf_counter()
        res = solve_arm_ik(chain, a, b)
        ts.append(time.perf_counter() - t)
        qs.append(res.q[0])
        flags.append(bool(res.reachable[0]))
    q = np.array(qs)
    pe, re, inside = _pose_errors(chain, q, pu, ru)
    out["unreach_us"], out["unreach_p99_us"] = _stats(ts)
    out["unreach_finite"] = bool(np.isfinite(q).all())
    out["unreach_in_limits"] = float(inside.mean())
    out["unreach_flagged"] = float(1.0 - np.mean(flags))
    out["unreach_pos_err_mm_median"] = float(np.median(pe) * 1e3)
    out["unreach_pos_err_mm_max"] = float(pe.max() * 1e3)
    out["unreach_best_possible_mm"] = float((np.linalg.norm(pu, axis=1) - chain.reach).mean() * 1e3)
    return out


def _bench_pin(chain, pc, rc, pw, rw, qw, pu, ru):
    ik = PinocchioIK(chain)
    neutral = np.zeros(7)
    neutral[3] = math.radians(15.0)
    out = {}
    for name, (P, R, warm) in {"cold": (pc, rc, False), "warm": (pw, rw, True), "unreach": (pu, ru, False)}.items():
        qs, ts, its = [], [], []
        q_prev = qw[0] if warm else neutral  # the walk starts solved, as a live session would
        for i in range(len(P)):
            t = time.perf_counter()
            q, it = ik.solve(P[i], R[i], q_prev if warm else neutral)
            ts.append(time.perf_counter() - t)
            qs.append(q)
            its.append(it)
            q_prev = q
        q = np.array(qs)
        ok, pe, re = _success(chain, q, P, R)
        med, p99 = _stats(ts[1:] if warm else ts)
        out[f"{name}_us"], out[f"{name}_p99_us"] = med, p99
        out[f"{name}_success"] = float(ok.mean())
        out[f"{name}_iter_median"] = float(np.median(its))
        if name == "unreach":
            out["unreach_pos_err_mm_median"] = float(np.median(pe) * 1e3)
            out["unreach_finite"] = bool(np.isfinite(q).all())
    return out


def _bench_batched(chain, pc, rc, pw, rw, warm_q, solve_arm_ik=solve_arm_ik):
    out = {}
    p36, r36 = cold_targets(chain, 3600, 1)  # the animator's batch size (one minute at 60 Hz)
    solve_arm_ik(chain, p36, r36)
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        res = solve_arm_ik(chain, p36, r36)
        best = min(best, time.perf_counter() - t)
    ok, _, _ = _success(chain, res.q, p36, r36)
    out["batched_cold3600_targets_per_s"] = float(3600 / best)
    out["batched_cold3600_success"] = float(ok.mean())
    for name, kw in {
        "cold": dict(target_pos=pc, target_rot=rc),
        "warm": dict(target_pos=pw[1:], target_rot=rw[1:], q_seed=warm_q[:-1]),
    }.items():
        solve_arm_ik(chain, **kw)
        best = np.inf
        for _ in range(5):
            t = time.perf_counter()
            res = solve_arm_ik(chain, **kw)
            best = min(best, time.perf_counter() - t)
        ok, _, _ = _success(chain, res.q, kw["target_pos"], kw["target_rot"])
        out[f"batched_{name}_targets_per_s"] = float(len(kw["target_pos"]) / best)
        out[f"batched_{name}_success"] = float(ok.mean())
    return out


def load_solver(rev: str):
    """solve_arm_ik of core/arm_ik.py at git revision `rev` (for a same-run before/after)."""
    import importlib.util
    import pathlib
    import subprocess
    import tempfile

    root = pathlib.Path(__file__).resolve().parents[1]
    text = subprocess.run(["git", "show", f"{rev}:core/arm_ik.py"], cwd=root, check=True, capture_output=True,
                          text=True).stdout
    path = pathlib.Path(tempfile.mkdtemp()) / "arm_ik_before.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("toolpuppet.core._arm_ik_before", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.solve_arm_ik


def _best(a: dict, b: dict) -> dict:
    """Per figure, the better of two repeats (times: lower; rates: higher; the rest: the latest)."""
    out = dict(b)
    for k, v in a.items():
        if k.endswith("_us"):
            out[k] = min(v, b[k])
        elif k.endswith("_per_s"):
            out[k] = max(v, b[k])
    return out


def run_ik_bench(n_cold: int = 1000, n_warm: int = 1000, n_unreach: int = 100, seed: int = 0,
                 with_pinocchio: bool = True, before: str | None = None, repeats: int = 1) -> dict:
    """Run the protocol; returns a dict of figures (ours_*, pin_*, ratios, batched_*). With `before`
    (a git revision) that revision's solver runs too, interleaved with ours (before_* figures),
    `repeats` times each with the better figure of the repeats kept: the machine is noisy."""
    chain = arm_chain("right", 0.30, 0.27, 0.08)
    pc, rc = cold_targets(chain, n_cold, seed)
    pw, rw, qw = walk_targets(chain, n_warm, seed)
    pu, ru = unreachable_targets(chain, n_unreach, seed)
    solvers = [("ours", solve_arm_ik)] + ([("before", load_solver(before))] if before else [])
    figures: dict = {}
    for _ in range(max(repeats, 1)):
        for tag, solver in solvers:
            solver(chain, pc[:1], rc[:1])  # warm caches
            res = _bench_ours(chain, pc, rc, pw, rw, qw, pu, ru, solver)
            warm_q = res.pop("_warm_q")
            res.update(_bench_batched(chain, pc, rc, pw, rw, warm_q, solver))
            f = {(k if (tag == "ours" and k.startswith("batched_")) else f"{tag}_{k}"): v for k, v in res.items()}
            seen = all(k in figures for k in f)
            figures.update(_best({k: figures[k] for k in f}, f) if seen else f)
    figures["pinocchio"] = "skipped"
    if with_pinocchio:
        try:
            import pinocchio  # noqa: F401
        except ImportError:
            figures["pinocchio"] = "not installed (pip install pin)"
        else:
            pin = _bench_pin(chain, pc, rc, pw, rw, qw, pu, ru)
            figures["pinocchio"] = f"pinocchio {pinocchio.__version__}"
            figures.update({f"pin_{k}": v for k, v in pin.items()})
            for k in ("cold", "warm", "unreach"):
                figures[f"ratio_{k}_pin_over_ours"] = pin[f"{k}_us"] / figures[f"ours_{k}_us"]
    return figures


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description="arm IK benchmark: ours vs Pinocchio (and a git revision)")
    ap.add_argument("--before", metavar="REV", help="also run core/arm_ik.py of this git revision, same run")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each solver (interleaved), best kept")
    args = ap.parse_args()
    f = run_ik_bench(before=args.before, repeats=args.repeats)
    print("arm IK benchmark (chain 0.30/0.27/0.08 m, N=1 per solve, us per solve)")
    print(f"  pinocchio: {f['pinocchio']}")
    rows = [("cold", "cold"), ("warm", "warm"), ("unreach", "unreachable")]
    print(f"  {'':12s} {'ours med':>9s} {'p99':>8s} {'succ':>7s} | {'pin med':>9s} {'p99':>8s} {'succ':>7s} {'iters':>6s} | {'pin/ours':>8s}")
    for k, label in rows:
        s_ours = f["ours_" + k + "_success"] if k != "unreach" else float("nan")
        line = f"  {label:12s} {f['ours_' + k + '_us']:9.1f} {f['ours_' + k + '_p99_us']:8.1f} {s_ours:7.1%} |"
        if "pin_" + k + "_us" in f:
            s_pin = f["pin_" + k + "_success"] if k != "unreach" else float("nan")
            line += (f" {f['pin_' + k + '_us']:9.1f} {f['pin_' + k + '_p99_us']:8.1f} {s_pin:7.1%}"
                     f" {f['pin_' + k + '_iter_median']:6.0f} | {f['ratio_' + k + '_pin_over_ours']:8.2f}")
        print(line)
    print(f"  warm: largest swivel step {f['ours_warm_max_swivel_step_deg']:.2f} deg")
    print(f"  unreachable (ours): finite={f['ours_unreach_finite']}, in limits {f['ours_unreach_in_limits']:.0%}, "
          f"flagged {f['ours_unreach_flagged']:.0%}, position error median {f['ours_unreach_pos_err_mm_median']:.1f} mm "
          f"(max {f['ours_unreach_pos_err_mm_max']:.1f}; best possible {f['ours_unreach_best_possible_mm']:.1f})")
    if "pin_unreach_pos_err_mm_median" in f:
        print(f"  unreachable (pinocchio): position error median {f['pin_unreach_pos_err_mm_median']:.1f} mm")
    print(f"  batched N=1000: cold {f['batched_cold_targets_per_s']:,.0f} targets/s ({f['batched_cold_success']:.1%} success), "
          f"seeded {f['batched_warm_targets_per_s']:,.0f} targets/s ({f['batched_warm_success']:.1%} success)")
    print(f"  batched N=3600: cold {f['batched_cold3600_targets_per_s']:,.0f} targets/s "
          f"({f['batched_cold3600_success']:.1%} success)")
    if args.before:
        print(f"  before ({args.before}, same run, interleaved, best of {args.repeats}) -> now, medians us [p99]:")
        for k in ("cold", "warm", "unreach"):
            print(f"    {k:8s} {f['before_' + k + '_us']:8.1f} [{f['before_' + k + '_p99_us']:9.1f}] -> "
                  f"{f['ours_' + k + '_us']:8.1f} [{f['ours_' + k + '_p99_us']:9.1f}]   x{f['before_' + k + '_us'] / f['ours_' + k + '_us']:.1f}")
        for k, label in (("batched_cold3600_targets_per_s", "batched cold N=3600"),
                         ("batched_cold_targets_per_s", "batched cold N=1000"),
                         ("batched_warm_targets_per_s", "batched seeded N=1000")):
            print(f"    {label:22s} {f['before_' + k]:9,.0f} -> {f[k]:9,.0f} targets/s   x{f[k] / f['before_' + k]:.1f}")
        print(f"    success before: cold {f['before_cold_success']:.1%}, warm {f['before_warm_success']:.1%}, "
              f"N=3600 {f['before_batched_cold3600_success']:.1%}; unreachable error median "
              f"{f['before_unreach_pos_err_mm_median']:.1f} mm; warm largest swivel step "
              f"{f['before_warm_max_swivel_step_deg']:.1f} deg")


if __name__ == "__main__":
    main()
