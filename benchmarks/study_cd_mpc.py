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
7. Model error: the true process off the controller's model by the corners of
   the example's uncertainty set (gain, width, misalignment).

Every section runs the CD-MPC with its default disturbance estimate (``step``)
and with ``disturbance_model = "kalman"`` (light penalties, ``KALMAN``).

Run (about 8 minutes on one core)::

    python3 benchmarks/study_cd_mpc.py [--section 1 2 ...]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import copy  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from papercd.analysis.cd_performance import ideal_causal  # noqa: E402
from papercd.app.cd import assess_cd, build_cd, temporal_limit  # noqa: E402

# the Kalman disturbance model with light penalties (its own filter does the averaging the move penalty did)
from bench_cd import KALMAN  # noqa: E402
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


def ideal(r: dict, seed: int = 0, gauge: bool = False) -> float:
    """2-sigma of the ideal causal controller (:func:`~papercd.analysis.cd_performance.ideal_causal`) on the run.

    It observes the open-loop record's true profiles with white noise of the
    scanner's ``noise_std`` (seeded), or (``gauge``) the open-loop run's
    separated profiles (each bin sampled at its own time in the scan, the MD
    variation the separation leaves, the noise).
    """
    setup, ol, w0 = r["setup"], r["open"], r["w0"]
    t = temporal_limit(setup)
    d = np.asarray(ol.profile, dtype=float)
    y = np.asarray(ol.cd_raw, dtype=float) if gauge else d + np.random.default_rng(seed).normal(0.0, t.noise_std,
                                                                                                 d.shape)
    g = setup.process.G_true * np.asarray(setup.process.zone_gains)[None, :]
    return ideal_causal(d, y, g, t, w0)


def fmt(r: dict) -> str:
    return f"{r['after']:.4f} ({r['ratio']:.3f} / {r['ratio_static']:.2f})"




def kalman(cfg: dict, **control) -> dict:
    """``cfg`` with the Kalman disturbance model; with several beams their ``weight_u`` is kept (it shares the
    lowest modes between the beams, docs/cd-mpc.md)."""
    preset = {k: v for k, v in KALMAN.items() if not ("beam" in cfg and k == "weight_u")}
    return variant(cfg, control={**preset, **control})


