"""``papercd identify DATA --out DIR``: a bump-test record (CSV or Parquet) to a model file, figures and a report.

:func:`run_identify` reads the record (columns ``time``, ``u``, ``y`` by
default; other names by option or in a small TOML file), calls
:func:`papercd.ident.identify` and writes into ``DIR``:

* ``model.toml`` -- a complete ``papercd simulate`` / ``papercd tune``
  configuration: ``[plant]`` holds the identified ``gain``, ``time_constant``
  and ``delay`` (the keys of every simulate configuration), ``[controller]`` a
  SIMC PI on it as a starting point, ``[simulation]`` a setpoint-step test
  sized to the dynamics, ``[tuning.uncertainty]`` the identified relative
  95 % half-widths (at least 10 %), and ``[identification]`` the structure,
  intervals, fit statistics and residual tests (ignored by the runners);
* ``fit.png`` (data, model, residuals, residual correlations),
  ``delay_profile.png`` (the profile of the residual sum of squares over the
  delay), ``fit.csv`` (time, u, y, model, residual) and ``report.md``.

The columns TOML (``--columns FILE``) may hold::

    [columns]              # names of the record's columns
    time = "t_s"
    u = "valve_pct"
    y = "basis_weight"

    [identify]             # papercd.ident.identify's options
    kind = "auto"          # fopdt (default), sopdt, ipdt, auto
    drift = true
    max_delay = 40.0
    max_nan_fraction = 0.5
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DataError", "read_record", "load_columns", "model_config", "run_identify"]

_COLUMN_KEYS = ("time", "u", "y")
_OPTION_KEYS = ("kind", "drift", "max_delay", "max_nan_fraction")


class DataError(ValueError):
    """A record or columns file that cannot be used; ``str()`` is one line naming the file and the problem."""

    def __init__(self, path: str | Path, message: str) -> None:
        super().__init__(f"data error: {path}: {message}".replace("\n", " "))


def load_columns(path: str | Path) -> tuple[dict[str, str], dict[str, Any]]:
    """Read a columns TOML: ``([columns] names, [identify] options)``; unknown keys are errors.

    Parameters
    ----------
    path : str or Path
        The TOML file.

    Returns
    -------
    tuple of dict
        Column names by role (``time``, ``u``, ``y``) and identification options.
    """
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(p, "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise DataError(p, f"not valid TOML ({exc})") from None
    for table in doc:
        if table not in ("columns", "identify"):
            raise DataError(p, f"unknown table [{table}] (allowed: [columns], [identify])")
    cols = doc.get("columns", {})
    opts = doc.get("identify", {})
    for name, allowed, where in ((cols, _COLUMN_KEYS, "columns"), (opts, _OPTION_KEYS, "identify")):
        for key in name:
            if key not in allowed:
                raise DataError(p, f"{where}.{key}: unknown key (allowed: {', '.join(allowed)})")
    for key, v in cols.items():
        if not isinstance(v, str) or not v:
            raise DataError(p, f"columns.{key}: must be a column name (a non-empty string), got {v!r}")
    return dict(cols), dict(opts)


def read_record(path: str | Path, columns: dict[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read ``time``, ``u`` and ``y`` from a CSV or Parquet file (by its suffix).

    Parameters
    ----------
    path : str or Path
        ``.csv`` (comma separated, a header row) or ``.parquet``/``.pq``.
    columns : dict
        Column name for each of ``time``, ``u``, ``y``.

    Returns
    -------
    tuple of numpy.ndarray
        ``(t, u, y)`` as floats (empty cells are NaN).
    """
    import pandas as pd

    p = Path(path)
    if not p.is_file():
        raise DataError(p, "file not found" if not p.exists() else "not a file")
    suffix = p.suffix.lower()
    try:
        if suffix in (".parquet", ".pq"):
            frame = pd.read_parquet(p)
        elif suffix in (".csv", ".txt"):
            frame = pd.read_csv(p)
        else:
            raise DataError(p, f"unknown format {suffix!r} (use .csv or .parquet)")
    except DataError:
        raise
    except Exception as exc:  # noqa: BLE001 - any reader failure is one line naming the file
        raise DataError(p, f"cannot be read ({type(exc).__name__}: {exc})") from None
    out = []
    for role in _COLUMN_KEYS:
        name = columns[role]
        if name not in frame.columns:
            have = ", ".join(map(str, frame.columns[:12]))
            raise DataError(p, f"no column {name!r} for {role} (columns: {have}); name it with --{_OPT[role]} or a "
                               "columns TOML")
        col = pd.to_numeric(frame[name], errors="coerce")
        bad = col.isna() & frame[name].notna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise DataError(p, f"column {name!r} ({role}) has a non-numeric value {frame[name].iloc[i]!r} at row {i}")
        out.append(col.to_numpy(dtype=float))
    return out[0], out[1], out[2]


