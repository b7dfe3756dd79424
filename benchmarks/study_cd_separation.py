"""How much of the CD-MPC's gap to the best achievable is the MD/CD separation's (one command).

A study, not a timing. On the shipped examples ``cd_mpc_64.toml`` and
``cd_two_beams.toml`` (and on ``cd_mpc_64.toml`` without its MD variation),
the same closed loop -- the CD-MPC with the step and with the Kalman
disturbance estimate (``bench_cd.KALMAN``) -- is run with different MD/CD
separations of the scanned data, and judged, as
``papercd cd`` does, by the ratio of the achieved CD 2-sigma (true profile)
to the causal best achievable:

* ``trend`` (the default): each scan's mean and the causal MD slope from the
  last two scan means;
* ``fit L/p``: the joint least-squares estimate of a degree-``p`` MD
  polynomial in time and a fixed CD profile over the last ``L`` scans, each
  bin at its own sample time (``MDCDSeparator(method="fit")``; 3/2 is the
  default of ``separation = "fit"``);
* ``oracle``: perfect separation, the scan minus the true MD variation at
  each bin's own sample time (known only to the simulation): what the loop
  would reach if the separation were exact; the scanner noise and the
  sampling of the CD profile along the traverse are kept (they are not the
  separation's).

It also prints the open-loop measurement error (2-sigma of the separated
profile minus the true profile, pooled over scans 10..K) of each
separation without scanner noise, with the MD variation's parts one at a time.

Run (about 1 minute on one core)::

    python3 benchmarks/study_cd_separation.py
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import copy  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_cd import KALMAN  # noqa: E402
from study_cd_mpc import load, variant  # noqa: E402

from papercd.app.cd import assess_cd, build_cd  # noqa: E402
from papercd.plant.scanner import MDCDSeparator  # noqa: E402
from papercd.sim.cd_sim import cd_metrics, simulate_cd  # noqa: E402

#: the separations compared: label -> MDCDSeparator arguments after the filter factor and scan time
SEPARATIONS = {"trend": ("trend",), "fit 3/2": ("fit", 3, 2), "fit 4/3": ("fit", 4, 3), "fit 6/5": ("fit", 6, 5)}


class OracleSeparator(MDCDSeparator):
    """Perfect MD/CD separation: the scan minus the true MD variation at each bin's sample time.

    Known only to a simulation (it is given the disturbance's MD signal);
    the rest (mean removal, the exponential filter) is the base class's.
    """

    def __init__(self, disturbance, filter_factor: float, scan_time: float, dt: float, n_scans: int) -> None:
        super().__init__("mean", filter_factor, scan_time)
        # the MD variation exactly as simulate_cd adds it: sampled on its grid, interpolated at each bin's time
        self._grid = dt * np.arange(round(n_scans * scan_time / dt) + 1)
        self._md = disturbance.md_samples(self._grid)
        self._k = 0

    def reset(self) -> None:
        super().reset()
        self._k = 0

    def update(self, scan, offsets):
        t = self._k * self.scan_time + np.asarray(offsets, dtype=float)
        self._k += 1
        md = 0.0 if self._md is None else np.interp(t, self._grid, self._md)
        return super().update(np.asarray(scan, dtype=float) - md, offsets)


def separator(setup, label: str, cfg: dict) -> MDCDSeparator:
    a, s = setup.separator.filter_factor, setup.separator.scan_time
    if label == "oracle":
        return OracleSeparator(setup.disturbance, a, s, cfg["run"]["dt"], cfg["run"]["n_scans"])
    return MDCDSeparator(SEPARATIONS[label][0], a, s, *SEPARATIONS[label][1:])


def closed_loop(cfg: dict, kalman: bool, label: str) -> float:
    """Ratio to the causal best of the CD-MPC on ``cfg`` with the separation ``label``."""
    c = copy.deepcopy(cfg)
    c["control"].pop("move_filter", None)
    c["control"]["kind"] = "mpc"
    if kalman:
        c["control"].update(KALMAN if "beam" not in c else {k: v for k, v in KALMAN.items() if k != "weight_u"})
    setup = build_cd(c)
    setup.separator = separator(setup, label, c)  # the assessment's ideal-on-gauge reference uses it too
    common = dict(gauge=setup.gauge, separator=setup.separator, disturbance=setup.disturbance,
                  dt=c["run"]["dt"], speed=setup.speed)
    ol = simulate_cd(setup.process, None, c["run"]["n_scans"], **common)
    cl = simulate_cd(setup.process, setup.controller, c["run"]["n_scans"], control_start=c["control"]["start_scan"],
                     **common)
    met = cd_metrics(ol, cl, window_start=c["run"].get("eval_start_scan"), limits=setup.limits)
    a = assess_cd(setup, ol, cl, int(met["window_start_scan"]))["metrics"]
    return a["ratio_to_best"], a["ratio_to_ideal_on_gauge"], met["two_sigma_after"]


def open_loop_error(cfg: dict, label: str) -> float:
    setup = build_cd(cfg)
    sep = separator(setup, label, cfg)
    ol = simulate_cd(setup.process, None, cfg["run"]["n_scans"], gauge=setup.gauge, separator=sep,
                     disturbance=setup.disturbance, dt=cfg["run"]["dt"])
    e = ol.cd_raw - (ol.profile - ol.profile.mean(axis=1, keepdims=True))
    return float(2.0 * np.sqrt(np.mean(np.var(e[10:], axis=1))))


def main() -> None:
    labels = ["trend", *[k for k in SEPARATIONS if k != "trend"], "oracle"]
    print("Open-loop measurement error without scanner noise, 2-sigma g/m^2 (cd_mpc_64.toml)")
    base = variant(load("cd_mpc_64.toml"), scanner={"noise_std": 0.0})
    for name, kv in (("as shipped", {}), ("the MD sine only", {"md_noise_std": 0.0}),
                     ("the MD filtered noise only", {"md_amplitude": 0.0}),
                     ("no MD variation", {"md_amplitude": 0.0, "md_noise_std": 0.0})):
        cfg = variant(base, disturbance=kv)
        print(f"  {name:<28}" + "".join(f"  {lab} {open_loop_error(cfg, lab):.4f}" for lab in labels), flush=True)
    print("\nClosed loop, ratio to the causal best (true profile) [ratio to the ideal on the gauge's data]")
    no_md = {"md_amplitude": 0.0, "md_noise_std": 0.0}
    for name, cfg in (("cd_mpc_64.toml", load("cd_mpc_64.toml")), ("cd_two_beams.toml", load("cd_two_beams.toml")),
                      ("cd_mpc_64, no MD", variant(load("cd_mpc_64.toml"), disturbance=no_md))):
        for kalman in (False, True):
            cells = []
            for lab in labels:
                r, rg, _ = closed_loop(cfg, kalman, lab)
                cells.append(f"{lab} {r:.3f} [{rg:.3f}]")
            print(f"  {name:<18} {'kalman' if kalman else 'step':<7}" + "  ".join(cells), flush=True)


if __name__ == "__main__":
    main()