def section1() -> None:
    print("\n1. The best achievable: static oracle, unpredictable part, causal limit; the ideal causal controller on "
          "synthetic observations and on the gauge's separated profiles (mean of 4 noise seeds for the first)")
    print("| example | static oracle | unpredictable | causal best | ideal, synthetic | ideal, gauge data | "
          "CD-MPC step | CD-MPC kalman |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ("cd_mpc_64.toml", "cd_two_beams.toml"):
        base = load(name)
        r = run(base, "mpc")
        rk = run(kalman(base), "mpc")
        ideal = np.mean([ideal(r, s) for s in range(4)])
        gauge = ideal(r, gauge=True)
        print(f"| {name} | {r['static']:.4f} | {r['unpred']:.4f} | {r['best']:.4f} | {ideal:.4f} "
              f"({ideal / r['best']:.3f}) | {gauge:.4f} ({gauge / r['best']:.3f}) | {r['after']:.4f} "
              f"({r['ratio']:.3f}) | {rk['after']:.4f} ({rk['ratio']:.3f}) |", flush=True)


def section2() -> None:
    print("\n2. The gap part by part (cd_mpc_64.toml): achieved (ratio to causal / to static)")
    base = load("cd_mpc_64.toml")
    quiet = {"md_amplitude": 0.0, "md_noise_std": 0.0}
    cases = [("as shipped", base, {}),
             ("no scanner noise", variant(base, scanner={"noise_std": 0.0}), {"model_noise_std": 0.02}),
             ("no noise, no MD variation", variant(base, scanner={"noise_std": 0.0}, disturbance=quiet),
              {"model_noise_std": 0.02}),
             ("no MD variation", variant(base, disturbance=quiet), {}),
             ("static disturbance, no noise, no MD", variant(base, scanner={"noise_std": 0.0},
                                                             disturbance={**quiet, "drift_std": 0.0}),
              {"model_noise_std": 0.02}),
             ("static disturbance with noise", variant(base, disturbance={**quiet, "drift_std": 0.0}), {})]
    print("| run | causal best (static) | CD-MPC step | CD-MPC kalman | QP | M-PADRC | PI | ideal, gauge data |")
    print("|---|---|---|---|---|---|---|---|")
    for label, cfg, extra in cases:
        rs = {"mpc": run(cfg, "mpc"), "kalman": run(kalman(cfg, **extra), "mpc")}
        rs.update({k: run(cfg, k) for k in ("qp", "mpadrc", "pi")})
        r0 = rs["mpc"]
        gauge = ideal(r0, gauge=True) if r0["metrics"]["two_sigma_scanner_noise"] > 0 else float("nan")
        print(f"| {label} | {r0['best']:.4f} ({r0['static']:.4f}) | " + " | ".join(fmt(rs[k]) for k in rs)
              + f" | {gauge / r0['best']:.3f} |", flush=True)


def section3() -> None:
    print("\n3. Horizons and penalties (cd_mpc_64.toml): CD-MPC achieved (ratio to causal / to static)")
    base = load("cd_mpc_64.toml")
    print("| horizon | control horizon | weight_move | CD-MPC step | CD-MPC kalman |")
    print("|---|---|---|---|---|")

    def both(cells: str, cfg: dict, **control) -> None:
        """One row: the step and the Kalman estimate on ``cfg`` with ``control`` changed."""
        r, rk = run(variant(cfg, control=control), "mpc"), run(kalman(cfg, **control), "mpc")
        print(f"| {cells} | {fmt(r)} | {fmt(rk)} |", flush=True)

    for hp, hc in ((1, 1), (4, 1), (4, 2), (4, 4), (8, 4)):
        for wm in (0.002, 0.02, 0.2, 2.0):
            both(f"{hp} | {hc} | {wm:g}", base, horizon=hp, control_horizon=hc, weight_move=wm)
    print("| QP move_filter | | | QP | |")
    for mf in (0.2, 0.5, 1.0):
        r = run(variant(base, control={"move_filter": mf}), "qp")
        print(f"| {mf:g} | | | {fmt(r)} | |", flush=True)
    print("| weight_u, weight_bend | | | CD-MPC step | CD-MPC kalman |")
    for wu, wb in ((1e-3, 0.01), (1e-4, 1e-3), (1e-4, 0.0), (1e-2, 0.1), (0.05, 0.01)):
        both(f"{wu:g}, {wb:g} | |", base, weight_u=wu, weight_bend=wb)
    print("| separation filter_factor | | | CD-MPC step | CD-MPC kalman |")
    for ff in (0.3, 0.6, 1.0):
        both(f"{ff:g} | |", variant(base, scanner={"filter_factor": ff}))


def section4() -> None:
    print("\n4. Drift speed (cd_mpc_64.toml, drift_time_constant): achieved (ratio to causal / to static)")
    base = load("cd_mpc_64.toml")
    print("| drift time constant | causal best (static, unpredictable) | CD-MPC step Hc=1 | CD-MPC step Hc=4 | QP | "
          "CD-MPC kalman |")
    print("|---|---|---|---|---|---|")
    for tau in (300.0, 900.0, 1800.0, 7200.0):
        cfg = variant(base, disturbance={"drift_time_constant": tau})
        r1 = run(cfg, "mpc")
        r4 = run(variant(cfg, control={"control_horizon": 4}), "mpc")
        rq = run(cfg, "qp")
        rk = run(kalman(cfg), "mpc")
        print(f"| {tau:g} s | {r1['best']:.4f} ({r1['static']:.4f}, {r1['unpred']:.4f}) | {fmt(r1)} | {fmt(r4)} | "
              f"{fmt(rq)} | {fmt(rk)} |", flush=True)


def section5() -> None:
    print("\n5. Binding move limits and a long dead time: achieved (ratio to causal / to static)")
    base = load("cd_mpc_64.toml")
    print("| case | CD-MPC step Hc=1 | CD-MPC step Hc=4, horizon 8 | QP (move_filter 0.5) | QP (move_filter 1) | "
          "CD-MPC kalman Hc=1 | CD-MPC kalman Hc=4, horizon 8 |")
    print("|---|---|---|---|---|---|---|")
    long_h = {"control_horizon": 4, "horizon": 8}
    cases = [("max_move 2 (shipped)", base),
             ("max_move 0.2", variant(base, limits={"max_move": 0.2})),
             ("max_move 0.05", variant(base, limits={"max_move": 0.05})),
             ("dead time 30 s (lead 2 scans)", variant(base, dynamics={"delay": 30.0})),
             ("dead time 30 s, max_move 0.05", variant(base, dynamics={"delay": 30.0}, limits={"max_move": 0.05}))]
    for label, cfg in cases:
        r1 = run(cfg, "mpc")
        r4 = run(variant(cfg, control=long_h), "mpc")
        q5 = run(cfg, "qp")
        q1 = run(variant(cfg, control={"move_filter": 1.0}), "qp")
        k1 = run(kalman(cfg), "mpc")
        k4 = run(kalman(cfg, **long_h), "mpc")
        print(f"| {label} | {fmt(r1)} | {fmt(r4)} | {fmt(q5)} | {fmt(q1)} | {fmt(k1)} | {fmt(k4)} |", flush=True)


def section6() -> None:
    print("\n6. The robust tuner (tuning = 'robust', the example's uncertainty and target) against the example's "
          "own weights (step disturbance model; the analysis does not cover the Kalman estimator)")
    print("| example | tuning | weight_move, weight_bend | worst Ms | robust margin | achieved (ratio / static) |")
    print("|---|---|---|---|---|---|")
    base = load("cd_mpc_64.toml")
    for tuning in ("design", "robust"):
        r = run(variant(base, control={"tuning": tuning}), "mpc")
        a = r["metrics"]
        ctrl = r["setup"].controller
        print(f"| cd_mpc_64.toml | {tuning} | {ctrl.weight_move[0]:g}, {ctrl.weight_bend[0]:g} | "
              f"{a['robust_ms_worst']:.2f} | {a['robust_rs_margin']:.2f} | {fmt(r)} |", flush=True)


def section7() -> None:
    print("\n7. Model error (cd_mpc_64.toml): the true process off the controller's nominal model by the corners of "
          "the example's uncertainty set; achieved (ratio to causal / to static)")
    base = load("cd_mpc_64.toml")
    nominal = build_cd(base).process
    mm = nominal.model_map
    resp, dyn = base["response"], base["dynamics"]
    model = {"boundaries": [float(b) for b in mm.boundaries], "width": resp["width"],
             "attenuation": resp["attenuation"], "divergence": resp["divergence"], "gain": dyn["gain"],
             "time_constant": dyn["time_constant"], "delay": dyn["delay"]}
    spacing_mm = nominal.zone_spacing_mm
    print("| true process | CD-MPC step | CD-MPC kalman | QP |")
    print("|---|---|---|---|")
    for label, g, w, sh in (("nominal", 1.0, 1.0, 0.0), ("gain +20 %, width +10 %, shift +0.2", 1.2, 1.1, 0.2),
                            ("gain -20 %, width -10 %, shift -0.2", 0.8, 0.9, -0.2),
                            ("gain +20 %, width -10 %, shift +0.2", 1.2, 0.9, 0.2),
                            ("gain -20 %, width +10 %, shift -0.2", 0.8, 1.1, -0.2)):
        cfg = variant(base, dynamics={"gain": dyn["gain"] * g}, response={"width": resp["width"] * w},
                      misalignment={"shift_mm": sh * spacing_mm}, control={"model": model})
        rs = [run(cfg, "mpc"), run(kalman(cfg), "mpc"), run(cfg, "qp")]
        print(f"| {label} | " + " | ".join(fmt(r) for r in rs) + " |", flush=True)


SECTIONS = {1: section1, 2: section2, 3: section3, 4: section4, 5: section5, 6: section6, 7: section7}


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
