"""Single-loop identification: a bump-test record to an FOPDT, SOPDT or integrating model with a fractional delay.

:func:`identify` takes a record of time, actuator and measurement (irregular
samples, NaN gaps and dropouts allowed; one or several steps, a PRBS, a
doublet, any exciting input; an unknown initial steady state; optionally a
linear drift) and returns an :class:`IdentResult`.

Method
------
1. **Initial estimate** on the record's base grid: an ARX(1, 1) least-squares
   fit for every candidate whole-sample delay (the classic delay grid), then
   a scan of the output-error cost over a fine delay grid around it.
2. **Output-error fit** of the exact zero-order-hold response with the
   fractional delay (:mod:`papercd.ident._response`; for the FOPDT the same
   arithmetic as :class:`papercd.plant.DiscreteFOPDT`'s delay line) by
   ``scipy.optimize.least_squares``. The parameters that enter linearly
   (gain, initial steady state, drift) are projected out (variable
   projection), so the search is over the lags and the delay only. The
   response is continuous and piecewise smooth in the delay (never rounded
   to samples), so the fit does not stall at sample boundaries.
3. **Uncertainty**: the covariance ``s^2 (J^T J)^{-1}`` of all parameters
   at the optimum (``J`` the Jacobian of the model output, ``s^2`` the
   residual variance) gives 95 % intervals with Student's ``t``; the delay
   also gets a profile-likelihood interval (the delays whose best fit's
   residual sum of squares passes the F-test against the optimum), which
   does not assume the cost is quadratic in the delay.
4. **Validation**: fit % (NRMSE, as MATLAB's ``procest`` reports it:
   ``100 (1 - |y - y_hat| / |y - mean(y)|)``), a Ljung-Box whiteness test
   of the residuals and an F-test of their independence from past inputs.

``kind="auto"`` fits all three structures and keeps the one with the lowest
Bayesian information criterion, saying why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._record import IdentificationError, Record, base_grid, prepare_record
from ._response import KINDS, event_response, grid_response, grid_response_delays
from ._stats import ResidualTest, cross_correlation_test, whiteness_test

__all__ = ["identify", "IdentResult", "IdentificationError", "two_point", "model_response", "KINDS"]

LAG_NAMES = {"fopdt": ("time_constant",), "sopdt": ("time_constant", "time_constant_2"), "ipdt": ()}
CONFIDENCE = 0.95


def model_response(kind: str, params: dict[str, float], t: Any, u: Any) -> np.ndarray:
    """Exact response of a model to a held input: ``y(t) = K * (unit response to u - u[0])`` (no offset).

    Parameters
    ----------
    kind : {"fopdt", "sopdt", "ipdt"}
        Model structure.
    params : dict
        ``gain``, ``delay`` and the lags (``time_constant``, ``time_constant_2``).
    t : array_like
        Increasing sample times (any spacing).
    u : array_like
        Input at the sample times, held until the next sample.

    Returns
    -------
    numpy.ndarray
        Model output deviation at ``t`` (the process starts at steady state with ``u[0]``).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    t = np.asarray(t, dtype=float) - float(np.asarray(t, dtype=float)[0])
    u = np.asarray(u, dtype=float)
    du = np.diff(u)
    ch = np.flatnonzero(du != 0) + 1
    lags = tuple(float(params[n]) for n in LAG_NAMES[kind])
    return float(params["gain"]) * event_response(kind, lags, float(params["delay"]), t, t[ch], du[ch - 1])


