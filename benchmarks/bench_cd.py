"""One hour of machine time on the 300-zone, 2000-bin machine (``examples/cd_wide_300.toml``), one core.

180 scans of 20 s at ``dt = 0.1 s``: 36 000 plant steps of 300 zones, 180
scans of 2000 bins, 180 controller updates. Timed, best of ``--repeat``:

* set-up: interaction matrices, the controllable-subspace SVD, the
  M-PADRC robust tuning (the grid over the scan-rate zone loop);
* the open-loop run (the "before" of every metric);
* closed loop with the decentralised M-PADRC (the example's controller),
  per-zone SIMC PI and the steady-state CD-MPC QP (OSQP every scan);
* the closed loop with a machine-speed change (PI), where the exact
  transport-delay line of ``FOPDT.discretize(speed=array)`` is used.

Then the dynamic CD-MPC (``--part mpc``):

* one scan's QP solve (OSQP, warm start), condensed against sparse
  formulation, over a closed loop, on a machine of the size of a published
  industrial case (546 bins of 10.8 mm; a 91-zone steam box of 78 mm and a
  14-zone beam of 470 mm, two beams in one controller; 20 s scans) and on
  the 300-zone, 2000-bin machine;
* on the shipped examples (``cd_mpc_64.toml``, ``cd_two_beams.toml``) every
  kind's CD 2-sigma against the best achievable of a causal loop
  (``ratio_to_best``) and against the static oracle (``ratio_to_best_static``),
  and the CD-MPC's performance prediction against the simulated one
  (``benchmarks/study_cd_mpc.py`` studies the gap); ``mpc+kalman`` is the
  CD-MPC with ``disturbance_model = "kalman"`` and light penalties (``KALMAN``),
  ``mpc+kalman+fit`` the same with the joint least-squares MD/CD separation
  (``separation = "fit"``, its defaults; ``benchmarks/study_cd_separation.py``
  measures the separation's share of the gap).

BLAS is pinned to one thread and the process to one CPU before numpy is
imported. Run::

    python3 benchmarks/bench_cd.py [--repeat 3] [--scans 180] [--part hour|mpc|all]

A benchmark, not a test: nothing is asserted; the targets (<= 20 s for the
one hour of closed loop with M-PADRC; one CD-MPC scan solve < 0.5 s; the
CD-MPC within 10 % of the best achievable 2-sigma and closer than the other
kinds; the prediction within 5 %) are printed with whether they are met.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
if hasattr(os, "sched_setaffinity"):
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except OSError:  # pragma: no cover - not allowed in some containers
        pass

import argparse  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from papercd.app.cd import build_cd  # noqa: E402
from papercd.sim.cd_sim import cd_metrics, simulate_cd  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CONFIG = EXAMPLES / "cd_wide_300.toml"


def _best(fn, repeat: int):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--scans", type=int, default=180, help="scans (180 = one hour at 20 s)")
    ap.add_argument("--mpc-scans", type=int, default=40, help="scans of each CD-MPC solve-time loop")
    ap.add_argument("--part", choices=("hour", "mpc", "all"), default="all")
    args = ap.parse_args()
    if args.part in ("hour", "all"):
        hour_part(args)
    if args.part in ("mpc", "all"):
        mpc_part(args)


def hour_part(args) -> None:
    base = tomllib.loads(CONFIG.read_text())
    base["run"]["n_scans"] = args.scans
    n, m = base["machine"]["n_zones"], base["machine"]["n_bins"]
    steps = args.scans * round(base["scanner"]["scan_time"] / base["run"]["dt"])
    print(f"{n} zones, {m} bins, {args.scans} scans of {base['scanner']['scan_time']:g} s "
          f"({args.scans * base['scanner']['scan_time'] / 3600:.2f} h), dt = {base['run']['dt']} s, "
          f"{steps} plant steps; CPU affinity {sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else '?'}")

    rows = []

    def run(label: str, kind: str, speed=None):
        cfg = {**base, "control": {**base["control"], "kind": kind}}
        if speed is not None:
            cfg["dynamics"] = {**base["dynamics"], "speed": speed}
        t_setup, setup = _best(lambda: build_cd(cfg), args.repeat)
        common = dict(gauge=setup.gauge, separator=setup.separator, disturbance=setup.disturbance,
                      dt=cfg["run"]["dt"], speed=setup.speed)
        t_open, ol = _best(lambda: simulate_cd(setup.process, None, args.scans, **common), args.repeat)
        t_closed, cl = _best(lambda: simulate_cd(setup.process, setup.controller, args.scans,
                                                 control_start=cfg["control"]["start_scan"], **common), args.repeat)
        met = cd_metrics(ol, cl, limits=setup.limits)
        rows.append((label, t_setup, t_open, t_closed, met["reduction_ratio"], met["picketing_after"]))
        print(f"  {label:<38} set-up {t_setup:6.2f} s   open loop {t_open:6.2f} s   closed loop {t_closed:6.2f} s"
              f"   ({1e9 * t_closed / (steps * n):5.0f} ns per zone-step)   2-sigma reduction "
              f"{met['reduction_ratio']:.2f}x, picketing {met['picketing_after']:.3f}", flush=True)
        return t_closed

    t_mpadrc = run("decentralised M-PADRC (example)", "mpadrc")
    run("per-zone SIMC PI", "pi")
    run("steady-state CD-MPC (OSQP)", "qp")
    hour = args.scans * base["scanner"]["scan_time"]
    run("PI, speed 450 -> 400 m/min at 10 min", "pi",
        speed={"times": [0.0, 600.0, 660.0, hour], "values": [1.0, 1.0, 400 / 450, 400 / 450]})
    verdict = "met" if t_mpadrc <= 20.0 else "NOT met"
    print(f"\none hour, M-PADRC closed loop: {t_mpadrc:.2f} s wall on one core (target <= 20 s: {verdict})")



# ----------------------------------------------------------------------------------------------- CD-MPC
INDUSTRIAL = {
    "description": "industrial-size case: 546 bins of 10.8 mm, 91 zones of 78 mm + 14 zones of 470 mm",
    "machine": {"n_zones": 91, "zone_width_mm": 78.0, "n_bins": 546, "sheet_width_mm": 546 * 10.8},
    "scanner": {"scan_time": 20.0, "noise_std": 0.1, "seed": 1, "filter_factor": 0.6},
    "dynamics": {"gain": 1.14, "time_constant": 2.43, "delay": 30.0},
    "disturbance": {"seed": 3, "smooth_std": 0.5, "smooth_correlation": 3.0, "edge_amplitude": 0.5,
                    "drift_std": 0.2},
    "control": {"kind": "mpc", "start_scan": 2, "horizon": 4, "control_horizon": 2, "weight_u": 0.05},
    "limits": {"u_min": -20.0, "u_max": 20.0, "max_move": 2.0, "max_diff1": 4.0, "max_diff2": 4.0},
    "run": {"n_scans": 40, "dt": 1.0},
    "beam": [{"name": "wide beam", "n_zones": 14, "zone_width_mm": 470.0, "response": {"width": 1.8},
              "dynamics": {"gain": 0.5, "time_constant": 60.0, "delay": 20.0},
              "limits": {"u_min": -10.0, "u_max": 10.0, "max_move": 1.0}}],
}


def _solve_times(cfg: dict, formulation: str, scans: int) -> dict:
    """Closed loop with the CD-MPC of ``cfg``; per-scan QP solve time (OSQP call), iterations.

    ``formulation`` may end in ``+kalman``: that formulation with the Kalman disturbance estimate."""
    formulation, _, estimate = formulation.partition("+")
    extra = {"disturbance_model": "kalman"} if estimate == "kalman" else {}
    cfg = {**cfg, "control": {**cfg["control"], "kind": "mpc", "formulation": formulation, **extra},
           "run": {**cfg["run"], "n_scans": scans}}
    t0 = time.perf_counter()
    setup = build_cd(cfg)
    t_setup = time.perf_counter() - t0
    ctrl = setup.controller
    solve, step, cpu, iters = [], [], [], []
    orig = ctrl.step

    def timed(y):
        # wall time and this thread's CPU time: on a loaded machine the wall time includes waiting for the core
        c, t = time.thread_time(), time.perf_counter()
        u = orig(y)
        step.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
        solve.append(ctrl.last_solve_time)
        iters.append(ctrl.last_iterations)
        return u

    ctrl.step = timed
    simulate_cd(setup.process, ctrl, scans, gauge=setup.gauge, separator=setup.separator,
                disturbance=setup.disturbance, dt=cfg["run"]["dt"], control_start=cfg["control"]["start_scan"])
    solve, step, cpu = np.array(solve[1:]), np.array(step[1:]), np.array(cpu[1:])  # the first factors the KKT
    return {"setup": t_setup, "solve_median": float(np.median(solve)), "solve_max": float(solve.max()),
            "step_median": float(np.median(step)), "step_max": float(step.max()),
            "cpu_median": float(np.median(cpu)), "cpu_max": float(cpu.max()),
            "iter_median": float(np.median(iters)), "qp": ctrl.qp_size, "counts": dict(ctrl.counts)}


#: the Kalman disturbance model's settings in the comparison (benchmarks/study_cd_mpc.py's)
KALMAN = {"disturbance_model": "kalman", "weight_move": 0.002, "weight_u": 1e-4, "weight_bend": 1e-3}


def _ratios(cfg: dict, kinds: list[str]) -> dict:
    """Every kind's ratio to the best achievable on one configuration (true and measured profiles)."""
    from papercd.app.cd import assess_cd

    out = {}
    for label in kinds:
        # "mpc+kalman": the CD-MPC with the Kalman disturbance model and light penalties (its filter averages)
        # "+fit": the same with the joint least-squares MD/CD separation (separation = "fit", its defaults)
        kind, *extra = label.split("+")
        estimate = "kalman" if "kalman" in extra else ""
        c = {**cfg, "control": {k: v for k, v in cfg["control"].items()
                                if kind == "mpc" or k not in ("horizon", "control_horizon", "weight_move",
                                                              "formulation")}}
        c["control"]["kind"] = kind
        if estimate == "kalman":
            c["control"].update(KALMAN if "beam" not in cfg else {k: v for k, v in KALMAN.items() if k != "weight_u"})
        if "fit" in extra:
            c["scanner"] = {**c["scanner"], "separation": "fit"}
        setup = build_cd(c)
        common = dict(gauge=setup.gauge, separator=setup.separator, disturbance=setup.disturbance,
                      dt=c["run"]["dt"], speed=setup.speed)
        ol = simulate_cd(setup.process, None, c["run"]["n_scans"], **common)
        cl = simulate_cd(setup.process, setup.controller, c["run"]["n_scans"],
                         control_start=c["control"]["start_scan"], **common)
        met = cd_metrics(ol, cl, window_start=c["run"].get("eval_start_scan"), limits=setup.limits)
        a = assess_cd(setup, ol, cl, int(met["window_start_scan"]))["metrics"]
        out[label] = {"after": met["two_sigma_after"], "after_measured": met["two_sigma_after_measured"],
                     "best": a["two_sigma_best_achievable"], "best_measured": a["two_sigma_best_achievable_measured"],
                     "ratio": a["ratio_to_best"], "ratio_measured": a["ratio_to_best_measured"],
                     "static": a["two_sigma_best_static"], "ratio_static": a["ratio_to_best_static"],
                     "unpred": a["two_sigma_best_unpredictable"],
                     "predicted": a.get("two_sigma_predicted"), "prediction_error": a.get("prediction_error"),
                     "steady": a.get("two_sigma_predicted_steady"), "error_meas": a["two_sigma_measurement_error"],
                     "violation": met["max_limit_violation"]}
    return out


