"""The ``papercd`` command line.

Commands::

    papercd simulate CONFIG.toml --out DIR [--overwrite]
    papercd reproduce [--out DIR] [--quick]
    papercd analyze  CONFIG.toml --out DIR
    papercd tune     CONFIG.toml --out DIR
    papercd cd       CONFIG.toml --out DIR
    papercd sweep    CONFIG.toml --out DIR [--scheduler tcp://HOST:PORT] [--dask local] [--workers N]
    papercd export   CONFIG.toml --target st|c --out DIR [--precision double|float] [--params constants|inputs]
    papercd twin     CONFIG.toml [--duration S]
    papercd run      CONFIG.toml [--max-intervals N]
    papercd browse   opc.tcp://HOST:PORT/path [--user U --password-env VAR --security POLICY]
    papercd --version

Every command writes into a temporary directory beside ``DIR`` and renames it
into place only when everything succeeded, so ``DIR`` is either complete or
absent. A non-empty ``DIR`` is kept unless ``--overwrite`` is given. Errors are
one line on stderr (no traceback): exit code 2 for bad input (configuration,
options, an unavailable command), 1 for a failure while running or writing.

``simulate`` is implemented here. The other commands call functions of other
modules, imported inside the command so that a missing module only disables
that command; each receives the configuration path and a fresh, empty output
directory (see :func:`_run_external`).
"""

from __future__ import annotations

import os
import re
import shutil
import secrets
from contextlib import contextmanager
from enum import Enum
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import typer

__all__ = ["app", "main", "simulate", "output_directory"]

app = typer.Typer(
    name="papercd",
    help="Cross-direction basis weight control for paper machines: simulate, analyse, tune, reproduce.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

EXIT_FAILURE = 1  # a run or a write failed
EXIT_BAD_INPUT = 2  # bad configuration or options, or a command this build does not have
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT, as a shell reports it)


class CommandError(Exception):
    """An error to report as one line with an exit code (no traceback)."""

    def __init__(self, message: str, code: int = EXIT_FAILURE) -> None:
        super().__init__(message)
        self.code = code


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _fail(message: str, code: int) -> None:
    typer.echo(_one_line(message), err=True)
    raise typer.Exit(code)


def _describe(exc: BaseException) -> str:
    """``error: <message>`` for an unexpected exception, one line, the type named when useful."""
    msg = _one_line(str(exc))
    if isinstance(exc, (ValueError, TypeError)) and msg:
        return f"error: {msg}"
    return f"error: {type(exc).__name__}: {msg}" if msg else f"error: {type(exc).__name__}"


