"""`papercd reproduce --quick` as a smoke test, and its numbers against independent computations."""

import tomllib

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import papercd as pc
from papercd.cli import app
from papercd.report.claims import FAILS, HOLDS, RETUNE, UNTESTABLE, effective_delay_low_frequency
from papercd.report.specs import table1_specs


# session scope: a module-scoped fixture is set up again whenever an xdist worker comes back to this module
# after a test of another one (worksteal interleaves them), and the quick run is the suite's longest setup
@pytest.fixture(scope="session")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "report"
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, result.output


def test_report_and_figures_are_written(quick_run):
    out, output = quick_run
    for name in ("report.md", "report.html", "metrics.csv", "metrics.parquet", "margins.csv", "claims.csv",
                 "parameters.toml", "monte_carlo.parquet"):
        assert (out / name).stat().st_size > 100, name
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert len(figs) >= 12
    md = (out / "report.md").read_text()
    # every figure the report links exists
    links = [line.split("](")[1].rstrip(")") for line in md.splitlines() if line.startswith("![") and "](" in line]
    assert len(links) >= 12
    for link in links:
        assert (out / link).exists(), link
    assert "<table>" in (out / "report.html").read_text()
    assert "claims" in output  # the summary table printed at the end


def test_parameters_file_holds_table1_exactly(quick_run):
    out, _ = quick_run
    params = tomllib.loads((out / "parameters.toml").read_text())
    m = params["as printed"]["M-PADRC"]
    assert m["b0"] == pytest.approx(2 * 1.14 / 2.43)
    assert m["wo"] == pytest.approx(3.2 * 1.96)
    assert (m["pm"], m["tf"], m["feedback"]) == (6.58, 8.0, "filtered")
    assert params["as printed"]["ADRC"]["b0"] == pytest.approx(2.9 * 1.14 / 2.43)


def test_every_claim_has_a_verdict(quick_run):
    out, _ = quick_run
    claims = pd.read_csv(out / "claims.csv")
    assert set(claims.verdict) <= {HOLDS, RETUNE, FAILS, UNTESTABLE}
    sections = " ".join(claims.section.astype(str))
    for sec in ("3.1", "3.2", "3.3", "4.1", "4.2", "4.3", "conclusion (1)", "conclusion (2)", "conclusion (3)"):
        assert sec in sections, sec


def test_table1_stability_verdicts_agree_with_simulation(quick_run):
    """The report's frequency-domain verdict for each printed loop matches an independent long simulation."""
    out, _ = quick_run
    margins = pd.read_csv(out / "margins.csv")
    printed = margins[margins["set"] == "as printed"]
    specs = table1_specs()
    cases = {"nominal": (1.0, 1.0, 1.0), "mismatch": (1.2, 1.3, 0.9), "delay+20%": (1.0, 1.0, 1.2)}
    for row in printed.itertuples():
        if row.controller == "FuzzyPID-FSmith":
            continue  # nonlinear: its frequency-domain verdict is for frozen gains only
        plant = pc.FOPDT(1.14, 2.43, 8.0).scaled(*cases[row.case])
        res = pc.simulate(plant, specs[row.controller].build(0.02), t_end=400, dt=0.02)
        e = np.abs(res.y - res.r)
        grows = (not np.all(np.isfinite(e))) or np.max(e[-2500:]) > 2 * np.max(e[5000:7500]) + 1e-3 \
            or np.max(e[-2500:]) > 1.0
        assert grows == (not row.stable), (row.controller, row.case)


def test_claim_c9_lists_exactly_the_unstable_printed_loops(quick_run):
    out, _ = quick_run
    margins = pd.read_csv(out / "margins.csv")
    claims = pd.read_csv(out / "claims.csv").set_index("id")
    printed = margins[margins["set"] == "as printed"]
    unstable = printed[~printed.stable]
    text = claims.loc["C9", "numbers"]
    for r in unstable.itertuples():
        assert f"{r.controller} ({r.case})" in text
    assert (claims.loc["C9", "verdict"] == FAILS) == (len(unstable) > 0)


def test_readings_offset_and_no_offset(quick_run):
    """With the reproduction's tuned M-PADRC on the mismatch plant, the weighted reading settles at
    r K pm / (K + (pm - 1) K_m) and the filtered one at r (long runs, independent of the report's windows)."""
    out, _ = quick_run
    params = tomllib.loads((out / "parameters.toml").read_text())
    plant = pc.FOPDT(1.2 * 1.14, 1.3 * 2.43, 0.9 * 8.0)
    finals = {}
    for reading in ("weighted", "filtered"):
        p = dict(params["M-PADRC readings"][f"{reading} (tuned)"])
        ts = p.pop("ts")
        for key in ("kind", "source", "notes"):
            p.pop(key, None)
        p["model"] = pc.FOPDT(**p["model"])
        res = pc.simulate(plant, pc.MPADRC(ts=ts, **p), t_end=1500, dt=ts)
        assert np.ptp(res.y[-2000:]) < 1e-4  # at rest
        finals[reading] = res.y[-1]
        pm = p["pm"]
    k, km = 1.2 * 1.14, 1.14
    assert finals["weighted"] == pytest.approx(k * pm / (k + (pm - 1) * km), abs=1e-3)
    assert finals["filtered"] == pytest.approx(1.0, abs=1e-3)


def test_effective_delay_matches_closed_form():
    """Low-frequency phase delay of H/G_m = e^{-ls} + W (1 - e^{-ls}) is l/pm (series expansion: 1 - l s / pm)."""
    for pm in (1.5, 4.0, 6.58, 20.0):
        spec = table1_specs()["M-PADRC"]
        spec.params = dict(spec.params, pm=pm)
        assert effective_delay_low_frequency(spec) == pytest.approx(8.0 / pm, rel=1e-6)


