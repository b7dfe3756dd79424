"""The paper's claims, each with a verdict computed from this run's numbers.

Verdicts: ``holds``, ``holds only with re-tuning``, ``does not hold``,
``cannot be tested``. Every verdict is a rule written below in code over the
metrics and margins of the run, never typed in by hand; the ``evidence``
column says which figure or table shows it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..plant.fopdt import FOPDT
from .scenarios import PAPER_PLANT, PAPER_WINDOW_NAMES, PAPER_WINDOWS
from .specs import ControllerSpec

__all__ = ["evaluate_claims", "HOLDS", "RETUNE", "FAILS", "UNTESTABLE", "effective_delay_low_frequency",
           "step_delay"]

HOLDS, RETUNE, FAILS, UNTESTABLE = "holds", "holds only with re-tuning", "does not hold", "cannot be tested"
TS = 0.01


class _Data:
    def __init__(self, metrics: pd.DataFrame, margins: pd.DataFrame) -> None:
        self.m = metrics
        self.g = margins

    def metric(self, set_name: str, ctrl: str, case: str, window: str, col: str) -> float:
        sel = self.m[(self.m["set"] == set_name) & (self.m.controller == ctrl) & (self.m.case == case)
                     & (self.m.window == window)]
        return float(sel[col].iloc[0]) if len(sel) else float("nan")

    def stable(self, set_name: str, ctrl: str, case: str) -> bool:
        sel = self.g[(self.g["set"] == set_name) & (self.g.controller == ctrl) & (self.g.case == case)]
        return bool(sel["stable"].iloc[0] and sel["settled"].iloc[0]) if len(sel) else False

    def margin(self, set_name: str, ctrl: str, case: str, col: str) -> float:
        sel = self.g[(self.g["set"] == set_name) & (self.g.controller == ctrl) & (self.g.case == case)]
        return float(sel[col].iloc[0]) if len(sel) else float("nan")

    def best(self, set_name: str, among: list[str], case: str, window: str, col: str) -> str | None:
        """The controller with the smallest value (unstable runs count as worst)."""
        vals = {c: (self.metric(set_name, c, case, window, col) if self.stable(set_name, c, case) else np.inf)
                for c in among}
        vals = {c: (np.inf if np.isnan(v) else v) for c, v in vals.items()}
        best = min(vals, key=vals.get)
        return best if np.isfinite(vals[best]) else None


def effective_delay_low_frequency(spec: ControllerSpec) -> float:
    """Apparent dead time of the M-PADRC feedback signal relative to the delay-free model.

    ``-d/d omega arg(H(j omega) / G_m(j omega))`` at ``omega -> 0``, where ``H``
    is the matched-model response of ``y_fb`` to ``u``:
    ``H / G_m = e^{-l s} + W(s) (1 - e^{-l s})``. Computed numerically from the
    exact expression (no Pade) at a small frequency.
    """
    p = spec.params
    pm, l = float(p["pm"]), float(p["model"]["delay"])
    w = 1e-5
    s = 1j * w
    wf = (2 * pm - 2) / (l * s + 2 * pm)
    h = np.exp(-l * s) + wf * (1 - np.exp(-l * s))
    return float(-np.angle(h) / w)


def step_delay(spec: ControllerSpec, fraction: float = 0.5) -> tuple[float, float]:
    """Time for the feedback signal's step response to reach ``fraction`` of its final value.

    Parameters
    ----------
    spec : ControllerSpec
        An M-PADRC specification (its model is taken as the plant: matched model).
    fraction : float
        Fraction of the final value (0.5: the 50 % time).

    Returns
    -------
    tuple of float
        The time for M-PADRC's feedback signal and for the delay-free model
        alone; their difference is an apparent delay.
    """
    from ..control.registry import make_controller

    p = dict(spec.params)
    model = FOPDT(**p.pop("model"))
    ctrl = make_controller("mpadrc", model=model, ts=TS, **p)
    t, y = ctrl.feedback_signal_response(60.0)
    final = float(model.gain[0])
    t_m = float(t[np.argmax(y >= fraction * final)])
    t_free = float(-model.time_constant[0] * np.log(1 - fraction))
    return t_m, t_free


def _idx(name: str) -> int:
    """Position of coefficient ``A4``..``A0`` / ``C3``..``C0`` in its highest-power-first array."""
    top = 4 if name.startswith("A") else 3
    return top - int(name[-1])


def _tf_sweep(tuned: ControllerSpec, dt: float) -> pd.DataFrame:
    """The tuned M-PADRC with its filter coefficient varied, on the mismatch plant (section 3.3)."""
    from ..analysis.margins import margins
    from ..plant.disturbances import Step
    from ..sim.engine import simulate

    plant = PAPER_PLANT.scaled(1.2, 1.3, 0.9)
    rows = []
    for tf in (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0):
        spec = replace(tuned, label=f"tf={tf:g}", params=dict(tuned.params, tf=tf))
        res = simulate(plant, spec.build(), 160.0, dt, setpoint=1.0, disturbance=Step(80.0, -0.5))
        m = res.metrics(windows=PAPER_WINDOWS, names=PAPER_WINDOW_NAMES)
        trk = m[m.window == "tracking"].iloc[0]
        mg = margins(plant, spec.build())
        rows.append(dict(tf=tf, overshoot_pct=float(trk.overshoot_pct), settling_time=float(trk.settling_time),
                         iae_tracking=float(trk.iae), ms=float(mg.ms), stable=bool(mg.stable)))
    return pd.DataFrame(rows)


def _fig_tf_sweep(df: pd.DataFrame, path: Path) -> None:
    from .._plotting import pyplot

    plt = pyplot()

    fig, ax = plt.subplots(1, 3, figsize=(11, 3.3))
    x = df.tf.to_numpy()
    for a, col, name in zip(ax, ("overshoot_pct", "settling_time", "ms"), ("overshoot [%]", "settling time [s]",
                                                                          "Ms")):
        a.plot(x, df[col], "o-")
        a.set_xscale("symlog", linthresh=1)
        a.set_xlabel("filter coefficient tf [s]")
        a.set_title(name, fontsize=9)
        a.grid(True, alpha=0.3)
    fig.suptitle("Tuned M-PADRC on the mismatch plant, tf varied (section 3.3's claim)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


P, F = "as printed", "fairly tuned"
FOUR = ["M-PADRC", "PADRC", "FuzzyPID-FSmith", "ADRC"]


@dataclass
class _Context:
    """What the claims read: the run's tables, the two M-PADRC specifications, and where extras go."""

    d: _Data
    printed_m: ControllerSpec
    tuned_m: ControllerSpec
    figures_dir: Path
    dt: float
    extras: dict[str, Any] = field(default_factory=dict)
    front_metrics: pd.DataFrame | None = None

    @property
    def pm(self) -> float:
        """Table 1's p_m."""
        return float(self.printed_m.params["pm"])

    @property
    def l(self) -> float:  # noqa: E743 - the paper's symbol
        """The model's dead time."""
        return float(self.printed_m.params["model"]["delay"])


