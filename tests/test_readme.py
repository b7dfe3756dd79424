"""The README's promises: its Python examples run, and CI runs its test command."""

import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_python_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert len(blocks) >= 2
    env: dict = {}
    for code in blocks:
        exec(compile(code, "README.md", "exec"), env)  # noqa: S102 - the README's own examples
    # what the examples claim: a finite, stable run, files written, a tuned controller, a batch
    assert (tmp_path / "mpadrc.png").stat().st_size > 1000
    assert (tmp_path / "mpadrc.parquet").exists()
    assert not bool(env["res"].unstable)
    assert env["tuned"].feasible
    assert env["batch"].y.shape[1] == 1000
    assert env["mc"].y is env["records"][0]  # the repeated batches wrote into the same arrays
    assert np.isfinite(env["u"])


def test_ci_runs_the_readme_test_command():
    commands = re.findall(r"^    (python3 -m venv .*)$", README, flags=re.M)
    assert len(commands) == 2, commands
    main_job, tests = commands
    assert "papercd reproduce" in main_job
    test_cmd = tests.split("&&", 2)[-1].strip()  # after creating and activating the venv
    assert test_cmd in (ROOT / ".ci" / "run").read_text()
