"""``papercd identify-cd BUMPS --out DIR``: CD bump tests to the controller's model file, figures and a report.

``BUMPS`` is a small TOML file that names the test's data (paths relative to it)::

    [scanner]
    scan_time = 20.0           # s
    bidirectional = false

    [machine]                  # the nominal geometry, as in a `papercd cd` configuration
    n_zones = 64               # (optional: without it the zones are spread uniformly over
    zone_width_mm = 70.0       #  the bins and no shrinkage in mm is reported)
    n_bins = 400
    sheet_width_mm = 4300.8
    edge_shrinkage_ratio = 1.0
    low_offset_mm = 0.0
    high_offset_mm = 0.0

    [[test]]                   # one or two bump tests
    scans = "scans.csv"        # scans x bins, one row per scan (CSV without header, or Parquet)
    actuators = "actuators.csv"  # scans x zones: the command in force during each scan

:func:`run_identify_cd` calls :func:`papercd.ident.identify_cd` and writes
``cd_model.toml`` (its ``[model]`` table is what a CD configuration takes as
the controller's model: ``[control] model = "cd_model.toml"``; the intervals
and the mapping's details in ``[identification]``), ``bumps.png``,
``mapping.png`` and ``report.md``. :func:`write_bump_test` writes a bump test
simulated by papercd in this layout.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .identify import DataError

__all__ = ["load_bumps", "run_identify_cd", "write_bump_test"]

_MACHINE_KEYS = ("n_zones", "zone_width_mm", "n_bins", "sheet_width_mm", "edge_shrinkage_ratio", "low_offset_mm",
                 "high_offset_mm")


def _matrix(path: Path) -> np.ndarray:
    import pandas as pd

    if not path.is_file():
        raise DataError(path, "file not found" if not path.exists() else "not a file")
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            a = pd.read_parquet(path).to_numpy(dtype=float)
        else:
            a = np.loadtxt(path, delimiter=",", ndmin=2)
    except Exception as exc:  # noqa: BLE001 - one line naming the file
        raise DataError(path, f"cannot be read as a numeric table ({type(exc).__name__}: {exc})") from None
    return a


def load_bumps(path: str | Path) -> dict[str, Any]:
    """Read a BUMPS file: scanner, nominal geometry and the data of each test.

    Parameters
    ----------
    path : str or Path
        The TOML file.

    Returns
    -------
    dict
        ``scans`` and ``u`` (lists of arrays), ``scan_time``, ``bidirectional``,
        ``machine`` (dict, possibly empty).
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(p, "file not found" if not p.exists() else "not a file")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise DataError(p, f"not valid TOML ({exc})") from None
    for k in doc:
        if k not in ("scanner", "machine", "test"):
            raise DataError(p, f"unknown table [{k}] (allowed: [scanner], [machine], [[test]])")
    sc = doc.get("scanner", {})
    for k in sc:
        if k not in ("scan_time", "bidirectional"):
            raise DataError(p, f"scanner.{k}: unknown key (allowed: scan_time, bidirectional)")
    mc = doc.get("machine", {})
    for k in mc:
        if k not in _MACHINE_KEYS:
            raise DataError(p, f"machine.{k}: unknown key (allowed: {', '.join(_MACHINE_KEYS)})")
    tests = doc.get("test", [])
    if not isinstance(tests, list) or not 1 <= len(tests) <= 2:
        raise DataError(p, "needs one or two [[test]] tables (scans, actuators)")
    scans, us = [], []
    for i, t in enumerate(tests):
        for k in t:
            if k not in ("scans", "actuators"):
                raise DataError(p, f"test[{i}].{k}: unknown key (allowed: scans, actuators)")
        if "scans" not in t or "actuators" not in t:
            raise DataError(p, f"test[{i}]: needs both scans and actuators (file names)")
        scans.append(_matrix(p.parent / t["scans"]))
        us.append(_matrix(p.parent / t["actuators"]))
    return {"scans": scans, "u": us, "scan_time": float(sc.get("scan_time", 20.0)),
            "bidirectional": bool(sc.get("bidirectional", False)), "machine": dict(mc)}


def _nominal(machine: dict[str, Any], n_zones: int, n_bins: int):
    from ..plant.cd import ZoneMap

    if not machine:
        return None, None, None
    nz = int(machine.get("n_zones", n_zones))
    nb = int(machine.get("n_bins", n_bins))
    if nz != n_zones or nb != n_bins:
        raise DataError("machine", f"n_zones = {nz}, n_bins = {nb} but the data have {n_zones} zones and {n_bins} bins")
    zw = float(machine.get("zone_width_mm", 70.0))
    lo, hi = float(machine.get("low_offset_mm", 0.0)), float(machine.get("high_offset_mm", 0.0))
    sw = float(machine.get("sheet_width_mm", 0.96 * (nz * zw - lo - hi)))
    zmap = ZoneMap.from_geometry(nz, zw, nb, sw, low_offset_mm=lo, high_offset_mm=hi,
                                 edge_shrinkage_ratio=float(machine.get("edge_shrinkage_ratio", 1.0)))
    return zmap, zw, zmap.bin_width_mm