def _row(cid: str, section: str, claim: str, verdict: str, evidence: str, numbers: str,
         fronts: str = "-") -> dict[str, Any]:
    return dict(id=cid, section=section, claim=claim, verdict=verdict, numbers=numbers, fronts=fronts,
                evidence=evidence)


def _slug(case: str) -> str:
    """A plant case as it appears in the figure file names."""
    return case.replace(" ", "-").replace("%", "pct").replace("+", "p")


_FRONT_NAMES = {"ms_max": "Ms <= {:g}", "tv_max": "TV <= {:.3g}"}


def _front_holds(ctx: _Context, case: str, window: str, col: str) -> str:
    """At which points of the Pareto fronts M-PADRC has the smallest ``col`` among the paper's four.

    Every point's controllers are the ones tuned at that point of the front (the paper's 160 s
    experiment on ``case``); a kind whose run is unstable there counts as worst.
    """
    fm = ctx.front_metrics
    if fm is None or not len(fm):
        return "-"
    parts = []
    for bound in ("ms_max", "tv_max"):
        sel = fm[(fm.bound == bound) & (fm.case == case) & (fm.window == window) & fm.controller.isin(FOUR)]
        yes, no = [], []
        for v, g in sel.groupby("value"):
            vals = {r.controller: (float(getattr(r, col)) if not bool(r.unstable) else np.inf)
                    for r in g.itertuples()}
            vals = {c: (np.inf if not np.isfinite(x) else x) for c, x in vals.items()}
            if "M-PADRC" not in vals:
                continue
            best = min(vals, key=vals.get)
            (yes if best == "M-PADRC" and np.isfinite(vals[best]) else no).append(
                (_FRONT_NAMES[bound].format(v), best))
        if yes or no:
            if not yes:
                parts.append(f"{bound.split('_')[0].upper()} front: at no point (best: "
                             f"{', '.join(sorted({b for _, b in no}))})")
            else:
                parts.append(f"{bound.split('_')[0].upper()} front: holds at {', '.join(n for n, _ in yes)}"
                             + (f"; not at {', '.join(n for n, _ in no)}" if no else ""))
    return "; ".join(parts) if parts else "-"


