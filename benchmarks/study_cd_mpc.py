"""Where the dynamic CD-MPC can and cannot beat the steady-state QP and approach the best achievable (one command).

A study, not a timing: every number is a closed-loop simulation (``simulate_cd``,
the true process) judged by ``papercd cd``'s assessment (``assess_cd``): the
achieved CD 2-sigma of the true profile over the metrics window against

* the *causal* best achievable (``two_sigma_best_achievable``, docs/cd-mpc.md):
  the static residual no feasible actuator profile removes plus what a causal
  controller cannot know when it acts (the drift over the loop's delay, the
  scanner noise it must average), and
* the *static* oracle (``two_sigma_best_static``): each scan's disturbance
  known exactly and removed at once.

Sections (each prints a table):

1. The limit itself: its parts on the shipped examples, and an ideal causal
   controller (a Kalman predictor that knows the disturbance statistics,
   unconstrained, on the same record): how close a controller can come.
2. The gap of the shipped tuning, part by part (noise, MD variation, drift off).
3. Horizons and move penalties of the CD-MPC against the QP's move filter.
4. Drift speed: the drift's time constant from 5 minutes to 2 hours.
5. Move limits that bind (a stepped disturbance, small ``max_move``) and a
   dead time longer than a scan (the lead of the loop is 2 scans).
6. The robust tuner (``tuning = "robust"``): its choice and margins against
   the example's hand-picked tuning.

Run (about 3 minutes on one core)::

    python3 benchmarks/study_cd_mpc.py [--section 1 2 ...]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import copy  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from papercd.analysis.cd_performance import _reachable_basis  # noqa: E402
from papercd.app.cd import assess_cd, build_cd, temporal_limit  # noqa: E402
from papercd.sim.cd_sim import cd_metrics, simulate_cd  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
MPC_ONLY = ("horizon", "control_horizon", "weight_move", "formulation")
QP_ONLY = ("move_filter",)


def load(name: str) -> dict:
    return tomllib.loads((EXAMPLES / name).read_text())


def variant(cfg: dict, **tables: dict) -> dict:
    """A copy of ``cfg`` with some keys of some tables changed (``control={"weight_move": 0.1}``)."""
    out = copy.deepcopy(cfg)
    for tbl, kv in tables.items():
        out.setdefault(tbl, {}).update(kv)
    return out


def run(cfg: dict, kind: str) -> dict:
    """One closed loop of ``kind`` on ``cfg`` and its assessment (true and measured profile)."""
    drop = QP_ONLY if kind == "mpc" else MPC_ONLY if kind == "qp" else MPC_ONLY + QP_ONLY
    c = copy.deepcopy(cfg)
    c["control"] = {k: v for k, v in c["control"].items() if k not in drop}
    c["control"]["kind"] = kind
    setup = build_cd(c)
    common = dict(gauge=setup.gauge, separator=setup.separator, disturbance=setup.disturbance,
                  dt=c["run"]["dt"], speed=setup.speed)
    ol = simulate_cd(setup.process, None, c["run"]["n_scans"], **common)
    cl = simulate_cd(setup.process, setup.controller, c["run"]["n_scans"], control_start=c["control"]["start_scan"],
                     **common)
    met = cd_metrics(ol, cl, window_start=c["run"].get("eval_start_scan"), limits=setup.limits)
    w0 = int(met["window_start_scan"])
    a = assess_cd(setup, ol, cl, w0)["metrics"]
    return {"after": met["two_sigma_after"], "best": a["two_sigma_best_achievable"],
            "static": a["two_sigma_best_static"], "unpred": a["two_sigma_best_unpredictable"],
            "ratio": a["ratio_to_best"], "ratio_static": a["ratio_to_best_static"],
            "ratio_measured": a["ratio_to_best_measured"], "violation": met["max_limit_violation"],
            "info": setup.info, "metrics": a, "setup": setup, "open": ol, "w0": w0}


def ideal_causal(r: dict, seed: int = 0) -> float:
    """2-sigma an ideal causal controller reaches on the run's record (unconstrained, knows the statistics).

    The open-loop record's true profiles ``d_k``, observed with white noise of
    the scanner's ``noise_std``; per eigenvector of the drift's innovation the
    two-state Kalman filter of :func:`~papercd.analysis.cd_performance.unpredictable_variance`
    (static part with a diffuse prior, AR(1) drift) predicts ``d_k`` from the
    observations up to ``k - lead``, and the actuators remove the prediction's
    reachable part exactly (``G u = -P d_hat``). Superposition makes this the
    closed loop of that controller on the linear process.
    """
    setup, ol, w0 = r["setup"], r["open"], r["w0"]
    t = temporal_limit(setup)
    d = np.asarray(ol.profile, dtype=float)
    k_all, m = d.shape
    g = setup.process.G_true * np.asarray(setup.process.zone_gains)[None, :]
    basis = _reachable_basis(g)
    y = d + np.random.default_rng(seed).normal(0.0, t.noise_std, d.shape)
    r_var, phi, a = t.noise_std ** 2, t.phi, t.phi - 1.0
    if t.innovation_covariance is None:
        q_i, vec = np.zeros(m), np.eye(m)
    else:
        q_i, vec = np.linalg.eigh(t.innovation_covariance)
        q_i = np.maximum(q_i, 0.0)
    c_i = q_i / (1.0 - phi * phi) if phi < 1 else np.zeros(m)
    obs = y @ vec  # mode coordinates
    zh, wh = obs[0].copy(), np.zeros(m)
    pzz, pzw, pww = np.full(m, r_var), np.zeros(m), c_i.copy()
    est = [(zh.copy(), wh.copy())]
    for j in range(1, k_all):
        zm, wm = zh + a * wh, phi * wh
        mzz = pzz + 2 * a * pzw + a * a * pww + q_i
        mzw = phi * pzw + a * phi * pww + q_i
        mww = phi * phi * pww + q_i
        s = mzz + r_var
        kz, kw = mzz / s, mzw / s
        nu = obs[j] - zm
        zh, wh = zm + kz * nu, wm + kw * nu
        pzz, pzw, pww = mzz * r_var / s, mzw * r_var / s, mww - mzw * mzw / s
        est.append((zh.copy(), wh.copy()))
    var = []
    for k in range(w0, k_all):
        zp, wp = est[k - t.lead]
        for _ in range(t.lead):
            zp, wp = zp + a * wp, phi * wp
        dhat = vec @ zp
        e = d[k] - basis @ (basis.T @ dhat)
        var.append(np.var(e))
    return 2.0 * math.sqrt(float(np.mean(var)))


def fmt(r: dict) -> str:
    return f"{r['after']:.4f} ({r['ratio']:.3f} / {r['ratio_static']:.2f})"


def section1() -> None:
    print("\n1. The best achievable: static oracle, unpredictable part, causal limit; an ideal causal controller")
    print("| example | static oracle | unpredictable | causal best | ideal causal controller | CD-MPC (ratio) |")
    print("|---|---|---|---|---|---|")
    for name in ("cd_mpc_64.toml", "cd_two_beams.toml"):
        r = run(load(name), "mpc")
        ideal = np.mean([ideal_causal(r, s) for s in range(4)])
        print(f"| {name} | {r['static']:.4f} | {r['unpred']:.4f} | {r['best']:.4f} | {ideal:.4f} "
              f"({ideal / r['best']:.3f}) | {r['after']:.4f} ({r['ratio']:.3f}) |", flush=True)


def section2() -> None:
    print("\n2. The shipped tuning's gap, part by part (cd_mpc_64.toml): achieved (ratio to causal / to static)")
    base = load("cd_mpc_64.toml")
    quiet = {"md_amplitude": 0.0, "md_noise_std": 0.0}
    cases = [("as shipped", base),
             ("no scanner noise", variant(base, scanner={"noise_std": 0.0})),
             ("no noise, no MD variation", variant(base, scanner={"noise_std": 0.0}, disturbance=quiet)),
             ("no MD variation", variant(base, disturbance=quiet)),
             ("static disturbance, no noise, no MD", variant(base, scanner={"noise_std": 0.0},
                                                             disturbance={**quiet, "drift_std": 0.0})),
             ("static disturbance with noise", variant(base, disturbance={**quiet, "drift_std": 0.0}))]
    print("| run | causal best (static) | CD-MPC | QP | M-PADRC | PI |")
    print("|---|---|---|---|---|---|")
    for label, cfg in cases:
        rs = {k: run(cfg, k) for k in ("mpc", "qp", "mpadrc", "pi")}
        r0 = rs["mpc"]
        print(f"| {label} | {r0['best']:.4f} ({r0['static']:.4f}) | " + " | ".join(fmt(rs[k]) for k in rs) + " |",
              flush=True)


def section3() -> None:
    print("\n3. Horizons and penalties (cd_mpc_64.toml): CD-MPC achieved (ratio to causal / to static)")
    base = load("cd_mpc_64.toml")
    print("| horizon | control horizon | weight_move | CD-MPC |")
    print("|---|---|---|---|")
    for hp, hc in ((1, 1), (4, 1), (4, 2), (4, 4), (8, 4)):
        for wm in (0.002, 0.02, 0.2, 2.0):
            r = run(variant(base, control={"horizon": hp, "control_horizon": hc, "weight_move": wm}), "mpc")
            print(f"| {hp} | {hc} | {wm:g} | {fmt(r)} |", flush=True)
    print("| QP move_filter | | | QP |")
    for mf in (0.2, 0.5, 1.0):
        r = run(variant(base, control={"move_filter": mf}), "qp")
        print(f"| {mf:g} | | | {fmt(r)} |", flush=True)
    print("| weight_u, weight_bend | | | CD-MPC |")
    for wu, wb in ((1e-3, 0.01), (1e-4, 0.0), (1e-2, 0.1), (0.05, 0.01)):
        r = run(variant(base, control={"weight_u": wu, "weight_bend": wb}), "mpc")
        print(f"| {wu:g}, {wb:g} | | | {fmt(r)} |", flush=True)
    print("| separation filter_factor | | | CD-MPC |")
    for ff in (0.3, 0.6, 1.0):
        r = run(variant(base, scanner={"filter_factor": ff}), "mpc")
        print(f"| {ff:g} | | | {fmt(r)} |", flush=True)


def section4() -> None:
    print("\n4. Drift speed (cd_mpc_64.toml, drift_time_constant): ratio to the causal best (to the static)")
    base = load("cd_mpc_64.toml")
    print("| drift time constant | causal best (static, unpredictable) | CD-MPC Hc=1 | CD-MPC Hc=4 | QP |")
    print("|---|---|---|---|---|")
    for tau in (300.0, 900.0, 1800.0, 7200.0):
        cfg = variant(base, disturbance={"drift_time_constant": tau})
        r1 = run(cfg, "mpc")
        r4 = run(variant(cfg, control={"control_horizon": 4}), "mpc")
        rq = run(cfg, "qp")
        print(f"| {tau:g} s | {r1['best']:.4f} ({r1['static']:.4f}, {r1['unpred']:.4f}) | {fmt(r1)} | {fmt(r4)} | "
              f"{fmt(rq)} |", flush=True)


def section5() -> None:
    print("\n5. Binding move limits and a long dead time: achieved (ratio to causal / to static)")
    base = load("cd_mpc_64.toml")
    # a stepped disturbance: the smooth profile appears at scan 0 and the loop starts late, so the move
    # limit binds for many scans inside the window
    print("| case | CD-MPC Hc=1 | CD-MPC Hc=4, horizon 8 | QP (move_filter 0.5) | QP (move_filter 1) |")
    print("|---|---|---|---|---|")
    cases = [("max_move 2 (shipped)", base),
             ("max_move 0.2", variant(base, limits={"max_move": 0.2})),
             ("max_move 0.05", variant(base, limits={"max_move": 0.05})),
             ("dead time 30 s (lead 2 scans)", variant(base, dynamics={"delay": 30.0})),
             ("dead time 30 s, max_move 0.2", variant(base, dynamics={"delay": 30.0}, limits={"max_move": 0.2}))]
    for label, cfg in cases:
        r1 = run(cfg, "mpc")
        r4 = run(variant(cfg, control={"control_horizon": 4, "horizon": 8}), "mpc")
        q5 = run(cfg, "qp")
        q1 = run(variant(cfg, control={"move_filter": 1.0}), "qp")
        print(f"| {label} | {fmt(r1)} | {fmt(r4)} | {fmt(q5)} | {fmt(q1)} |", flush=True)


def section6() -> None:
    print("\n6. The robust tuner (tuning = 'robust', the example's uncertainty and target) against the example's "
          "own weights")
    print("| example | tuning | weight_move, weight_bend | worst Ms | robust margin | achieved (ratio / static) |")
    print("|---|---|---|---|---|---|")
    for name in ("cd_mpc_64.toml",):
        base = load(name)
        for tuning in ("design", "robust"):
            r = run(variant(base, control={"tuning": tuning}), "mpc")
            a = r["metrics"]
            ctrl = r["setup"].controller
            print(f"| {name} | {tuning} | {ctrl.weight_move[0]:g}, {ctrl.weight_bend[0]:g} | "
                  f"{a['robust_ms_worst']:.2f} | {a['robust_rs_margin']:.2f} | {fmt(r)} |", flush=True)


SECTIONS = {1: section1, 2: section2, 3: section3, 4: section4, 5: section5, 6: section6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--section", type=int, nargs="*", choices=sorted(SECTIONS), default=sorted(SECTIONS))
    args = ap.parse_args()
    t0 = time.perf_counter()
    for s in args.section:
        SECTIONS[s]()
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