class _Problem:
    """The output-error problem of one structure on one record, with the linear parameters projected out."""

    def __init__(self, rec: Record, kind: str, drift: bool) -> None:
        self.rec, self.kind = rec, kind
        self.slope = bool(drift or kind == "ipdt")  # an integrator's unknown balance input is a drift
        m = rec.mask
        self.t = rec.t[m]
        self.y = rec.y[m]
        cols = [np.ones(self.t.size)] + ([self.t] if self.slope else [])
        self.nuis = np.stack(cols, axis=1)
        self.q, self.r = np.linalg.qr(self.nuis)
        self.yp = self._perp(self.y)
        self.n_lags = len(LAG_NAMES[kind])
        self.evals = 0

    def _perp(self, v: np.ndarray) -> np.ndarray:
        return v - self.q @ (self.q.T @ v)

    def unit(self, lags: tuple[float, ...], delay: float) -> np.ndarray:
        """Unit-gain response at the measured samples."""
        self.evals += 1
        rec = self.rec
        if rec.on_grid:
            return grid_response(self.kind, lags, delay, rec.h, rec.w_grid)[rec.k[rec.mask]]
        return event_response(self.kind, lags, delay, self.t, rec.t_change, rec.du)

    def split(self, theta: np.ndarray) -> tuple[tuple[float, ...], float]:
        """``theta = (log T..., delay)`` to ``(lags, delay)``."""
        lags = tuple(float(np.exp(x)) for x in theta[: self.n_lags])
        return lags, float(theta[self.n_lags])

    def gain_and_residual(self, lags: tuple[float, ...], delay: float) -> tuple[float, np.ndarray]:
        """Best gain for the lags and delay, and the residual after the projection."""
        rp = self._perp(self.unit(lags, delay))
        den = float(rp @ rp)
        k = float(rp @ self.yp) / den if den > 0 else 0.0
        return k, self.yp - k * rp

    def residual(self, theta: np.ndarray) -> np.ndarray:
        """Variable-projection residual (for least_squares)."""
        return self.gain_and_residual(*self.split(theta))[1]

    def rss(self, theta: np.ndarray) -> float:
        """Residual sum of squares at ``theta``."""
        e = self.residual(np.asarray(theta, dtype=float))
        return float(e @ e)

    def scan(self, lags: tuple[float, ...], delays: np.ndarray) -> np.ndarray:
        """Residual sum of squares for fixed lags over many delays (vectorised on a grid record)."""
        rec = self.rec
        if not rec.on_grid:
            return np.array([self.rss(np.array([*np.log(lags), d])) for d in delays])
        self.evals += len(delays)
        u = grid_response_delays(self.kind, lags, np.asarray(delays, dtype=float), rec.h, rec.w_grid)[rec.k[rec.mask]]
        rp = u - self.q @ (self.q.T @ u)
        den = np.einsum("ij,ij->j", rp, rp)
        num = rp.T @ self.yp
        gain2 = np.where(den > 0, num * num / np.where(den > 0, den, 1.0), 0.0)
        return float(self.yp @ self.yp) - gain2

    def nuisance(self, lags: tuple[float, ...], delay: float, gain: float) -> np.ndarray:
        """Initial steady state (and drift) at given model parameters."""
        rest = self.y - gain * self.unit(lags, delay)
        return np.linalg.solve(self.r, self.q.T @ rest)