# ------------------------------------------------------------------ 3.1: the weighted feedback signal
def _c1_effective_delay(ctx: _Context) -> list[dict[str, Any]]:
    pm, l = ctx.pm, ctx.l
    lf = effective_delay_low_frequency(ctx.printed_m)
    t_half, t_free = step_delay(ctx.printed_m)
    ok = abs(lf - l / pm) < 0.01 * l / pm
    return [_row("C1", "3.1, eq. (15)", "The weighted feedback signal sees the dead time cut from l to l/p_m.",
                 HOLDS if ok else FAILS, "claims table (numbers); test_reproduce.py checks the closed form",
                 f"l/p_m = {l / pm:.3f} s; low-frequency phase delay of y_fb/G_m = {lf:.3f} s; the step response "
                 f"reaches 50 % at {t_half:.2f} s against {t_free:.2f} s for the delay-free model "
                 f"(apparent delay {t_half - t_free:.2f} s), but it is not a dead time: "
                 f"a fraction (p_m-1)/p_m = {(pm - 1) / pm:.2f} responds at once and the rest arrives after "
                 f"l = {l:g} s")]


def _c2_large_pm(ctx: _Context) -> list[dict[str, Any]]:
    return [_row("C2", "3.1, after eq. (15)", "For large P_m and a_m, b_m close to a, b, y(t) ~ b/(a + b).",
                 UNTESTABLE, "-", "as printed the expression has no s and is not a signal; read as b/(s + a) "
                 "(the delay-free model) it is the p_m -> inf limit of C1")]


def _c3_c4_mismatch_filter(ctx: _Context) -> list[dict[str, Any]]:
    """3.1: the filter on y_d improves robustness; 3.3: tf too small overshoots, too large is slow."""
    sweep = _tf_sweep(ctx.tuned_m, ctx.dt)
    ctx.extras["tf_sweep"] = sweep
    _fig_tf_sweep(sweep, ctx.figures_dir / "tf_sweep.png")
    st = sweep[sweep.stable]
    small = sweep[sweep.tf <= 1.0]
    large = sweep[sweep.tf >= 16.0]
    ms_small = float(small.ms.min()) if len(small) else np.nan
    ms_large = float(large.ms.min()) if len(large) else np.nan
    robust = bool(np.isfinite(ms_large) and (not np.isfinite(ms_small) or ms_large <= ms_small))
    c3 = _row("C3", "3.1", "Filtering the model-mismatch signal y_d (first-order filter) mitigates model mismatch "
              "and enhances robustness.", HOLDS if robust else FAILS, "figures/tf_sweep.png; tf-sweep table",
              f"Ms on the mismatch plant: {ms_small:.3g} with tf <= 1 s against {ms_large:.3g} with tf >= 16 s "
              f"(tuned M-PADRC, other parameters fixed)")
    if len(st) >= 3:
        os_small, os_big = float(st.overshoot_pct.iloc[0]), float(st.overshoot_pct.iloc[-1])
        ts_small, ts_big = float(st.settling_time.iloc[0]), float(st.settling_time.iloc[-1])
        verdict = HOLDS if os_small > os_big and ts_big > ts_small else FAILS
        nums = (f"stable tf values {st.tf.min():g}-{st.tf.max():g} s: overshoot {os_small:.1f} % -> "
                f"{os_big:.1f} %, settling {ts_small:.1f} s -> {ts_big:.1f} s as tf grows")
    else:
        verdict, nums = UNTESTABLE, "fewer than three stable tf values"
    c4 = _row("C4", "3.3", "Under mismatch, too small a filter coefficient T_m gives large overshoot and "
              "oscillation, too large a one a slow response.", verdict, "figures/tf_sweep.png", nums)
    return [c3, c4]