# --------------------------------------------------------------- output directory
def _check_target(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise CommandError(f"error: --out {out}: exists and is not a directory", EXIT_BAD_INPUT)
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise CommandError(f"error: --out {out}: directory is not empty (use --overwrite to replace it)",
                           EXIT_BAD_INPUT)


@contextmanager
def output_directory(out: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a fresh temporary directory that becomes ``out`` when the block succeeds.

    The temporary directory is created beside ``out`` (same file system, so the
    final ``rename`` moves the whole directory at once: ``out`` is never
    half-written). With ``overwrite`` the old ``out`` is first renamed aside and
    deleted only after the new one is in place. On any exception the temporary
    directory is removed, together with any parent directories this call
    created, and ``out`` is left as it was.

    Parameters
    ----------
    out : pathlib.Path
        Final output directory.
    overwrite : bool
        Replace a non-empty ``out``; without it a non-empty ``out`` is an error.

    Raises
    ------
    CommandError
        ``out`` is a file, or is a non-empty directory and ``overwrite`` is
        false, or no directory can be created where it would be (exit 2,
        before the caller's block runs).
    """
    given = Path(out)
    _check_target(given, overwrite)
    out = _real_target(given)
    parent = out.parent
    created: list[Path] = []
    p = parent
    while not p.exists():
        created.append(p)
        p = p.parent
    tmp: Path | None = None
    done = False
    try:
        try:
            parent.mkdir(parents=True, exist_ok=True)
            tmp = _fresh_dir(parent, f".{out.name}.tmp-")
        except OSError as exc:  # checked before any work: a read-only or missing place fails at once
            raise CommandError(f"error: --out {given}: cannot write into {parent} "
                               f"({exc.strerror or _one_line(str(exc))})", EXIT_BAD_INPUT) from None
        yield tmp
        _replace_dir(tmp, out, overwrite)
        done = True
    finally:
        if not done:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
            for d in created:  # innermost first
                try:
                    d.rmdir()
                except OSError:
                    break


def _real_target(out: Path) -> Path:
    """The directory ``out`` names, as an absolute path without symbolic links or ``..``.

    ``x/nonexist/../res`` is ``x/res`` (no ``nonexist`` is created); a symbolic
    link to a directory is followed, so the new directory replaces the link's
    target and the link itself stays as it was.
    """
    if out.is_symlink():
        target = Path(os.path.realpath(out))
        if not target.exists():
            raise CommandError(f"error: --out {out}: a symbolic link to {target}, which does not exist",
                               EXIT_BAD_INPUT)
        return target
    if out.name in ("", ".", ".."):
        return Path(os.path.realpath(out))
    return Path(os.path.realpath(out.absolute().parent)) / out.name


def _fresh_dir(parent: Path, prefix: str) -> Path:
    """A new empty directory (``mkdir`` honours the umask, unlike ``tempfile.mkdtemp``'s 0700)."""
    for _ in range(100):
        d = parent / f"{prefix}{secrets.token_hex(4)}"
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise FileExistsError(f"cannot create a temporary directory in {parent}")


def _replace_dir(tmp: Path, out: Path, overwrite: bool) -> None:
    """Move ``tmp`` to ``out``; an existing ``out`` is set aside first and removed after."""
    _check_target(out, overwrite)  # again: something may have written there meanwhile
    if not out.exists():
        os.rename(tmp, out)
        return
    old = _fresh_dir(out.absolute().parent, f".{out.name}.old-")
    old.rmdir()  # only the unused name is wanted: rename() needs an absent (or empty) target
    os.rename(out, old)
    try:
        os.rename(tmp, out)
    except BaseException:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------------- simulate
_SUMMARY_COLUMNS = (("iae", "IAE"), ("overshoot_pct", "OS %"), ("settling_time", "t_set s"),
                    ("peak_dev", "peak |e|"), ("recovery_time", "t_rec s"), ("tv_u", "TV u"))


def _summary_table(metrics: Any, max_rows: int = 12):
    from rich import box
    from rich.table import Table

    table = Table(title="metrics (all columns in metrics.csv)", box=box.SIMPLE_HEAD, pad_edge=False)
    table.add_column("loop", justify="right", no_wrap=True)
    table.add_column("window", no_wrap=True)
    for _, title in _SUMMARY_COLUMNS:
        table.add_column(title, justify="right", no_wrap=True)
    table.add_column("status", no_wrap=True)
    for _, row in metrics.head(max_rows).iterrows():
        bad = bool(row["unstable"])
        cells = ["-" if bad else _fmt(row[c]) for c, _ in _SUMMARY_COLUMNS]
        table.add_row(str(row["loop"]), str(row["window"]), *cells,
                      "[red]UNSTABLE[/red]" if bad else "ok")
    if len(metrics) > max_rows:
        table.caption = f"{len(metrics) - max_rows} more rows in metrics.csv"
    return table


def _fmt(v: Any) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return "-" if x != x else f"{x:.4g}"


@app.command("simulate")
def simulate(
    config: Path = typer.Argument(..., help="Simulation configuration (TOML)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory (created; must be empty or absent)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a non-empty output directory."),
) -> None:
    """Run one closed-loop simulation from a TOML configuration.

    Writes timeseries.parquet, metrics.csv, metrics.parquet, response.png and
    config.toml (the normalised configuration, to regenerate the run) into OUT.
    """
    from rich.console import Console

    try:
        import papercd as pc

        from .app.config import ConfigError, build_simulation, load_config, metrics_kwargs, validate_config
        from .app.simulate import write_simulation_outputs

        try:
            cfg = validate_config(load_config(config))
            setup = build_simulation(cfg)
            mkw = metrics_kwargs(cfg)
        except ConfigError as exc:
            raise CommandError(str(exc), EXIT_BAD_INPUT) from None
        # the output place first (a read-only or unwritable --out fails before the run, naming it)
        with output_directory(out, overwrite) as tmp:
            try:
                result = pc.simulate(**setup)
            except pc.sim.RunTooLargeError as exc:
                # too large for the memory or for a step count: a configuration error, with its field
                raise CommandError(str(ConfigError(_config_path(exc.parameters),
                                                   str(exc).removeprefix("simulate(): "))), EXIT_BAD_INPUT) from None
            except (ValueError, TypeError) as exc:
                raise CommandError(f"error: simulation failed: {_one_line(str(exc))}") from None
            metrics = write_simulation_outputs(result, cfg, tmp, mkw)
    except CommandError as exc:
        _fail(str(exc), exc.code)
    except typer.Exit:
        raise
    except Exception as exc:  # noqa: BLE001 - the CLI reports any failure as one line
        _fail(_describe(exc), EXIT_FAILURE)
    console = Console()
    if console.width < 100:
        console = Console(width=100)  # the table needs about 90 columns; pipes default to 80
    typer.echo(f"papercd simulate: {result.batch_size} loop(s), {result.t.size} steps of {result.dt:g} s, "
               f"controller {result.meta.get('controller', '?')}")
    console.print(_summary_table(metrics))
    unstable = int(metrics.groupby("loop")["unstable"].any().sum())
    if unstable:
        console.print(f"[red]{unstable} unstable loop(s)[/red]: their metrics are NaN")
    console.print(f"wrote {out}")


#: simulate()'s names of what sizes a run, as configuration paths
_CONFIG_PATHS = {"t_end": "simulation.t_end", "dt": "simulation.dt", "batch": "plant",
                 "controller": "controller"}


def _config_path(parameters: tuple[str, ...]) -> str:
    """The configuration field of the first parameter a :class:`papercd.sim.RunTooLargeError` names."""
    first = parameters[0] if parameters else ""
    return _CONFIG_PATHS.get(first, first)


# ---------------------------------------------------------- commands of other modules
def _load_runner(command: str, importer: Callable[[], Callable[..., Any]]) -> Callable[..., Any]:
    """Import a command's implementation; a missing one disables just that command."""
    try:
        return importer()
    except ImportError as exc:
        raise CommandError(f"`papercd {command}` is not available in this build: {_one_line(str(exc))}",
                           EXIT_BAD_INPUT) from None


#: Exceptions (by class name, so that no module is imported for the check) that mean bad input: exit 2.
_BAD_INPUT_ERRORS = ("ConfigError", "DataError", "IdentificationError")


@contextmanager
def _one_line_errors() -> Iterator[None]:
    """Turn any failure inside the block into one line on stderr and the right exit code."""
    try:
        yield
    except CommandError as exc:
        _fail(str(exc), exc.code)
    except typer.Exit:
        raise
    except Exception as exc:  # noqa: BLE001 - the CLI reports any failure as one line
        code = EXIT_BAD_INPUT if type(exc).__name__ in _BAD_INPUT_ERRORS else EXIT_FAILURE
        _fail(str(exc) if code == EXIT_BAD_INPUT else _describe(exc), code)


def _run_external(command: str, importer: Callable[[], Callable[..., Any]], out: Path, overwrite: bool,
                  *args: Any, wrote: str = "", **kwargs: Any) -> None:
    """Run ``runner(*args, out=<fresh dir>, **kwargs)`` with the all-or-nothing output directory.

    The runner gets an empty temporary directory as ``out``; it becomes the
    user's ``--out`` only if the runner returns normally. A returned string or
    rich renderable is printed; a pandas DataFrame is printed as a table.
    The last line is ``wrote OUT`` followed by ``wrote`` (what to open first).
    """
    with _one_line_errors():
        runner = _load_runner(command, importer)
        with output_directory(out, overwrite) as tmp:
            summary = runner(*args, out=tmp, **kwargs)
    if getattr(summary, "out_dir", None) is not None and Path(summary.out_dir) == tmp:
        summary.out_dir = out  # what it reports is where the files are now, not the temporary name
    console = _console()
    if summary is not None:
        console.print(summary.to_string(index=False) if hasattr(summary, "to_string") else summary)
    console.print(f"wrote {out}{wrote}", soft_wrap=True)


def _console():
    """A rich console; 120 columns when the output is not a terminal (rich's 80 would cut a table's cells
    in a log file or a pipe, where the width costs nothing)."""
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=max(console.width, 120))


def _config_exists(config: Path) -> None:
    if not config.is_file():
        reason = "file not found" if not config.exists() else "not a file"
        _fail(f"config error: {config}: {reason}", EXIT_BAD_INPUT)


_CONFIG_ARG = typer.Argument(..., help="Configuration (TOML).")
_OUT_OPT = typer.Option(..., "--out", "-o", help="Output directory (created; must be empty or absent).")
_OVERWRITE_OPT = typer.Option(False, "--overwrite", help="Replace a non-empty output directory.")


@app.command("reproduce")
def reproduce(
    out: Path = typer.Option(Path("reproduction"), "--out", "-o", help="Output directory of the report."),
    quick: bool = typer.Option(False, "--quick", help="Smoke run: the same experiments at dt = ts = 0.05 s "
                               "(instead of 0.01 s), a small tuning budget, 100 Monte Carlo plants, coarse "
                               "robustness maps; its numbers are not for quoting."),
    overwrite: bool = _OVERWRITE_OPT,
) -> None:
    """Reproduce the paper's experiments and write the reproduction report."""

    def importer():
        from papercd.report.reproduce import run_reproduce

        return run_reproduce

    _run_external("reproduce", importer, out, overwrite, quick=quick,
                  wrote=f" (open {out / 'report.html'} or {out / 'report.md'})")


@app.command("analyze")
def analyze(config: Path = _CONFIG_ARG, out: Path = _OUT_OPT, overwrite: bool = _OVERWRITE_OPT) -> None:
    """Frequency-domain analysis of a configured loop: margins with the exact delay, Ms, robustness.

    Reads a simulate configuration (the first plant of a batch) and writes into
    OUT: margins.csv (GM, PM, crossovers, delay margin, Ms, Mt, stability; the
    continuous equivalent and the sampled loop), bode.png, nyquist.png,
    robustness_map.csv and robustness_map.png (gain x delay errors; grid from
    an optional analysis table).
    """

    def importer():
        from papercd.app.analyze import run_analysis

        return run_analysis

    _config_exists(config)
    _run_external("analyze", importer, out, overwrite, config)


@app.command("tune")
def tune(config: Path = _CONFIG_ARG, out: Path = _OUT_OPT, overwrite: bool = _OVERWRITE_OPT) -> None:
    """Tune the configured controller robustly (papercd.tune: worst-case IAE at a bounded Ms).

    Tunes the configured controller kind for the configured plant, with the
    options of an optional tuning table, and writes into OUT: report.csv (IAE, Ms, GM, PM, DM,
    stability and TV on every plant of the uncertainty set), tuned.toml (the
    configuration with the tuned parameters, for `papercd simulate`) and
    response.png. Exits 1 without output when the constraints are infeasible.
    """

    def importer():
        from papercd.app.tune import run_tuning

        return run_tuning

    _config_exists(config)
    _run_external("tune", importer, out, overwrite, config)


@app.command("cd")
def cd(config: Path = _CONFIG_ARG, out: Path = _OUT_OPT, overwrite: bool = _OVERWRITE_OPT) -> None:
    """Simulate the multi-zone cross-direction process (actuator array, scanner) from a configuration.

    Runs the open and the closed loop and writes into OUT: heatmap.png,
    actuators.png, two_sigma.png, spectra.png, metrics.csv/.parquet,
    trend.csv/.parquet, actuators.csv/.parquet, profiles.parquet and
    summary.json (see examples/cd_pilot_64.toml).
    """

    def importer():
        from papercd.app.cd import run_cd

        return run_cd

    _config_exists(config)
    _run_external("cd", importer, out, overwrite, config)


class DaskMode(str, Enum):
    """How ``papercd sweep`` runs in parallel without a scheduler address."""

    local = "local"


_SCHEDULER = re.compile(r"tcp://[^\s:/]+:\d{1,5}")


@app.command("sweep")
def sweep(
    config: Path = _CONFIG_ARG,
    out: Path = typer.Option(..., "--out", "-o", help="Dataset folder: created if absent; a folder holding part "
                             "of the same sweep is verified and resumed, one holding another sweep is refused."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address tcp://HOST:PORT."),
    dask: Optional[DaskMode] = typer.Option(None, "--dask", help="'local': start a local Dask cluster."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Number of workers (>= 1)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Empty the folder first (once the configuration "
                                   "has been checked) and start again."),
) -> None:
    """Run a parameter sweep or Monte Carlo batch, optionally on Dask.

    Unlike the other commands, a sweep writes straight into DIR: each chunk of
    runs is written atomically and recorded with its checksum, so a killed or
    interrupted sweep keeps its finished chunks and the same command resumes
    it, recomputing any chunk that fails its check (a different configuration
    into the same DIR is refused). Everything is checked before DIR is touched.
    --overwrite starts again from an empty DIR.
    """

    def importer():
        from papercd.app.sweep import describe_sweep, run_sweep

        return run_sweep, describe_sweep

    if scheduler is not None and not _SCHEDULER.fullmatch(scheduler):
        _fail(f"error: --scheduler: must be tcp://HOST:PORT (got {scheduler!r})", EXIT_BAD_INPUT)
    if scheduler is not None and dask is not None:
        _fail("error: --scheduler and --dask are exclusive (connect to a cluster, or start a local one)",
              EXIT_BAD_INPUT)
    _config_exists(config)
    summary = None
    with _one_line_errors():
        runner, describe = _load_runner("sweep", importer)
        try:
            runner(config, out=out, scheduler=scheduler, dask=None if dask is None else dask.value,
                   workers=workers, overwrite=overwrite)
        except KeyboardInterrupt as exc:
            done, total = getattr(exc, "done", None), getattr(exc, "total", None)
            kept = f"{done} of {total} chunks ({exc.runs_done:,} of {exc.runs:,} runs) are complete and kept" \
                if done is not None else "the finished chunks are kept"
            typer.echo(f"interrupted: {kept} in {out}; run the same command again to resume", err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except ImportError as exc:  # an optional part (dask.distributed) is not installed
            raise CommandError(f"error: {_one_line(str(exc))}", EXIT_BAD_INPUT) from None
        except ValueError as exc:
            # the folder (locked, another sweep's, a damaged manifest) or a run too large for the memory
            if type(exc).__name__ in ("SweepFolderError", "RunTooLargeError"):
                raise CommandError(f"error: {_one_line(str(exc))}", EXIT_BAD_INPUT) from None
            raise
        summary = describe(out)
    typer.echo(summary)  # not wrapped: the load call is meant to be copied
    typer.echo(f"wrote {out}")


class ExportTarget(str, Enum):
    """Code that ``papercd export`` writes."""

    st = "st"
    c = "c"


class ExportPrecision(str, Enum):
    """Real type of the exported code."""

    double = "double"
    float = "float"


class ExportParams(str, Enum):
    """Tuning parameters of the exported code: compiled in, or inputs."""

    constants = "constants"
    inputs = "inputs"


@app.command("export")
def export(
    config: Path = _CONFIG_ARG,
    target: ExportTarget = typer.Option(..., "--target", help="'st': Structured Text + PLCopen XML; 'c': C99."),
    out: Path = _OUT_OPT,
    precision: ExportPrecision = typer.Option(ExportPrecision.double, "--precision",
                                              help="'double' (LREAL) or 'float' (REAL)."),
    params: ExportParams = typer.Option(ExportParams.constants, "--params",
                                        help="'constants' or 'inputs' (changeable without a bump)."),
    vectors: int = typer.Option(10_000, "--vectors", min=100, help="Samples of the test scenario (>= 100)."),
    overwrite: bool = _OVERWRITE_OPT,
) -> None:
    """Export the configuration's controller as code for a PLC or an embedded target, with test vectors.

    CONFIG is a `papercd simulate` or a `papercd cd` configuration. Writes
    NAME.st and NAME.xml (PLCopen) or NAME.h, NAME.c and NAME_check.c, and
    NAME_vectors.csv (inputs and the Python controller's commands).
    """

    def importer():
        from papercd.export.run import run_export

        return run_export

    _config_exists(config)
    _run_external("export", importer, out, overwrite, config, target=target.value, precision=precision.value,
                  params=params.value, n_vectors=vectors)


# ------------------------------------------------------------------------ OPC UA twin and runtime
@app.command("twin")
def twin(config: Path = _CONFIG_ARG,
         duration: Optional[float] = typer.Option(None, "--duration", min=0, help="Stop after SECONDS of wall time.")
         ) -> None:
    """Serve papercd's process (one loop or the CD array) as an OPC UA digital twin (examples/twin_cd_64.toml).

    Writes need a user whose password the configuration names (an environment
    variable or a file); there is no default password. Ctrl-C stops.
    """
    _config_exists(config)
    with _one_line_errors():
        runner = _load_runner("twin", lambda: __import__("papercd.runtime.commands", fromlist=["twin"]).twin)
        runner(config, duration=duration)


@app.command("run")
def run(config: Path = _CONFIG_ARG,
        max_intervals: Optional[int] = typer.Option(None, "--max-intervals", min=1,
                                                    help="Stop after N control intervals.")) -> None:
    """Run a papercd controller on an OPC UA process (the twin or a plant), every control interval.

    Modes manual/auto/hold, NE 107 fault status, an atomic checkpoint every
    interval (a restarted runtime continues exactly), an audit log and a
    history (examples/run_cd_64.toml). Ctrl-C stops.
    """
    _config_exists(config)
    with _one_line_errors():
        runner = _load_runner("run", lambda: __import__("papercd.runtime.commands", fromlist=["run"]).run)
        runner(config, max_intervals=max_intervals)


@app.command("view")
def view(config: Path = _CONFIG_ARG,
         replay: Optional[Path] = typer.Option(None, "--replay", help="Replay a runtime history (.csv/.parquet) "
                                               "or a `papercd cd` output folder instead of the live source.")
         ) -> None:
    """Serve the operator view: a local web page of a running `papercd run` (or a twin), or of a recording.

    Listens on 127.0.0.1 (examples/view_cd_64.toml). Operator actions need a
    login whose password the configuration names (an environment variable or
    a file); there is no default password. Ctrl-C stops.
    """
    _config_exists(config)
    with _one_line_errors():
        runner = _load_runner("view", lambda: __import__("papercd.view.commands", fromlist=["view"]).view)
        runner(config, replay=replay)


@app.command("browse")
def browse(endpoint: str = typer.Argument(..., help="opc.tcp://HOST:PORT/path"),
           user: Optional[str] = typer.Option(None, "--user", help="User name (anonymous without)."),
           password_env: Optional[str] = typer.Option(None, "--password-env",
                                                      help="Environment variable holding the password."),
           security: str = typer.Option("None", "--security",
                                        help="None, Basic256Sha256_Sign or Basic256Sha256_SignAndEncrypt."),
           certificate_dir: Path = typer.Option(Path("pki"), "--certificate-dir",
                                                help="Where this client's certificate is kept.")) -> None:
    """List the nodes of an OPC UA server (what to put into a runtime's [nodes] table)."""
    with _one_line_errors():
        runner = _load_runner("browse", lambda: __import__("papercd.runtime.commands", fromlist=["browse"]).browse)
        typer.echo(runner(endpoint, user=user, password_env=password_env, security=security,
                          certificate_dir=certificate_dir))


# ------------------------------------------------------------------- identify
class IdentKind(str, Enum):
    """Model structures of ``papercd identify``."""

    fopdt = "fopdt"
    sopdt = "sopdt"
    ipdt = "ipdt"
    auto = "auto"


@app.command("identify")
def identify(
    data: Path = typer.Argument(..., help="Bump-test record, CSV or Parquet (columns time, u, y by default)."),
    out: Path = _OUT_OPT,
    time: Optional[str] = typer.Option(None, "--time", help="Name of the time column (default: time)."),
    input: Optional[str] = typer.Option(None, "--input", help="Name of the actuator column (default: u)."),
    output: Optional[str] = typer.Option(None, "--output", help="Name of the measurement column (default: y)."),
    columns: Optional[Path] = typer.Option(None, "--columns", help="TOML with [columns] names and [identify] "
                                           "options."),
    kind: Optional[IdentKind] = typer.Option(None, "--kind", help="Model structure (default fopdt)."),
    drift: Optional[bool] = typer.Option(None, "--drift/--no-drift", help="Fit a linear output drift."),
    max_delay: Optional[float] = typer.Option(None, "--max-delay", min=0.0, help="Upper bound of the delay, s."),
    overwrite: bool = _OVERWRITE_OPT,
) -> None:
    """Identify an FOPDT (SOPDT, integrating) model with a fractional delay from a bump test.

    Writes into OUT: model.toml (a simulate/tune configuration whose [plant] is
    the identified model, intervals and fit statistics in [identification]),
    fit.png, delay_profile.png, fit.csv and report.md.
    """

    def importer():
        from papercd.app.identify import run_identify

        return run_identify

    _run_external("identify", importer, out, overwrite, data, columns_file=columns, time=time, u=input, y=output,
                  kind=None if kind is None else kind.value, drift=drift, max_delay=max_delay)


@app.command("identify-cd")
def identify_cd(
    bumps: Path = typer.Argument(..., help="Bump-test description (TOML: [scanner], [machine], [[test]] data files)."),
    out: Path = _OUT_OPT,
    overwrite: bool = _OVERWRITE_OPT,
) -> None:
    """Identify the CD spatial response, mapping and shared dynamics from actuator bump tests.

    Writes into OUT: cd_model.toml (its [model] table is what a CD configuration
    takes as the controller's model: [control] model = "cd_model.toml"), bumps.png,
    mapping.png and report.md.
    """

    def importer():
        from papercd.app.identify_cd import run_identify_cd

        return run_identify_cd

    _run_external("identify-cd", importer, out, overwrite, bumps)


# ------------------------------------------------------------------------ version
def _version(value: bool) -> None:
    if value:
        from . import __version__

        typer.echo(f"papercd {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Show the version and exit."),
) -> None:
    """Cross-direction basis weight control for paper machines (M-PADRC and rivals)."""


def main() -> None:  # pragma: no cover - console entry point alternative
    """Run the command line (``python -m papercd.cli``)."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