def _report(result: Any, source: str) -> str:
    p, ci = result.params, result.ci
    rows = ["| parameter | estimate | 95 % interval |", "|---|---|---|"]
    for k, label in (("gain", "gain K (peak)"), ("time_constant", "time constant T (s)"), ("delay", "delay L (s)"),
                     ("width", "width (actuator spacings)"), ("width_bins", "width (bins)"),
                     ("attenuation", "attenuation a"), ("divergence", "divergence d"),
                     ("gorinevsky_gain", "Gorinevsky gain g = K / peak")):
        rows.append(f"| {label} | {p[k]:.5g} | [{ci[k][0]:.5g}, {ci[k][1]:.5g}] |")
    mp = result.mapping
    lines = [f"# CD identification of {source}", "", result.summary().splitlines()[0], "", *rows, "",
             "## Mapping", "",
             f"Zone centre over the beam coordinate xi = 2 (i + 1/2)/N - 1: "
             f"{mp['a0']:.5g} (+/- {mp['a0_se']:.2g}) + {mp['a1']:.5g} (+/- {mp['a1_se']:.2g}) xi "
             f"+ {mp['a3']:.4g} (+/- {mp['a3_se']:.2g}) xi^3 bins ({mp['model']}); "
             f"lack of fit {mp['lack_of_fit_bins']:.3g} bins rms.", ""]
    if "mean_shrinkage" in mp:
        lines += [f"Mean shrinkage {100 * mp['mean_shrinkage']:.2f} %, centre {100 * mp['centre_shrinkage']:.2f} %, "
                  f"edge {100 * mp['edge_shrinkage']:.2f} % (ratio {mp['edge_shrinkage_ratio']:.3g}); "
                  f"shift of the sheet centre {mp['shift_mm']:.3g} mm.", ""]
    lines += ["| zone | centre (bins) | 95 % interval | alignment vs nominal (bins) |", "|---|---|---|---|"]
    al = result.alignment
    for i, z in enumerate(result.zones):
        a = "" if al is None else f"{al[i]:+.3f}"
        lines.append(f"| {int(z)} | {result.centres[i]:.3f} | [{result.centres_ci[i, 0]:.3f}, "
                     f"{result.centres_ci[i, 1]:.3f}] | {a} |")
    lines += ["", "Use it as the controller's model of a CD configuration:", "", "    [control]",
              '    model = "cd_model.toml"', "", "![bumps](bumps.png)", "", "![mapping](mapping.png)", ""]
    return "\n".join(lines)


def run_identify_cd(bumps: str | Path, out: str | Path) -> str:
    """Identify a CD bump test and write ``cd_model.toml``, ``bumps.png``, ``mapping.png`` and ``report.md``.

    Parameters
    ----------
    bumps : str or Path
        The BUMPS TOML file (see the module docstring).
    out : str or Path
        Output directory (must exist; the CLI passes a fresh temporary one).

    Returns
    -------
    str
        The result's summary.
    """
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    from .._plotting import pyplot
    from ..ident import identify_cd
    from .config import dump_toml

    plt = pyplot()

    spec = load_bumps(bumps)
    n_bins, n_zones = spec["scans"][0].shape[1], spec["u"][0].shape[1]
    zmap, zw, bw = _nominal(spec["machine"], n_zones, n_bins)
    result = identify_cd(spec["scans"], spec["u"], scan_time=spec["scan_time"], bidirectional=spec["bidirectional"],
                         nominal_map=zmap, zone_width_mm=zw, bin_width_mm=bw)
    out = Path(out)
    doc = result.to_dict()
    doc["identification"]["source"] = Path(bumps).name
    (out / "cd_model.toml").write_text(
        "# The controller's model for `papercd cd`: [control] model = \"cd_model.toml\"\n" + dump_toml(doc),
        encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, make in (("bumps.png", result.plot_bumps), ("mapping.png", result.plot_mapping)):
            fig = make()
            try:
                fig.savefig(out / name, dpi=110)
            finally:
                plt.close(fig)
    (out / "report.md").write_text(_report(result, Path(bumps).name), encoding="utf-8")
    return result.summary()


def write_bump_test(directory: str | Path, result: Any, process: Any, scan_time: float,
                    bidirectional: bool = False) -> Path:
    """Write a simulated bump test (a :class:`papercd.sim.CDResult`) as a BUMPS directory.

    Parameters
    ----------
    directory : str or Path
        Where to write ``bumps.toml``, ``scans.csv`` and ``actuators.csv`` (created).
    result : CDResult
        The simulated test (its raw scans and commands).
    process : CDProcess
        The process (its nominal geometry goes into ``[machine]``).
    scan_time : float
        Scan time.
    bidirectional : bool
        Scan direction of the gauge.

    Returns
    -------
    pathlib.Path
        The ``bumps.toml`` file.
    """
    from .config import dump_toml

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    np.savetxt(d / "scans.csv", result.scan, delimiter=",", fmt="%.6f")
    np.savetxt(d / "actuators.csv", result.u, delimiter=",", fmt="%.6f")
    machine = {"n_zones": process.n_zones, "zone_width_mm": process.zone_width_mm, "n_bins": process.n_bins,
               "sheet_width_mm": float(process.sheet_width_mm), "edge_shrinkage_ratio": process.edge_shrinkage_ratio,
               "low_offset_mm": process.low_offset_mm, "high_offset_mm": process.high_offset_mm}
    doc = {"scanner": {"scan_time": float(scan_time), "bidirectional": bool(bidirectional)}, "machine": machine,
           "test": [{"scans": "scans.csv", "actuators": "actuators.csv"}]}
    (d / "bumps.toml").write_text(dump_toml(doc), encoding="utf-8")
    return d / "bumps.toml"
