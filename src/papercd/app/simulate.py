"""``papercd simulate``: the files of one closed-loop run of a configuration."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["write_simulation_outputs", "PLOTTED_LOOPS"]

#: Loops drawn in response.png: a larger batch is shown by this many evenly spaced loops (a figure of
#: 100,000 lines takes minutes and shows nothing more); every loop is in timeseries.parquet.
PLOTTED_LOOPS = 50


def write_simulation_outputs(result: Any, config: Any, directory: Path, metrics_kwargs: dict[str, Any]) -> Any:
    """Write the files of ``papercd simulate`` into ``directory`` and return the metrics table.

    Parameters
    ----------
    result : SimResult
        The run.
    config : dict or SimulationConfig
        Its configuration (written back normalised).
    directory : pathlib.Path
        An existing directory.
    metrics_kwargs : dict
        Keyword arguments of :meth:`papercd.SimResult.metrics`
        (:func:`papercd.app.config.metrics_kwargs`).

    Returns
    -------
    pandas.DataFrame
        The metrics table.

    Notes
    -----
    Files: ``timeseries.parquet``, ``metrics.csv``, ``metrics.parquet``,
    ``response.png`` and ``config.toml`` (the normalised configuration).
    """
    import matplotlib

    from .._plotting import pyplot
    from .config import dump_toml, normalised_config

    matplotlib.use("Agg")  # files only; never open a window from the command line
    plt = pyplot()
    directory = Path(directory)
    result.to_parquet(directory / "timeseries.parquet")
    metrics = result.metrics(**metrics_kwargs)
    metrics.to_csv(directory / "metrics.csv", index=False)
    metrics.to_parquet(directory / "metrics.parquet", index=False)
    fig = _plot_sample(result)
    try:
        fig.savefig(directory / "response.png", dpi=120)
    finally:
        plt.close(fig)
    (directory / "config.toml").write_text(dump_toml(normalised_config(config)), encoding="utf-8")
    return metrics


def _plot_sample(result: Any):
    """``result.plot()``, drawing at most :data:`PLOTTED_LOOPS` evenly spaced loops of a batch."""
    import dataclasses

    import numpy as np

    b = result.batch_size
    if b <= PLOTTED_LOOPS:
        return result.plot()
    idx = np.unique(np.linspace(0, b - 1, PLOTTED_LOOPS).round().astype(int))
    cols = {name: getattr(result, name)[:, idx] for name in ("r", "y", "u", "disturbance", "speed")}
    sample = dataclasses.replace(result, nan_count=np.asarray(result.nan_count)[idx],
                                 recovery_count=np.asarray(result.recovery_count)[idx], squeeze=False,
                                 final_state={}, **cols)
    fig = sample.plot()
    fig.axes[0].set_title(f"{idx.size} of {b:,} loops (evenly spaced; every loop is in timeseries.parquet)",
                          fontsize=9)
    return fig