# ------------------------------------------------------------------ 3.2: the open loop
def _c5_pm_one_is_ladrc(ctx: _Context) -> list[dict[str, Any]]:
    from ..control.registry import make_controller

    tuned = ctx.tuned_m.params
    b0, wc, wo = (float(tuned[k]) for k in ("b0", "wc", "wo"))
    m1 = make_controller("mpadrc", b0=b0, wc=wc, wo=wo, model=FOPDT(**tuned["model"]), pm=1.0, tf=0.0, ts=TS)
    w = np.logspace(-3, 1, 50)
    cfb = -m1.linear_form().frequency_response(w)[1]
    s = 1j * w
    closed = ((2 * wc * wo + wo**2) * s + wc * wo**2) / (b0 * s * (s + wc + 2 * wo))
    err = float(np.max(np.abs(cfb / closed - 1)))
    return [_row("C5", "3.2, eq. (22)", "With the approximation parameter at 1 the open loop is that of "
                 "conventional LADRC, poles at 0 and -(2 w_o + w_c).", HOLDS if err < 1e-6 else FAILS,
                 "claims table", f"M-PADRC with p_m = 1, tf = 0 against the closed form: max relative error "
                 f"{err:.1e}. The paper writes 'l_m = 1'; the algebra needs p_m = 1")]


def _c21_eq21_coefficients(ctx: _Context) -> list[dict[str, Any]]:
    from ..analysis.claims import eq21_coefficients

    p = ctx.printed_m.params
    e21 = eq21_coefficients(float(p["b0"]), float(p["wc"]), float(p["wo"]), FOPDT(**p["model"]), ctx.pm)
    bad = list(e21["mismatch"])

    def coeff(kind: str, n: str) -> float:
        return float(np.ravel(e21[f"{kind}_{'A' if n.startswith('A') else 'C'}"])[_idx(n)])

    detail = ", ".join(f"{n}: printed {coeff('paper', n):.4g} vs {coeff('algebra', n):.4g}" for n in bad)
    return [_row("C21", "3.2, eq. (21)", "The printed coefficients A_4..A_0, C_3..C_0 give the open loop of the "
                 "modified structure.", HOLDS if not bad else FAILS,
                 "claims table; papercd.analysis.claims.eq21_coefficients",
                 ("all coefficients agree with the algebra of eq. (14)" if not bad else
                  f"differ from the algebra of the eq. (14) structure (Table 1 values): {detail}"))]


def _c6_poles_move_left(ctx: _Context) -> list[dict[str, Any]]:
    """Eq. (23) against eq. (22), and why Table 1's M-PADRC fails (an extra table)."""
    from ..analysis.margins import margins
    from ..control.registry import make_controller

    d, pm, l = ctx.d, ctx.pm, ctx.l
    bm, am = float(PAPER_PLANT.b[0]), float(PAPER_PLANT.a[0])
    pb0, pwc, pwo = (float(ctx.printed_m.params[k]) for k in ("b0", "wc", "wo"))
    b0, wc, wo = (float(ctx.tuned_m.params[k]) for k in ("b0", "wc", "wo"))
    p22 = np.roots([1.0, 2 * pwo + pwc, 0.0])
    p23 = np.roots([pb0, pb0 * (2 * pwo + pwc) + bm / am * (2 * pwo * pwc + pwo**2), bm / am * pwc * pwo**2])
    moved_left = bool(np.max(p23.real) < np.max(p22.real) + 1e-12)
    lad_same = make_controller("ladrc", b0=pb0, wc=pwc, wo=pwo, ts=TS)
    mg_l = margins(PAPER_PLANT, lad_same)
    m_st = d.stable(P, "M-PADRC", "nominal")
    t_st = d.stable(F, "M-PADRC", "nominal")
    ml_t = margins(PAPER_PLANT, make_controller("ladrc", b0=b0, wc=wc, wo=wo, ts=TS))
    dm_m, dm_l = d.margin(F, "M-PADRC", "nominal", "dm"), float(ml_t.dm) if ml_t.stable else 0.0
    enh = dm_m > dm_l
    verdict = HOLDS if (moved_left and enh and m_st) else RETUNE if (moved_left and enh and t_st) else FAILS
    row = _row("C6", "3.2, eq. (23)", "The modified structure moves the open-loop poles left compared with eq. (22) "
               "and so enhances stability.", verdict,
               "margins table", f"eq. (22) poles {np.round(p22, 3).tolist()}, eq. (23) poles "
               f"{np.round(p23, 3).tolist()} (Table 1 values): moved left = {moved_left}. But the poles of an open "
               f"loop do not decide closed-loop stability: Table 1 M-PADRC on the nominal plant is "
               f"{'stable' if m_st else 'unstable'}, LADRC with the same b0, w_c, w_o is "
               f"{'stable' if mg_l.stable else 'unstable'}. Tuned parameters: delay margin {dm_m:.2f} s for "
               f"M-PADRC against {dm_l:.2f} s for LADRC with the same b0, w_c, w_o")
    # why Table 1's M-PADRC fails: the ESO loop's own delay tolerance against the delay it is left with
    k, t = float(PAPER_PLANT.gain[0]), float(PAPER_PLANT.time_constant[0])
    lad_free = margins(FOPDT(k, t, 0.0), lad_same)
    lad_eff = margins(FOPDT(k, t, l / pm), lad_same)
    ctx.extras["table1_explanation"] = dict(effective_delay=l / pm, ladrc_delay_margin_delay_free=float(lad_free.dm),
                                            ladrc_stable_with_effective_delay=bool(lad_eff.stable))
    return [row]


