"""Edge cases of the command line a test campaign and a first-time user hit: each is one line, the
right exit code, the field or folder named, and nothing run or written for nothing."""

from __future__ import annotations

import sys
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

import papercd as pc
from papercd.cli import app

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

PI_TOML = """
[simulation]
t_end = 30.0
dt = 0.01

[plant]
gain = 1.14
time_constant = 2.43
delay = 8.0

[controller]
kind = "pi"
kp = 0.133
ki = 0.0547

[[disturbance]]
type = "step"
time = 15.0
size = -0.5
"""

OUTPUTS = {"timeseries.parquet", "metrics.csv", "metrics.parquet", "response.png", "config.toml"}


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture
def simulate_calls(monkeypatch):
    """Count the simulations the command line starts (the real ``simulate`` still runs)."""
    calls = []
    real = pc.simulate

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(pc, "simulate", counting)
    return calls


def _line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ------------------------------------------------------------- errors found at run time
def test_a_delay_too_large_to_simulate_is_a_config_error(tmp_path, runner):
    # was: a RuntimeWarning of the int64 cast, then "error: simulation failed: negative dimensions", exit 1
    cfg = _write(tmp_path / "c.toml", PI_TOML.replace("delay = 8.0", "delay = 9223372036854775807"))
    res = runner.invoke(app, ["simulate", str(cfg), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    line = _line(res.stderr)
    assert line.startswith("config error: plant.delay: the run needs about") and "plant delay line" in line
    assert not (tmp_path / "o").exists()


def test_a_sample_time_too_large_to_count_is_a_config_error(tmp_path, runner):
    # was: a numba TypingError dump ("Int value is too large"), exit 1
    cfg = _write(tmp_path / "c.toml", PI_TOML.replace('kind = "pi"', 'kind = "pi"\nts = 9223372036854775807.0'))
    res = runner.invoke(app, ["simulate", str(cfg), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    line = _line(res.stderr)
    assert line.startswith("config error: controller.ts: ") and "Typing" not in line and "numba" not in line


def test_an_infinite_cd_period_is_a_config_error(tmp_path, runner):
    # was: "error: period must be finite, got inf" after the set-up, exit 1
    text = (EXAMPLES / "cd_pilot_64.toml").read_text().replace("md_period = 300.0", "md_period = inf")
    res = runner.invoke(app, ["cd", str(_write(tmp_path / "cd.toml", text)), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert _line(res.stderr).startswith("config error: disturbance.md_period: ")


def test_too_few_bins_for_the_zones_is_named_as_such(tmp_path, runner):
    # was: "error: zones [[39, 63]] ...: no M-PADRC setting of the grid reaches Ms <= 1.6", exit 1
    text = (EXAMPLES / "cd_pilot_64.toml").read_text().replace("n_bins = 400", "n_bins = 8")
    res = runner.invoke(app, ["cd", str(_write(tmp_path / "cd.toml", text)), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    line = _line(res.stderr)
    assert line.startswith("config error: machine.n_bins: too few bins for the zones: 8 bins over 64 zones")
    assert "Ms" not in line


def test_a_simulate_config_given_to_cd_points_to_simulate(tmp_path, runner):
    # was: "config error: disturbance: must be a table (...) (and 3 more errors)"
    cfg = _write(tmp_path / "pi.toml", PI_TOML)
    res = runner.invoke(app, ["cd", str(cfg), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    line = _line(res.stderr)
    assert line.startswith(f"config error: {cfg}: this is a `papercd simulate` configuration")
    assert "run it with `papercd simulate`" in line


def test_a_metrics_window_outside_the_run_is_refused_before_it(tmp_path, runner, simulate_calls):
    # was: the whole run, then "error: windows[1] (15.0, 45.0) lies outside the record [0, 30]", exit 1
    text = PI_TOML + "\n[metrics]\nwindows = [[0.0, 15.0], [15.0, 45.0]]\n"
    res = runner.invoke(app, ["simulate", str(_write(tmp_path / "c.toml", text)), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert _line(res.stderr).startswith("config error: metrics.windows[1]: [15.0, 45.0] lies outside the run")
    assert simulate_calls == []


# ------------------------------------------------------------- the configuration file
def test_a_deeply_nested_file_is_one_line_naming_it(tmp_path, runner):
    # was: "error: RecursionError: maximum recursion depth exceeded", exit 1
    for name, text in {"arrays.toml": "x = " + "[" * 2000 + "]" * 2000 + "\n",
                       "dotted.toml": ".".join(["a"] * 3000) + " = 1\n" + PI_TOML,
                       "sweep.toml": PI_TOML + '\n[sweep]\nmode = "grid"\n[sweep.params]\n'
                                     + ".".join(["p"] * 3000) + " = [1.0]\n"}.items():
        cfg = _write(tmp_path / name, text)
        command = "sweep" if name == "sweep.toml" else "simulate"
        res = runner.invoke(app, [command, str(cfg), "--out", str(tmp_path / "o")])
        assert res.exit_code == 2, name
        line = _line(res.stderr)
        assert line.startswith(f"config error: {cfg}: nested"), line
        assert "Recursion" not in line
    assert not (tmp_path / "o").exists()


def test_a_byte_order_mark_is_accepted(tmp_path, runner):
    # was: "config error: ...: TOML syntax error: Invalid statement (at line 1, column 1)"
    plain = _write(tmp_path / "plain.toml", PI_TOML)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + PI_TOML.encode())
    for cfg, out in ((plain, tmp_path / "a"), (bom, tmp_path / "b")):
        res = runner.invoke(app, ["simulate", str(cfg), "--out", str(out)])
        assert res.exit_code == 0, res.stderr
    ya = pq.read_table(tmp_path / "a" / "timeseries.parquet").column("y").to_numpy()
    yb = pq.read_table(tmp_path / "b" / "timeseries.parquet").column("y").to_numpy()
    np.testing.assert_array_equal(ya, yb)


# ------------------------------------------------------------- the output folder
def test_dot_dot_in_out_creates_no_stray_folder(tmp_path, runner):
    # was: x/nonexist/ left behind, empty
    cfg = _write(tmp_path / "c.toml", PI_TOML)
    res = runner.invoke(app, ["simulate", str(cfg), "--out", str(tmp_path / "x" / "nonexist" / ".." / "res")])
    assert res.exit_code == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == ["res"]
    assert {p.name for p in (tmp_path / "x" / "res").iterdir()} == OUTPUTS


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_symlinked_out_writes_into_its_target_and_keeps_the_link(tmp_path, runner, overwrite):
    # was: the link renamed to a dangling .link.old-*, a directory put in its place
    cfg = _write(tmp_path / "c.toml", PI_TOML)
    target = tmp_path / "real"
    target.mkdir()
    if overwrite:
        (target / "old.txt").write_text("old")
    link = tmp_path / "link"
    link.symlink_to(target, target_is_directory=True)
    res = runner.invoke(app, ["simulate", str(cfg), "--out", str(link)] + (["--overwrite"] if overwrite else []))
    assert res.exit_code == 0, res.stderr
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert {p.name for p in target.iterdir()} == OUTPUTS
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "link", "real"]


def test_an_unwritable_out_is_named_before_the_run(tmp_path, runner, simulate_calls):
    # /sys refuses new entries to every user, root included (a chmod'ed folder does not stop root)
    cfg = _write(tmp_path / "c.toml", PI_TOML)
    res = runner.invoke(app, ["simulate", str(cfg), "--out", "/sys/papercd-test-out"])
    assert res.exit_code == 2
    line = _line(res.stderr)
    assert line.startswith("error: --out /sys/papercd-test-out: cannot write into /sys (")
    assert ".tmp-" not in line
    assert simulate_calls == []  # detected before the simulation ran


def test_the_report_names_the_real_folder(tmp_path, runner, monkeypatch):
    # was: "report in .../.reproduction.tmp-1a2b3c4d" (the temporary name)
    @dataclass
    class Report:
        out_dir: Path

        def __rich__(self) -> str:  # what the real Reproduction prints: its title names out_dir
            return f"report in {self.out_dir}"

    fake = types.ModuleType("papercd.report.reproduce")
    fake.run_reproduce = lambda out, quick: Report(out)
    monkeypatch.setitem(sys.modules, "papercd.report.reproduce", fake)
    out = tmp_path / "rep"
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--quick"])
    assert res.exit_code == 0, res.stderr
    printed = res.stdout.replace("\n", "")  # rich wraps long paths
    assert f"report in {out}wrote {out}" in printed and ".tmp-" not in printed



def test_a_summary_printed_to_a_pipe_keeps_its_cells_and_says_what_to_open(tmp_path, runner, monkeypatch):
    # was: rich's 80 columns for a pipe or a log file cut the reproduction's table ("delay+2…", "control…")
    from rich.table import Table

    cells = ["fairly tuned", "Filtered Smith PI", "delay+20% and gain-20%", "IAE disturbance 12.1",
             "IAE tracking 11.6", "stable yes"]  # 95 characters of cells, over 80 columns with the rules

    def fake_reproduce(out, quick):
        table = Table()
        for i in range(len(cells)):
            table.add_column(f"c{i}")
        table.add_row(*cells)
        return table

    fake = types.ModuleType("papercd.report.reproduce")
    fake.run_reproduce = fake_reproduce
    monkeypatch.setitem(sys.modules, "papercd.report.reproduce", fake)
    out = tmp_path / "a-rather-long-folder-name-for-the-reproduction-report" / "rep"
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--quick"])
    assert res.exit_code == 0, res.stderr
    row = next(ln for ln in res.stdout.splitlines() if "fairly tuned" in ln)
    assert all(c in row for c in cells), row
    assert res.stdout.splitlines()[-1] == f"wrote {out} (open {out / 'report.html'} or {out / 'report.md'})"



def test_the_readme_command_list_runs_small_examples_of_commands_that_exist():
    # was: the README's sweep line ran examples/sweep_mpadrc.toml, 100,000 runs at dt = 0.01 s, as a first try
    import re
    import tomllib

    from papercd.app.sweep import sweep_runs

    readme = (EXAMPLES.parent / "README.md").read_text()
    block = readme.split("## Command line", 1)[1].split("\n\n", 2)[1]
    lines = [ln.split() for ln in block.splitlines() if ln.startswith("    papercd ")]
    commands = {c.name for c in app.registered_commands}
    assert len(lines) >= 8 and all(ln[1] in commands for ln in lines)
    for ln in lines:
        for arg in ln[2:]:
            if re.fullmatch(r"examples/\S+", arg):
                assert (EXAMPLES.parent / arg).is_file(), arg
    (sweep,) = [ln for ln in lines if ln[1] == "sweep"]
    _, values = sweep_runs(tomllib.loads((EXAMPLES.parent / sweep[2]).read_text()))
    assert len(next(iter(values.values()))) <= 100


# ------------------------------------------------------------- help and optional parts
def _help(runner, command: str) -> str:
    """A command's help as one line of words (without rich's box drawing)."""
    res = runner.invoke(app, [command, "--help"])
    assert res.exit_code == 0
    return " ".join(res.stdout.replace("\u2502", " ").split())


def test_quick_help_states_its_step(runner):
    assert "dt = ts = 0.05 s" in _help(runner, "reproduce")


def test_sweep_out_help_describes_the_resume(runner):
    text = _help(runner, "sweep")
    assert "must be empty" not in text
    assert "part of the same sweep is verified and resumed" in text


def test_a_missing_dask_is_exit_2_with_the_install_hint(tmp_path, runner, monkeypatch):
    from papercd.app.config import dump_toml

    monkeypatch.setitem(sys.modules, "distributed", None)  # as if dask.distributed were not installed
    cfg = {"simulation": {"t_end": 2.0, "dt": 0.05}, "plant": {"gain": 1.0, "time_constant": 1.0, "delay": 0.5},
           "controller": {"kind": "pi", "kp": 0.2, "ki": 0.1},
           "sweep": {"mode": "grid", "params": {"plant.gain": [1.0, 1.1]}}}
    res = runner.invoke(app, ["sweep", str(_write(tmp_path / "s.toml", dump_toml(cfg))), "--out",
                              str(tmp_path / "o"), "--dask", "local"])
    assert res.exit_code == 2
    assert 'pip install ".[dist]"' in _line(res.stderr)
    assert not (tmp_path / "o").exists()



@pytest.mark.parametrize("command, missing, extra, example", [
    ("twin", "asyncua", "opcua", "twin_loop.toml"), ("run", "asyncua", "opcua", "run_loop.toml"),
    ("view", "fastapi", "view", "view_cd_64.toml"), ("view", "plotly", "view", "view_cd_64.toml")])
def test_a_missing_extra_is_exit_2_with_an_install_hint_for_the_source_folder(runner, monkeypatch, command, missing,
                                                                               extra, example):
    # was: pip install 'papercd[opcua]', a package index's name (papercd is installed from its folder)
    monkeypatch.setitem(sys.modules, missing, None)  # as if it were not installed
    for module in ("papercd.runtime.commands", "papercd.view.commands"):
        monkeypatch.delitem(sys.modules, module, raising=False)
    res = runner.invoke(app, [command, str(EXAMPLES / example)])
    assert res.exit_code == 2
    assert f"`papercd {command}` is not available in this build" in _line(res.stderr)
    assert f'pip install ".[{extra}]" in the source folder' in res.stderr


def test_the_numba_hints_name_the_install_of_the_source_folder():
    from papercd import _jit
    from papercd.sim import fast, fast_transport

    with pytest.raises(ImportError, match=r'pip install "\.\[fast\]" in the source folder'):
        _jit.require_numba(False)
    hint = 'pip install ".[fast]" in the source folder'
    for module in (fast, fast_transport):
        saved = module._HAVE_NUMBA
        module._HAVE_NUMBA = False
        try:
            assert hint in module.unsupported_reason(None, pc.PI(0.2, 0.1, 0.1))
        finally:
            module._HAVE_NUMBA = saved


# ------------------------------------------------------------- a large batch
def test_a_large_batch_streams_its_table_and_plots_a_sample(tmp_path):
    # was: the whole long table built twice in memory (pandas, then Arrow) and one line drawn per loop
    # (a 100,000-loop batch: 20.4 GB and 246 s, 7 times the simulation's memory)
    import pandas as pd

    from papercd.app.simulate import PLOTTED_LOOPS, _plot_sample

    gains = np.linspace(0.9, 1.4, 120)
    res = pc.simulate(pc.FOPDT(gains, 2.43, 8.0), pc.PI(0.133, 0.0547, 0.05), t_end=20.0, dt=0.05,
                      disturbance=pc.Step(10.0, -0.5))
    path = res.to_parquet(tmp_path / "ts.parquet", rows_per_group=1000)  # 2 loops of 401 steps per group
    meta = pq.ParquetFile(path).metadata
    assert meta.num_row_groups == 60 and meta.num_rows == 120 * 401
    pd.testing.assert_frame_equal(pd.read_parquet(path), res.to_pandas(), check_exact=True)
    fig = _plot_sample(res)
    try:
        y_lines = [ln for ln in fig.axes[0].lines if ln.get_label() != "setpoint"]
        assert len(y_lines) == PLOTTED_LOOPS == 50
        drawn = np.array([ln.get_ydata() for ln in y_lines])
        # evenly spaced loops, the first and the last included
        assert np.array_equal(drawn[0], res.y[:, 0]) and np.array_equal(drawn[-1], res.y[:, -1])
        assert "50 of 120 loops" in fig.axes[0].get_title()
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


# ------------------------------------------------------------- tune
def test_tune_progress_prints_a_line_only_when_something_changed(capsys):
    pc.tune("pi", pc.FOPDT(1.14, 2.43, 8.0), budget=120, seed=1, progress=True, t_end=40.0, t_load=20.0)
    lines = [ln for ln in capsys.readouterr().out.splitlines() if " DE generation " in ln]
    # was: one line per generation, the same best and feasible count over and over
    runs: list[list[tuple[int, str, str]]] = []
    for ln in lines:
        gen = int(ln.split(" generation ", 1)[1].split(":", 1)[0])
        state = ln.split(" evaluations, ", 1)[1].split(" (unchanged", 1)[0]
        if gen == 1:  # a restart's differential evolution begins (its first line is always shown)
            runs.append([])
        runs[-1].append((gen, state, ln))
    assert len(runs) == 2  # tune()'s default restarts, each 60 of the 120 candidates: 12 per generation
    for run in runs:
        gens, states = [g for g, _, _ in run], [s for _, s, _ in run]
        assert all(a != b for a, b in zip(states, states[1:-1]))
        assert gens == sorted(set(gens)) and gens[-1] == 120 // 2 // 12 - 1  # the last one is shown
        # the last generation is always shown, marked when it repeats the line before
        assert gens[0] == 1 and (states[-1] == states[-2]) == ("(unchanged since DE generation" in run[-1][2])


def test_tuned_toml_says_what_was_tuned(tmp_path, runner):
    import tomllib

    text = PI_TOML.replace("t_end = 30.0", "t_end = 40.0").replace("dt = 0.01", "dt = 0.05").replace(
        "time = 15.0", "time = 20.0") + "\n[tuning]\nbudget = 40\nseed = 2\n[tuning.uncertainty]\ngain = 0.1\n"
    out = tmp_path / "t"
    res = runner.invoke(app, ["tune", str(_write(tmp_path / "c.toml", text)), "--out", str(out)])
    assert res.exit_code == 0, res.stderr
    written = (out / "tuned.toml").read_text()
    head = [ln for ln in written.splitlines() if ln.startswith("#")]
    ctl = tomllib.loads(written)["controller"]
    tuned = next(ln for ln in head if ln.startswith("# Tuned (searched within these ranges): "))
    assert f"kp = {ctl['kp']:.6g} in [" in tuned and f"ki = {ctl['ki']:.6g} in [" in tuned
    assert "# Nominal plant (also the controller's internal model): K = 1.14, T = 2.43 s, l = 8 s." in head
    assert any(ln.startswith("# Robust over gain +/- 10 %, time constant +/- 30 %, delay +/- 20 %: the 9 plants")
               for ln in head)
    assert any(ln.startswith("# Scenario: unit setpoint step at 0 s, load step -0.5 at 20 s, horizon 40 s")
               for ln in head)