@dataclass
class IdentResult:
    """The identified model, its uncertainty and its validation.

    Attributes
    ----------
    kind : str
        ``"fopdt"``, ``"sopdt"`` or ``"ipdt"``.
    params : dict
        ``gain`` (per input unit; per input unit and second for ``ipdt``),
        ``time_constant`` (and ``time_constant_2 <= time_constant`` for
        ``sopdt``), ``delay`` (s), ``offset`` (the output's initial steady
        state) and ``drift`` (output units per second, when fitted).
    stderr, ci : dict
        Standard error and 95 % interval (``(lo, hi)``) of every parameter,
        from the covariance.
    delay_profile_ci : tuple
        95 % profile-likelihood interval of the delay.
    covariance : numpy.ndarray
        Covariance of :attr:`param_names`.
    fit_percent : float
        NRMSE fit, ``100 (1 - |y - y_hat| / |y - mean(y)|)``.
    noise_std : float
        Residual standard deviation (``sqrt(RSS / (n - p))``).
    whiteness, cross_correlation : ResidualTest
        Residual tests and their verdicts.
    aic, bic : float
        Information criteria ``n ln(RSS/n) + 2p`` and ``+ p ln n``.
    selection : dict or None
        For ``kind="auto"``: the criterion of every structure tried and the reason for the choice.
    t, u, y, y_model : numpy.ndarray
        The record (time from its first sample, NaN kept) and the model output at the same samples.
    """

    kind: str
    params: dict[str, float]
    param_names: list[str]
    stderr: dict[str, float]
    ci: dict[str, tuple[float, float]]
    delay_profile_ci: tuple[float, float] | None
    covariance: np.ndarray
    fit_percent: float
    rss: float
    noise_std: float
    n_samples: int
    n_params: int
    aic: float
    bic: float
    whiteness: ResidualTest
    cross_correlation: ResidualTest
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    y_model: np.ndarray
    t0: float = 0.0
    drift: bool = False
    selection: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    _problem: Any = field(default=None, repr=False)

    @property
    def residuals(self) -> np.ndarray:
        """``y - y_model`` (NaN where ``y`` is missing)."""
        return self.y - self.y_model

    @property
    def gain(self) -> float:
        """Identified gain."""
        return self.params["gain"]

    @property
    def time_constant(self) -> float:
        """Identified (dominant) time constant; NaN for ``ipdt``."""
        return self.params.get("time_constant", float("nan"))

    @property
    def delay(self) -> float:
        """Identified dead time, seconds (fractional)."""
        return self.params["delay"]

    def fopdt_params(self) -> tuple[dict[str, float], str]:
        """An FOPDT for papercd's plant and controllers, and how it was obtained.

        FOPDT: itself. SOPDT: Skogestad's half rule (``T = T1 + T2/2``,
        ``L = L + T2/2``). IPDT: ``K' T / (T s + 1)`` with ``T`` ten times the
        record after the first input change, which matches the integrator
        within 5 % over the record.
        """
        p = self.params
        if self.kind == "fopdt":
            return {"gain": p["gain"], "time_constant": p["time_constant"], "delay": p["delay"]}, "identified FOPDT"
        if self.kind == "sopdt":
            t2 = p["time_constant_2"]
            return ({"gain": p["gain"], "time_constant": p["time_constant"] + 0.5 * t2, "delay": p["delay"] + 0.5 * t2},
                    "FOPDT from the identified SOPDT by Skogestad's half rule (T = T1 + T2/2, L = L + T2/2)")
        span = float(np.nanmax(self.t) - self.t[0])
        tau = 10.0 * span
        return ({"gain": p["gain"] * tau, "time_constant": tau, "delay": p["delay"]},
                f"FOPDT K*T/(T s + 1) with T = {tau:g} s (10 x the record) standing for the identified integrator")

    def plant(self):
        """The model as a :class:`papercd.plant.FOPDT` (see :meth:`fopdt_params` for SOPDT and IPDT)."""
        from ..plant.fopdt import FOPDT

        return FOPDT(**self.fopdt_params()[0])

    def predict(self, t: Any, u: Any) -> np.ndarray:
        """Model output (offset and drift included) for a new held input ``u`` at times ``t`` (from 0)."""
        tt = np.asarray(t, dtype=float)
        y = self.params["offset"] + model_response(self.kind, self.params, tt, u)
        if "drift" in self.params:
            y = y + self.params["drift"] * (tt - tt[0])
        return y

    def delay_profile(self, n: int = 25) -> tuple[np.ndarray, np.ndarray, float]:
        """``(delays, rss, threshold)``: the residual sum of squares minimised over the other parameters.

        The 95 % profile interval is where ``rss <= threshold``.
        """
        if self._problem is None:
            raise ValueError("the profile needs the fitted problem (not kept in a copied result)")
        lo, hi = self.delay_profile_ci if self.delay_profile_ci else self.ci["delay"]
        w = max(hi - lo, 1e-9)
        grid = np.linspace(max(0.0, lo - 0.6 * w), hi + 0.6 * w, n)
        prob, fit = self._problem
        return grid, np.array([fit.profile_rss(g) for g in grid]), fit.threshold

    def summary(self) -> str:
        """A few lines for a terminal or a report."""
        lines = [f"{self.kind.upper()}: fit {self.fit_percent:.2f} % over {self.n_samples} samples, "
                 f"noise std {self.noise_std:.4g}"]
        for name in self.param_names:
            lo, hi = self.ci[name]
            lines.append(f"  {name:<16} {self.params[name]: .6g}   95 % [{lo:.6g}, {hi:.6g}]")
        if self.delay_profile_ci:
            lo, hi = self.delay_profile_ci
            lines.append(f"  delay (profile)  95 % [{lo:.6g}, {hi:.6g}]")
        lines.append(f"  residuals: {self.whiteness.verdict}")
        lines.append(f"  residuals: {self.cross_correlation.verdict}")
        if self.selection:
            lines.append(f"  structure: {self.selection['reason']}")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Everything but the data, as plain values."""
        plant, how = self.fopdt_params()
        out: dict[str, Any] = {
            "plant": {k: float(v) for k, v in plant.items()},
            "identification": {
                "kind": self.kind, "plant_from": how, "fit_percent": float(self.fit_percent),
                "noise_std": float(self.noise_std), "rss": float(self.rss), "n_samples": int(self.n_samples),
                "n_params": int(self.n_params), "aic": float(self.aic), "bic": float(self.bic),
                "confidence": CONFIDENCE, "drift": bool(self.drift),
                "model": {k: float(v) for k, v in self.params.items()},
                "stderr": {k: float(v) for k, v in self.stderr.items()},
                "ci95": {k: [float(a), float(b)] for k, (a, b) in self.ci.items()},
                "whiteness": self.whiteness.to_dict(),
                "cross_correlation": self.cross_correlation.to_dict(),
            },
        }
        if self.delay_profile_ci:
            out["identification"]["delay_profile_ci95"] = [float(x) for x in self.delay_profile_ci]
        if self.selection:
            out["identification"]["selection"] = {"reason": self.selection["reason"],
                                                  "bic": {k: float(v) for k, v in self.selection["bic"].items()}}
        if self.notes:
            out["identification"]["notes"] = list(self.notes)
        return out

    def to_toml(self) -> str:
        """The model as TOML: ``[plant]`` (``gain``, ``time_constant``, ``delay``, the keys of a simulate or
        tune configuration) and ``[identification]`` (structure, intervals, fit statistics, tests)."""
        from .._toml import dump_toml

        return dump_toml(self.to_dict())

    def plot(self, fig: Any = None):
        """Data and model output, residuals, and the residual correlations (a matplotlib Figure)."""
        from .plots import plot_identification

        return plot_identification(self, fig=fig)


class _Fit:
    """The fitted structure: optimum, covariance and the delay's profile."""

    def __init__(self, prob: _Problem, theta: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> None:
        from scipy.stats import f as f_dist

        self.prob, self.theta, self.bounds = prob, theta, bounds
        self.lags, self.delay = prob.split(theta)
        self.gain, e = prob.gain_and_residual(self.lags, self.delay)
        self.rss_min = float(e @ e)
        self.n = prob.y.size
        self.p = 1 + prob.n_lags + 1 + prob.nuis.shape[1]
        dof = max(self.n - self.p, 1)
        self.threshold = self.rss_min * (1.0 + float(f_dist.ppf(CONFIDENCE, 1, dof)) / dof)

    def profile_rss(self, delay: float) -> float:
        """Residual sum of squares at a fixed delay, minimised over the lags (and the linear parameters)."""
        from scipy.optimize import least_squares, minimize_scalar

        prob = self.prob
        d = float(delay)
        if prob.n_lags == 0:
            return prob.rss(np.array([d]))
        lo, hi = self.bounds[0][: prob.n_lags], self.bounds[1][: prob.n_lags]
        x0 = self.theta[: prob.n_lags]
        if prob.n_lags == 1:
            a, b = max(lo[0], x0[0] - 4.0), min(hi[0], x0[0] + 4.0)
            res = minimize_scalar(lambda x: prob.rss(np.array([x, d])), bounds=(a, b), method="bounded",
                                  options={"xatol": 1e-7})
            return float(min(res.fun, prob.rss(np.array([x0[0], d]))))
        res = least_squares(lambda x: prob.residual(np.append(x, d)), x0, bounds=(lo, hi), xtol=1e-10)
        return float(2.0 * res.cost)

    def profile_interval(self, se: float) -> tuple[float, float]:
        """The delays whose profile RSS is below the F-test threshold (95 %)."""
        from scipy.optimize import brentq

        g = lambda d: self.profile_rss(d) - self.threshold  # noqa: E731
        d0 = self.delay
        step = max(2.0 * se if np.isfinite(se) else 0.0, 0.25 * self.prob.rec.h, 1e-6)
        ends = []
        for sign in (-1.0, 1.0):
            inner, s = d0, step
            end = None
            for _ in range(30):
                cand = d0 + sign * s
                if sign < 0 and cand <= 0.0:
                    end = 0.0 if g(0.0) <= 0 else brentq(g, 0.0, inner, xtol=1e-6 * max(se, 1e-3))
                    break
                if g(cand) > 0:
                    a, b = sorted((inner, cand))
                    end = brentq(g, a, b, xtol=1e-6 * max(se, 1e-3))
                    break
                inner, s = cand, 2.0 * s
            ends.append(end if end is not None else (0.0 if sign < 0 else math.inf))
        return float(ends[0]), float(ends[1])


def _arx_initial(rec: Record, kind: str, slope: bool, l_max: float) -> tuple[float, float]:
    """``(T, L)`` from ARX(1, 1) least squares over a grid of whole-sample delays (``T`` NaN for ipdt)."""
    tg, w, y = base_grid(rec)
    h = rec.h
    n_max = int(min(l_max / h, w.size - 3))
    cands = np.unique(np.linspace(0, max(n_max, 0), min(n_max + 1, 80)).astype(int))
    best = (math.inf, h, 0.0)
    k = np.arange(1, w.size)
    for n in cands:
        rows = k[(k - n - 1 >= 0)]
        prev = y[rows - 1]
        ok = np.isfinite(y[rows]) & np.isfinite(prev)
        r = rows[ok]
        if r.size < 5:
            continue
        cols = [w[r - n - 1], np.ones(r.size)] + ([tg[r]] if slope else [])
        if kind == "ipdt":
            target = y[r] - y[r - 1]
        else:
            cols.insert(0, y[r - 1])
            target = y[r]
        x = np.stack(cols, axis=1)
        coef, res, *_ = np.linalg.lstsq(x, target, rcond=None)
        rss = float(np.sum((target - x @ coef) ** 2))
        if rss < best[0]:
            if kind == "ipdt":
                tau = float("nan")
            else:
                a = float(coef[0])
                tau = -h / math.log(a) if 0.0 < a < 1.0 else max(rec.span_after_change / 5.0, h)
            best = (rss, tau, float(n * h))
    return best[1], best[2]


def _fit_structure(rec: Record, kind: str, drift: bool, l_max: float, start: dict | None = None) -> _Fit:
    from scipy.optimize import least_squares

    prob = _Problem(rec, kind, drift)
    span = float(rec.t[-1])
    t_lo, t_hi = math.log(rec.h / 20.0), math.log(20.0 * max(span, rec.h))
    nl = prob.n_lags
    lo = np.array([t_lo] * nl + [0.0])
    hi = np.array([t_hi] * nl + [l_max])
    starts: list[np.ndarray] = []
    if kind == "sopdt":
        t1, dl = start["time_constant"], start["delay"]
        for a, b, c in ((0.7, 0.3, 0.15), (0.9, 0.1, 0.05), (0.5, 0.5, 0.3)):
            starts.append(np.array([math.log(a * t1), math.log(b * t1), max(0.0, dl - c * t1)]))
    else:
        tau0, l0 = _arx_initial(rec, kind, prob.slope, l_max)
        grid = np.unique(np.concatenate([np.linspace(0.0, l_max, 61), [l0]]))
        taus = [tau0 / 3.0, tau0, 3.0 * tau0] if kind != "ipdt" else [None]
        table = []
        for tau in taus:
            lt = () if tau is None else (math.log(min(max(tau, math.exp(t_lo)), math.exp(t_hi))),)
            rss = prob.scan(tuple(math.exp(x) for x in lt), grid)
            table.extend((float(r), (*lt, float(d))) for r, d in zip(rss, grid))
        table.sort()
        seen: list[float] = []
        for _, th in table:
            d = th[-1]
            if all(abs(d - s) > 0.1 * l_max + rec.h for s in seen):
                seen.append(d)
                starts.append(np.array(th))
            if len(starts) == 3:
                break
    best = None
    for x0 in starts:
        x0 = np.clip(x0, lo, hi)
        # another basin is worth a local fit only if the scan puts it near the best optimum so far
        if best is not None and prob.rss(x0) > 3.0 * (2.0 * best.cost):
            continue
        res = least_squares(prob.residual, x0, bounds=(lo, hi), xtol=1e-9, ftol=1e-11, gtol=1e-11,
                            x_scale=np.array([1.0] * nl + [max(rec.h, l_max / 50.0)]))
        if best is None or res.cost < best.cost:
            best = res
    theta = best.x.copy()
    if kind == "sopdt" and theta[0] < theta[1]:
        theta[[0, 1]] = theta[[1, 0]]
    return _Fit(prob, theta, (lo, hi))


def _jacobian(fit: _Fit, nuis: np.ndarray) -> tuple[np.ndarray, list[str], dict[str, float]]:
    """Jacobian of the model output at the optimum in the natural parameters, with their names and values."""
    prob = fit.prob
    names = ["gain", *LAG_NAMES[prob.kind], "delay", "offset"] + (["drift"] if prob.slope else [])
    values = [fit.gain, *fit.lags, fit.delay, *nuis]
    r0 = prob.unit(fit.lags, fit.delay)
    cols = [r0]
    for i, tau in enumerate(fit.lags):
        d = 1e-5 * tau
        up = list(fit.lags)
        dn = list(fit.lags)
        up[i] += d
        dn[i] -= d
        cols.append(fit.gain * (prob.unit(tuple(up), fit.delay) - prob.unit(tuple(dn), fit.delay)) / (2 * d))
    dl = 1e-5 * max(prob.rec.h, *(fit.lags or (prob.rec.h,)))
    if fit.delay > dl:
        cols.append(fit.gain * (prob.unit(fit.lags, fit.delay + dl) - prob.unit(fit.lags, fit.delay - dl)) / (2 * dl))
    else:
        cols.append(fit.gain * (prob.unit(fit.lags, fit.delay + dl) - r0) / dl)
    cols.extend(prob.nuis.T)
    return np.stack(cols, axis=1), names, dict(zip(names, (float(v) for v in values)))


def _finish(rec: Record, fit: _Fit, drift: bool, profile: bool) -> IdentResult:
    from scipy.stats import t as t_dist

    prob = fit.prob
    nuis = prob.nuisance(fit.lags, fit.delay, fit.gain)
    jac, names, values = _jacobian(fit, nuis)
    n, p = jac.shape
    dof = max(n - p, 1)
    s2 = fit.rss_min / dof
    u_, sv, vt = np.linalg.svd(jac, full_matrices=False)
    inv = np.where(sv > 1e-12 * sv[0], 1.0 / np.where(sv > 0, sv, 1.0) ** 2, 0.0)
    cov = s2 * (vt.T * inv) @ vt
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    q = float(t_dist.ppf(0.5 + CONFIDENCE / 2, dof))
    stderr = dict(zip(names, (float(x) for x in se)))
    ci = {k: (values[k] - q * stderr[k], values[k] + q * stderr[k]) for k in names}
    prof_ci = fit.profile_interval(stderr["delay"]) if profile else None
    # model output at every sample (NaN rows included), for plots and residuals
    if rec.on_grid:
        full = grid_response(prob.kind, fit.lags, fit.delay, rec.h, rec.w_grid)[rec.k]
    else:
        full = event_response(prob.kind, fit.lags, fit.delay, rec.t, rec.t_change, rec.du)
    y_model = fit.gain * full + values["offset"] + (values["drift"] * rec.t if prob.slope else 0.0)
    e = rec.y - y_model
    ym = rec.y[rec.mask]
    fitp = 100.0 * (1.0 - math.sqrt(fit.rss_min) / float(np.linalg.norm(ym - ym.mean())))
    # residual tests on the base grid
    tg, wg, _ = base_grid(rec)
    if rec.on_grid:
        eg = np.full(wg.size, np.nan)
        eg[rec.k[rec.mask]] = e[rec.mask]
    else:
        eg = np.full(wg.size, np.nan)
        kk = np.rint(rec.t[rec.mask] / rec.h).astype(int)
        keep = kk < wg.size
        eg[kk[keep]] = e[rec.mask][keep]
    white = whiteness_test(eg)
    cross = cross_correlation_test(eg, wg)
    loglik = n * math.log(max(fit.rss_min, 1e-300) / n)
    params = dict(values)
    notes: list[str] = []
    if prob.kind == "sopdt" and params["time_constant_2"] < 0.05 * params["time_constant"]:
        notes.append("the second lag is under 5 % of the first: an FOPDT describes this process as well")
    return IdentResult(kind=prob.kind, params=params, param_names=names, stderr=stderr, ci=ci,
                       delay_profile_ci=prof_ci, covariance=cov, fit_percent=fitp, rss=fit.rss_min,
                       noise_std=math.sqrt(s2), n_samples=n, n_params=p, aic=loglik + 2 * p,
                       bic=loglik + p * math.log(n), whiteness=white, cross_correlation=cross,
                       t=rec.t, u=rec.u, y=rec.y, y_model=y_model, t0=rec.t0, drift=bool(drift),
                       notes=notes, _problem=(prob, fit))


_RESPONSE_RULE = {"fopdt": "L + 3T", "sopdt": "L + 3(T1 + T2)", "ipdt": "L + 10 samples"}


def _response_time(kind: str, params: dict[str, float], h: float) -> float:
    if kind == "fopdt":
        return params["delay"] + 3.0 * params["time_constant"]
    if kind == "sopdt":
        return params["delay"] + 3.0 * (params["time_constant"] + params["time_constant_2"])
    return params["delay"] + 10.0 * h


def identify(t: Any, u: Any, y: Any, kind: str = "fopdt", *, drift: bool = False, max_delay: float | None = None,
             profile: bool = True, max_nan_fraction: float = 0.5) -> IdentResult:
    """Identify a single-loop process from a bump test (or any exciting input).

    Parameters
    ----------
    t : array_like
        Sample times in seconds, strictly increasing (any spacing; dropouts allowed).
    u : array_like
        Actuator (process input) at the sample times, held until the next
        sample; NaN samples hold the previous value.
    y : array_like
        Measurement at the sample times; NaN samples are ignored.
    kind : {"fopdt", "sopdt", "ipdt", "auto"}
        Structure: first order plus dead time (default), two lags plus dead
        time, integrator plus dead time, or the best of the three by the
        Bayesian information criterion.
    drift : bool
        Fit a linear drift of the output as well (an integrating model always has one).
    max_delay : float, optional
        Upper bound of the dead time (default: 80 % of the record after the first input change).
    profile : bool
        Compute the profile-likelihood interval of the delay.
    max_nan_fraction : float
        Largest fraction of missing ``u`` or ``y`` samples accepted, in ``[0, 1)``.

    Returns
    -------
    IdentResult

    Raises
    ------
    IdentificationError
        A one-line reason: no excitation, too many NaN, non-monotonic time,
        or a record shorter than the dead time plus the response.

    Examples
    --------
    >>> import numpy as np, papercd as pc
    >>> t = 0.5 * np.arange(400); u = (t >= 20).astype(float)
    >>> y = pc.ident.model_response("fopdt", {"gain": 1.14, "time_constant": 2.43, "delay": 8.3}, t, u)
    >>> res = pc.ident.identify(t, u, y + 0.01 * np.random.default_rng(0).standard_normal(t.size))
    >>> round(res.delay, 1), round(res.gain, 2)
    (8.3, 1.14)
    """
    if kind not in (*KINDS, "auto"):
        raise ValueError(f"kind must be one of {', '.join(KINDS)} or 'auto', got {kind!r}")
    rec = prepare_record(t, u, y, max_nan_fraction=max_nan_fraction)
    span = rec.span_after_change
    if max_delay is None:
        l_max = 0.8 * span
    else:
        l_max = float(max_delay)
        if not (math.isfinite(l_max) and l_max > 0):
            raise ValueError(f"max_delay must be a finite delay > 0 s, got {max_delay!r}")
    kinds = list(KINDS) if kind == "auto" else [kind]
    fits: dict[str, IdentResult] = {}
    failures: dict[str, str] = {}
    fopdt_fit = None
    for k in kinds:
        start = None
        if k == "sopdt":
            if fopdt_fit is None:
                fopdt_fit = _finish(rec, _fit_structure(rec, "fopdt", drift, l_max), drift, False)
            start = fopdt_fit.params
        fit = _fit_structure(rec, k, drift, l_max, start)
        res = _finish(rec, fit, drift, profile and kind != "auto")
        if k == "fopdt":
            fopdt_fit = res
        need = _response_time(k, res.params, rec.h)
        if need > span:
            failures[k] = (f"record too short for the {k.upper()}: it ends {span:.4g} s after the first input "
                           f"change, but the fitted dead time plus response ({_RESPONSE_RULE[k]}) "
                           f"is {need:.4g} s; record longer (or bound the delay with max_delay)")
            continue
        fits[k] = res
    if not fits:
        raise IdentificationError(next(iter(failures.values())))
    if kind != "auto":
        return fits[kind]
    bic = {k: r.bic for k, r in fits.items()}
    best = min(bic, key=bic.get)
    others = ", ".join(f"{k.upper()} {v:.1f}" for k, v in sorted(bic.items(), key=lambda kv: kv[1]) if k != best)
    margin = min((v - bic[best] for k, v in bic.items() if k != best), default=math.inf)
    strength = "strong" if margin > 10 else ("positive" if margin > 2 else "weak")
    reason = (f"{best.upper()} has the lowest BIC ({bic[best]:.1f}; {others or 'no other structure fitted'}); "
              f"a margin of {margin:.1f} is {strength} evidence (BIC = n ln(RSS/n) + p ln n)")
    for k, msg in failures.items():
        reason += f"; {k.upper()} rejected: {msg}"
    chosen = fits[best]
    if profile:  # recompute the chosen structure's profile interval, skipped while comparing
        prob, fit = chosen._problem
        chosen.delay_profile_ci = fit.profile_interval(chosen.stderr["delay"])
    chosen.selection = {"bic": bic, "reason": reason, "candidates": {k: r.params for k, r in fits.items()}}
    return chosen


def two_point(t: Any, u: Any, y: Any) -> dict[str, float]:
    """Smith's two-point method for one step: ``T = 1.5 (t63 - t28)``, ``L = t63 - T``.

    The classic graphical rule on the measured response (the peer method of
    the benchmark): the step is the largest input change; the baseline is
    the mean output before it, the final value the mean over the last 10 %
    of the record; ``t28`` and ``t63`` are the first crossings of 28.3 % and
    63.2 % of the change (linear interpolation between samples).

    Parameters
    ----------
    t, u, y : array_like
        Time, input and output of a single-step record (NaN samples of ``y`` are dropped).

    Returns
    -------
    dict
        ``gain``, ``time_constant``, ``delay``.
    """
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y) & np.isfinite(u)
    t, u, y = t[ok], u[ok], y[ok]
    du = np.diff(u)
    i = int(np.argmax(np.abs(du))) + 1
    if du[i - 1] == 0:
        raise IdentificationError("no excitation: the input u never changes")
    t_step = t[i]
    y0 = float(np.mean(y[:i]))
    tail = max(1, y.size // 10)
    y1 = float(np.mean(y[-tail:]))
    dy = y1 - y0
    k = dy / float(u[-1] - u[i - 1])
    z = (y[i:] - y0) / dy if dy != 0 else np.zeros(y.size - i)
    tt = t[i:] - t_step

    def crossing(level: float) -> float:
        j = int(np.argmax(z >= level))
        if z[j] < level:
            return float(tt[-1])
        if j == 0:
            return float(tt[0])
        return float(tt[j - 1] + (level - z[j - 1]) * (tt[j] - tt[j - 1]) / (z[j] - z[j - 1]))

    t28, t63 = crossing(0.283), crossing(0.632)
    tau = max(1.5 * (t63 - t28), 1e-9)
    return {"gain": float(k), "time_constant": float(tau), "delay": float(max(t63 - tau, 0.0))}