_OPT = {"time": "time", "u": "input", "y": "output"}


def _nice_step(x: float) -> float:
    """The largest of 1, 2, 5 times a power of ten not above ``x``."""
    e = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0 ** e <= x:
            return m * 10.0 ** e
    return 10.0 ** e


def model_config(result: Any, source: str = "") -> dict[str, Any]:
    """The ``model.toml`` document of an identification: a runnable simulate/tune configuration.

    Parameters
    ----------
    result : papercd.ident.IdentResult
        The identification.
    source : str
        Where the record came from (for the description).

    Returns
    -------
    dict
        TOML tables: ``description``, ``simulation``, ``plant``, ``controller``,
        ``setpoint``, ``tuning``, ``identification``.
    """
    from ..plant.fopdt import FOPDT
    from ..tuning.rules import simc_params

    doc = result.to_dict()
    plant = doc["plant"]
    k, tau, delay = plant["gain"], plant["time_constant"], plant["delay"]
    scale = tau + delay
    dt = _nice_step(scale / 100.0)
    t_end = round(dt * math.ceil(12.0 * scale / dt), 9)
    simc = simc_params(FOPDT(k, tau, delay if delay > 0 else 0.1 * tau),
                       tau_c=None if delay > 0 else 0.1 * tau)
    unc = {}
    for name in ("gain", "time_constant", "delay"):
        lo, hi = result.ci.get(name, (math.nan, math.nan))
        value = result.params.get(name, plant[name])
        rel = 0.5 * (hi - lo) / abs(value) if value and math.isfinite(hi - lo) else 1.0
        if result.kind != "fopdt" and name != "delay":
            rel = max(rel, 0.3)  # an approximated structure is less certain than its own interval says
        unc[name] = float(min(max(rel, 0.1), 0.9))
    what = result.kind.upper()
    return {
        "description": (f"{what} identified from {source or 'a bump test'} (fit {result.fit_percent:.1f} %): "
                        f"K = {k:.4g}, T = {tau:.4g} s, L = {delay:.4g} s; SIMC PI, unit setpoint step"),
        "simulation": {"t_end": float(t_end), "dt": float(dt)},
        "plant": plant,
        "controller": {"kind": "pi", "ts": float(dt), "kp": float(simc["kp"]), "ki": float(simc["ki"])},
        "setpoint": {"type": "step", "time": 0.0, "size": 1.0},
        "tuning": {"uncertainty": unc},
        "identification": {"source": source, **doc["identification"]},
    }