def _c22_eq18(ctx: _Context) -> list[dict[str, Any]]:
    """Eq. (18) against the algebra of eqs. (5), (14), (16), (17) (numerically; the tests do it symbolically)."""
    from .misreadings import eq18_check

    p = ctx.printed_m.params
    pts = (0.3 + 0.7j, 1.1 + 0.05j, 0.02 + 2.0j)
    checks = [eq18_check(float(p["b0"]), float(p["wc"]), float(p["wo"]), ctx.pm, FOPDT(**p["model"]), s)
              for s in pts]
    slip = all(abs(c["ratio_r"] - c["one_over_p1"]) < 1e-9 * abs(c["one_over_p1"])
               and abs(c["ratio_y"] - c["one_over_p1"]) < 1e-9 * abs(c["one_over_p1"]) for c in checks)
    same = all(abs(c["ratio_r"] - 1) < 1e-9 and abs(c["ratio_y"] - 1) < 1e-9 for c in checks)
    c0 = checks[0]
    return [_row("C22", "3.2, eq. (18)", "Substituting eqs. (16), (17) into the control law (5) gives eq. (18).",
                 HOLDS if same else FAILS, "claims table; tests/test_claims_eq18.py (symbolic, sympy)",
                 ("eq. (18) agrees with the algebra" if same else
                  f"the bracket of eq. (18)'s right-hand side lacks the factor P_m + 1 its denominator carries: "
                  f"printed / derived coefficient of r and of y_p = 1/(P_m + 1) at "
                  f"{len(pts)} frequencies (at s = {pts[0]}: {c0['ratio_r']:.4f} vs 1/(P_m + 1) = "
                  f"{c0['one_over_p1']:.4f}){'' if slip else '; and not only that factor'}. The denominator "
                  f"also implies z_2's u-term -w_o^2 b0 u/(s + w_o)^2, where eq. (17) prints +"))]


# ------------------------------------------------------------------ 3.3: the tuning rules
def _c7_c8_tuning_rules(ctx: _Context) -> list[dict[str, Any]]:
    d, pm, l, printed = ctx.d, ctx.pm, ctx.l, ctx.printed_m.params
    bm = float(PAPER_PLANT.b[0])
    pb0, pwc, pwo = (float(printed[k]) for k in ("b0", "wc", "wo"))
    rules = dict(pm=2 * l / float(PAPER_PLANT.time_constant[0]), tf=l)
    consistent = (abs(rules["pm"] - pm) < 0.01 and abs(rules["tf"] - float(printed["tf"])) < 1e-9
                  and 2 <= pb0 / bm <= 5 and 2 <= pwo / pwc <= 5)
    m_st = d.stable(P, "M-PADRC", "nominal")
    c7 = _row("C7", "3.3, eq. (24)", "Table 1's M-PADRC follows the tuning rules p_m = 2 l_m/T, T_m = l_m, "
              "b0 = (2-5) b, w_o = (2-5) w_c.", HOLDS if consistent else FAILS, "parameters.toml",
              f"2 l_m/T = {rules['pm']:.3f} (Table 1: {pm}), l_m = {l:g} (Table 1 T_m: {printed['tf']:g}), "
              f"b0/b = {pb0 / bm:.2f}, w_o/w_c = {pwo / pwc:.2f}")
    c8 = _row("C8", "3.3", "The rules give 'a large delay margin and minimal overshoot' for the paper's plant "
              "(Table 1).", HOLDS if m_st and d.margin(P, "M-PADRC", "nominal", "dm") > 1.0 else FAILS,
              "margins table; figures/nyquist_table1_mpadrc.png",
              f"Table 1 M-PADRC, nominal plant: {'stable' if m_st else 'unstable'}, delay margin "
              f"{d.margin(P, 'M-PADRC', 'nominal', 'dm'):.3g} s, Ms {d.margin(P, 'M-PADRC', 'nominal', 'ms'):.3g}")
    return [c7, c8]