# ------------------------------------------------------------------ issue 14: fronts, claims at the fronts' points
def test_fronts_table_is_what_its_parameters_give(quick_run):
    """Each published front point re-simulates (tuner scenario, one loop at a time) to its worst IAE."""
    from papercd.control.registry import make_controller
    from papercd.plant.disturbances import Step
    from papercd.tuning import uncertainty_set

    out, _ = quick_run
    fr = pd.read_csv(out / "fronts.csv")
    assert set(fr.bound) == {"ms_max", "tv_max"}
    assert set(fr.controller) == {"M-PADRC", "PADRC", "FuzzyPID-FSmith", "ADRC", "PI (tuned)", "Filtered Smith PI",
                                  "LADRC2", "NLADRC"}
    nominal = pc.FOPDT(1.14, 2.43, 8.0)
    plants = uncertainty_set(nominal)
    kinds = {"M-PADRC": "mpadrc", "PI (tuned)": "pi", "Filtered Smith PI": "filtered_smith_pi"}
    checked = 0
    for row in fr[fr.feasible & fr.controller.isin(list(kinds))].itertuples():
        kind = kinds[row.controller]
        params = {c[6:]: getattr(row, c) for c in fr.columns if c.startswith("param_") and np.isfinite(getattr(row, c))}
        extra = {"model": nominal} if kind != "pi" else {}
        worst = max(float(np.trapezoid(np.abs(np.ravel(s.r) - np.ravel(s.y)), dx=0.05)) for s in (
            pc.simulate(plants[i], make_controller(kind, ts=0.05, **extra, **params), t_end=120.0, dt=0.05,
                        disturbance=Step(60.0, -0.5)) for i in range(plants.batch_size)))
        assert worst == pytest.approx(row.worst_iae, rel=1e-9)
        assert row.max_ms <= row.value * (1 + 1e-9) if row.bound == "ms_max" else row.max_tv <= row.value * (1 + 1e-9)
        checked += 1
    assert checked >= 8


def test_comparison_claims_say_where_on_the_fronts_they_hold(quick_run):
    out, _ = quick_run
    claims = pd.read_csv(out / "claims.csv").set_index("id")
    fm = pd.read_csv(out / "front_metrics.csv")
    for cid, case, window, col in (("C10", "nominal", "tracking", "iae"), ("C13", "mismatch", "disturbance", "iae"),
                                   ("C16", "nominal", "tracking", "tv_u")):
        text = claims.loc[cid, "fronts"]
        assert "MS front" in text and "TV front" in text
        # recompute the verdict at every Ms-front point from the published front metrics
        sel = fm[(fm.bound == "ms_max") & (fm.case == case) & (fm.window == window)
                 & fm.controller.isin(["M-PADRC", "PADRC", "FuzzyPID-FSmith", "ADRC"])]
        for v, g in sel.groupby("value"):
            vals = g.set_index("controller")[col].where(~g.set_index("controller").unstable, np.inf)
            holds = vals.idxmin() == "M-PADRC"
            name = f"Ms <= {v:g}"
            listed_yes = ("holds at" in text) and name in text.split("MS front")[1].split(";")[0].split("not at")[0]
            assert holds == listed_yes, (cid, name, text)
    assert claims.loc["C22", "verdict"] == FAILS and "P_m + 1" in claims.loc["C22", "numbers"]
    # evidence names the figure files as they are written
    figs = {p.name for p in (out / "figures").glob("*.png")}
    for ev in claims.evidence:
        for token in str(ev).replace(";", " ").split():
            if token.startswith("figures/") and "*" in token:
                stem = token.split("*")[-1]
                assert any(f.endswith(stem) for f in figs), token


def test_misreadings_are_shown_with_numbers(quick_run):
    from papercd.report.misreadings import controller_alone, gain_crossings, weighted_steady_state

    specs = table1_specs()
    alone = controller_alone(specs["M-PADRC"], t_end=60.0, dt=0.01)
    assert alone["grows"]  # the controller's own loop diverges with the process disconnected
    g = gain_crossings(specs["PADRC"], pc.FOPDT(1.14, 2.43, 8.0))
    assert g["stable"] and g["reported_pm"] < 0 and g["w"].size > 3
    assert g["reported_pm"] == pytest.approx(g["pm"][np.argmin(np.abs(g["pm"]))])
    # the weighted reading's load offset: closed form against a long run (nominal plant, load -0.5)
    out, _ = quick_run
    params = tomllib.loads((out / "parameters.toml").read_text())["M-PADRC readings"]["weighted (tuned)"]
    p = {k: v for k, v in params.items() if k not in ("kind", "source", "notes", "ts")}
    p["model"] = pc.FOPDT(**p["model"])
    from papercd.plant.disturbances import Step

    res = pc.simulate(pc.FOPDT(1.14, 2.43, 8.0), pc.MPADRC(ts=params["ts"], **p), t_end=3000, dt=params["ts"],
                      disturbance=Step(80.0, -0.5))
    y = np.ravel(res.y)
    assert np.ptp(y[-2000:]) < 1e-4
    assert y[-1] == pytest.approx(weighted_steady_state(1.14, 1.14, p["pm"], 1.0, -0.5), abs=1e-3)
    md = (out / "report.md").read_text()
    assert "y_ss = K (r p_m + (p_m - 1) K_m w) / (K + (p_m - 1) K_m)" in md