def _report(result: Any, doc: dict[str, Any], source: str, files: list[str]) -> str:
    ident = doc["identification"]
    rows = ["| parameter | estimate | 95 % interval (covariance) | std. error |", "|---|---|---|---|"]
    for name in result.param_names:
        lo, hi = result.ci[name]
        rows.append(f"| {name} | {result.params[name]:.6g} | [{lo:.6g}, {hi:.6g}] | {result.stderr[name]:.3g} |")
    lines = [f"# Identification of {source}", "",
             f"{result.n_samples} samples with a measurement; structure **{result.kind.upper()}**"
             + (f" ({result.selection['reason']})" if result.selection else "") + ".", "",
             *rows, ""]
    if result.delay_profile_ci:
        lo, hi = result.delay_profile_ci
        lines += [f"Delay, 95 % profile-likelihood interval: [{lo:.6g}, {hi:.6g}] s.", ""]
    lines += [f"- fit: {result.fit_percent:.2f} % (NRMSE, 100 (1 - |y - y_model| / |y - mean y|))",
              f"- residual noise std: {result.noise_std:.4g}; AIC {result.aic:.1f}, BIC {result.bic:.1f}",
              f"- residuals: {result.whiteness.verdict}",
              f"- residuals: {result.cross_correlation.verdict}",
              f"- `[plant]` of model.toml: {ident['plant_from']}", ""]
    for note in result.notes:
        lines.append(f"- note: {note}")
    lines += ["## Next steps", "",
              "`model.toml` is a complete configuration (a SIMC PI on the identified plant):", "",
              "    papercd simulate model.toml --out sim",
              "    papercd tune model.toml --out tuned      # robust over the identified uncertainty",
              "", "## Files", ""] + [f"- `{f}`" for f in files] + ["", "![fit](fit.png)", "",
                                                                  "![delay profile](delay_profile.png)", ""]
    return "\n".join(lines)


def run_identify(data: str | Path, out: str | Path, *, columns_file: str | Path | None = None,
                 time: str | None = None, u: str | None = None, y: str | None = None, kind: str | None = None,
                 drift: bool | None = None, max_delay: float | None = None) -> str:
    """Identify a record and write ``model.toml``, figures and ``report.md`` into ``out``.

    Parameters
    ----------
    data : str or Path
        The record (CSV or Parquet).
    out : str or Path
        Output directory (must exist; the CLI passes a fresh temporary one).
    columns_file : str or Path, optional
        Columns TOML (see the module docstring); command-line names override it.
    time, u, y : str, optional
        Column names (default ``time``, ``u``, ``y``).
    kind : str, optional
        ``fopdt`` (default), ``sopdt``, ``ipdt`` or ``auto``.
    drift : bool, optional
        Fit a linear drift.
    max_delay : float, optional
        Upper bound of the delay, seconds.

    Returns
    -------
    str
        The result's summary (printed by the CLI).
    """
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd

    from .._plotting import pyplot
    from ..ident import identify
    from ..ident.plots import plot_delay_profile
    from .config import dump_toml

    plt = pyplot()

    cols = {"time": "time", "u": "u", "y": "y"}
    opts: dict[str, Any] = {}
    if columns_file is not None:
        c, opts = load_columns(columns_file)
        cols.update(c)
    for role, v in (("time", time), ("u", u), ("y", y)):
        if v is not None:
            cols[role] = v
    for key, v in (("kind", kind), ("drift", drift), ("max_delay", max_delay)):
        if v is not None:
            opts[key] = v
    t, uu, yy = read_record(data, cols)
    result = identify(t, uu, yy, **opts)
    out = Path(out)
    source = Path(data).name
    doc = model_config(result, source)
    (out / "model.toml").write_text(dump_toml(doc), encoding="utf-8")
    pd.DataFrame({"time": result.t + result.t0, "u": result.u, "y": result.y, "model": result.y_model,
                  "residual": result.residuals}).to_csv(out / "fit.csv", index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, make in (("fit.png", result.plot), ("delay_profile.png", lambda: plot_delay_profile(result))):
            fig = make()
            try:
                fig.savefig(out / name, dpi=110)
            finally:
                plt.close(fig)
    files = ["model.toml", "fit.png", "delay_profile.png", "fit.csv", "report.md"]
    (out / "report.md").write_text(_report(result, doc, source, files), encoding="utf-8")
    return result.summary()