# ------------------------------------------------------------------ 4: the comparisons
def _c9_table1_stable(ctx: _Context) -> list[dict[str, Any]]:
    unstable = [f"{c} ({case})" for c in FOUR for case in ("nominal", "mismatch", "delay+20%")
                if not ctx.d.stable(P, c, case)]
    return [_row("C9", "4, Table 1", "The Table 1 parameters give the stable responses of figs. 6-8.",
                 HOLDS if not unstable else FAILS, "margins table; figures/response_as-printed_*.png",
                 "unstable loops: " + (", ".join(unstable) if unstable else "none"))]


def _verdict_best(d: _Data, case: str, window: str, col: str) -> str:
    """M-PADRC best as printed: holds; best only when every kind is fairly tuned: holds with re-tuning."""
    if d.best(P, FOUR, case, window, col) == "M-PADRC":
        return HOLDS
    return RETUNE if d.best(F, FOUR, case, window, col) == "M-PADRC" else FAILS


def _comparison_text(d: _Data, case: str, window: str, col: str) -> str:
    parts = []
    for set_name in (P, F):
        vals = []
        for c in FOUR:
            v = d.metric(set_name, c, case, window, col)
            vals.append(f"{c} {'unstable' if not d.stable(set_name, c, case) else f'{v:.3g}'}")
        parts.append(f"{set_name}: " + ", ".join(vals))
    return "; ".join(parts)


_CASES = (("C10", "nominal", "4.1", "fig. 6"), ("C12", "mismatch", "4.2", "fig. 7"),
          ("C14", "delay+20%", "4.3", "fig. 8"))


def _c10_c15_best_iae(ctx: _Context) -> list[dict[str, Any]]:
    d, rows = ctx.d, []
    for cid, case, sec, fig in _CASES:
        rows.append(_row(cid, f"{sec}, {fig}", f"{case} plant: M-PADRC tracks the setpoint better (smallest tracking "
                         f"IAE) than PADRC, FuzzyPID-FSmith and ADRC.", _verdict_best(d, case, "tracking", "iae"),
                         f"metrics table; figures/response_*_{_slug(case)}.png",
                         _comparison_text(d, case, "tracking", "iae"), _front_holds(ctx, case, "tracking", "iae")))
        rows.append(_row(f"C{int(cid[1:]) + 1}", f"{sec}, {fig}", f"{case} plant: M-PADRC recovers from the load "
                         f"disturbance faster (smallest disturbance IAE) than the other three.",
                         _verdict_best(d, case, "disturbance", "iae"),
                         f"metrics table; figures/response_*_{_slug(case)}.png",
                         _comparison_text(d, case, "disturbance", "iae"),
                         _front_holds(ctx, case, "disturbance", "iae")))
    return rows


def _c16_c18_smoothest(ctx: _Context) -> list[dict[str, Any]]:
    """Smoother control: total variation of u in the tracking window."""
    sections = {"nominal": "4.1", "mismatch": "4.2", "delay+20%": "4.3"}
    return [_row(cid, sections[case], f"{case} plant: the M-PADRC control signal is the smoothest of the four "
                 f"(smallest total variation of u while tracking).", _verdict_best(ctx.d, case, "tracking", "tv_u"),
                 "metrics table (tv_u)", _comparison_text(ctx.d, case, "tracking", "tv_u"),
                 _front_holds(ctx, case, "tracking", "tv_u"))
            for cid, case in (("C16", "nominal"), ("C17", "mismatch"), ("C18", "delay+20%"))]