def mpc_part(args) -> None:
    wide = tomllib.loads(CONFIG.read_text())
    wide["control"] = {"kind": "mpc", "start_scan": wide["control"].get("start_scan", 3)}
    print("\nDynamic CD-MPC: one scan's QP solve (OSQP, warm start), after the first (which factors the KKT "
          f"matrix), {args.mpc_scans} scans of closed loop")
    for label, cfg in (("industrial size, 2 beams (91 + 14 zones, 546 bins)", INDUSTRIAL),
                       ("300 zones, 2000 bins (cd_wide_300.toml)", wide)):
        res = {}
        for form in ("condensed", "sparse", "condensed+kalman"):
            r = _solve_times(cfg, form, args.mpc_scans)
            res[form] = r
            print(f"  {label:<52} {form:<16} QP {r['qp']['variables']} variables, {r['qp']['constraints']} "
                  f"constraints, nnz(P) {r['qp']['nnz_P']}, nnz(A) {r['qp']['nnz_A']};  set-up {r['setup']:6.2f} s, "
                  f"solve median {r['solve_median'] * 1e3:7.1f} ms, max {r['solve_max'] * 1e3:7.1f} ms "
                  f"(whole step median {r['step_median'] * 1e3:7.1f} ms, max {r['step_max'] * 1e3:7.1f} ms wall; CPU "
                  f"median {r['cpu_median'] * 1e3:7.1f} ms, max {r['cpu_max'] * 1e3:7.1f} ms), "
                  f"{r['iter_median']:.0f} iterations, {r['counts']}", flush=True)
        fast = min(("condensed", "sparse"), key=lambda f: res[f]["step_median"])
        worst, worst_cpu = res[fast]["step_max"], res[fast]["cpu_max"]
        print(f"  -> {fast} is faster here ({res['condensed']['step_median'] / res['sparse']['step_median']:.2f}x "
              f"condensed / sparse, median step); slowest {fast} step {worst:.3f} s wall, {worst_cpu:.3f} s CPU "
              f"(target < 0.5 s: {'met' if worst < 0.5 else 'NOT met'}); with the Kalman estimate: slowest "
              f"condensed step {res['condensed+kalman']['step_max']:.3f} s wall, "
              f"{res['condensed+kalman']['cpu_max']:.3f} s CPU, set-up {res['condensed+kalman']['setup']:.2f} s")
    print("\nShipped examples: CD 2-sigma (true profile; measured in brackets) against the best achievable")
    for name, kinds in (("cd_mpc_64.toml", ["mpc", "mpc+kalman", "mpc+kalman+fit", "qp", "pi", "mpadrc"]),
                        ("cd_two_beams.toml", ["mpc", "mpc+kalman", "mpc+kalman+fit"])):
        cfg = tomllib.loads((EXAMPLES / name).read_text())
        rat = _ratios(cfg, kinds)
        for kind, r in rat.items():
            pred = "" if r["predicted"] is None else (f", predicted {r['predicted']:.4f} "
                                                      f"({100 * r['prediction_error']:+.1f} %; steady state "
                                                      f"alone {r['steady']:.4f})")
            print(f"  {name:<18} {kind:<14} after {r['after']:.4f} g/m2 [{r['after_measured']:.4f}], best achievable "
                  f"{r['best']:.4f} (static oracle {r['static']:.4f}, unpredictable {r['unpred']:.4f}) "
                  f"[{r['best_measured']:.4f}: measurement error {r['error_meas']:.4f}], ratio {r['ratio']:.3f} "
                  f"[{r['ratio_measured']:.3f}] (to the static oracle {r['ratio_static']:.3f})"
                  f"{pred}, limit violation {r['violation']:.1e}", flush=True)
        others = [v["ratio"] for k, v in rat.items() if not k.startswith("mpc")]
        for label in (k for k in rat if k.startswith("mpc")):
            m = rat[label]
            closer = (f"; closer than every other kind: {'yes' if m['ratio'] < min(others) else 'no'} "
                      f"(best other {min(others):.3f})") if others else ""
            print(f"  -> {label} within 10 % of the best achievable: true {'met' if m['ratio'] <= 1.1 else 'NOT met'}"
                  f" ({m['ratio']:.3f}), measured {'met' if m['ratio_measured'] <= 1.1 else 'NOT met'} "
                  f"({m['ratio_measured']:.3f}){closer}")


if __name__ == "__main__":
    main()