def _c19_no_offset(ctx: _Context) -> list[dict[str, Any]]:
    """4.3: no steady-state error under +20 % delay."""
    d = ctx.d
    sse_p = d.metric(P, "M-PADRC", "delay+20%", "tracking", "ss_error")
    sse_t = d.metric(F, "M-PADRC", "delay+20%", "tracking", "ss_error")
    ok_p = d.stable(P, "M-PADRC", "delay+20%") and abs(sse_p) < 0.01
    ok_t = d.stable(F, "M-PADRC", "delay+20%") and abs(sse_t) < 0.01
    return [_row("C19", "4.3", "Delay +20 %: M-PADRC reaches the setpoint without steady-state error.",
                 HOLDS if ok_p else RETUNE if ok_t else FAILS, "metrics table (ss_error)",
                 f"steady-state error (mean of e over 70-80 s): as printed {sse_p:.3g}"
                 f"{'' if d.stable(P, 'M-PADRC', 'delay+20%') else ' (unstable)'}, tuned {sse_t:.3g}")]


def _c20_padrc_poor(ctx: _Context) -> list[dict[str, Any]]:
    """2.2 / 3.1: PADRC is not ideal under high uncertainty."""
    d = ctx.d
    padrc_bad = not d.stable(P, "PADRC", "mismatch") or not d.stable(P, "PADRC", "delay+20%")
    return [_row("C20", "1, 3.1", "PADRC performs poorly (up to instability) when the machine speed changes the "
                 "model.", HOLDS if padrc_bad else FAILS, "margins table",
                 f"Table 1 PADRC stable: nominal {d.stable(P, 'PADRC', 'nominal')}, mismatch "
                 f"{d.stable(P, 'PADRC', 'mismatch')}, delay+20% {d.stable(P, 'PADRC', 'delay+20%')}")]


# ------------------------------------------------------------------ 5: the conclusions
_CONCLUSIONS = (
    ("K1", "5, conclusion (1)", "Nominal model: M-PADRC gives good steady-state error, overshoot and disturbance "
     "rejection (better than the rivals).", ["C10", "C11", "C16"]),
    ("K2", "5, conclusion (2)", "Parameter perturbation: M-PADRC tracks and recovers better than FuzzyPID-FSmith "
     "and PADRC, with a smoother controller output.", ["C12", "C13", "C17"]),
    ("K3", "5, conclusion (3)", "Delay +20 %: M-PADRC's tracking is significantly better than the other three.",
     ["C14", "C19"]),
)


def _conclusions(claims: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each conclusion holds when all its claims hold, with re-tuning when they hold at least with it."""
    rows = []
    for cid, section, claim, ids in _CONCLUSIONS:
        vs = [c["verdict"] for c in claims if c["id"] in ids]
        verdict = HOLDS if all(v == HOLDS for v in vs) else RETUNE if all(v in (HOLDS, RETUNE) for v in vs) else FAILS
        listed = ", ".join(ids)
        rows.append(_row(cid, section, claim, verdict, listed, f"summary of {listed}"))
    return rows


#: The claims in the order of the report's table (each function returns its rows).
CLAIMS = (_c1_effective_delay, _c2_large_pm, _c3_c4_mismatch_filter, _c5_pm_one_is_ladrc, _c21_eq21_coefficients,
          _c22_eq18, _c6_poles_move_left, _c7_c8_tuning_rules, _c9_table1_stable, _c10_c15_best_iae, _c16_c18_smoothest,
          _c19_no_offset, _c20_padrc_poor)


def evaluate_claims(*, specs: dict[str, dict[str, ControllerSpec]], metrics: pd.DataFrame, margins: pd.DataFrame,
                    results: dict[str, Any], figures_dir: Path, quick: bool, dt: float = 0.01,
                    front_metrics: pd.DataFrame | None = None) -> tuple[list[dict[str, Any]], dict]:
    """Evaluate every claim; return the table rows and extra tables (tf sweep, pole check).

    Parameters
    ----------
    specs, metrics, margins, results
        What :func:`papercd.report.reproduce.run_reproduce` computed.
    figures_dir : Path
        Where extra figures go.
    quick : bool
        Smoke-test size (same rules, fewer plants).
    dt : float
        Simulation step of the extra runs.
    front_metrics : pandas.DataFrame, optional
        The paper's experiment at every point of the Pareto fronts (``bound``, ``value`` columns):
        the comparison claims then also say at which points they hold.
    """
    ctx = _Context(_Data(metrics, margins), specs[P]["M-PADRC"], specs[F]["M-PADRC"], Path(figures_dir), dt,
                   front_metrics=front_metrics)
    claims: list[dict[str, Any]] = []
    for claim in CLAIMS:
        claims += claim(ctx)
    return claims + _conclusions(claims), ctx.extras
