"""A read-only install without a writable home (issue 16): ``import papercd`` and the commands work.

numba's ``cache=True`` raised "cannot cache function 'infer_one': no locator
available" at import when neither the package's ``__pycache__`` nor the
user's cache folder can be written. The package is copied to a temporary
folder and made unwritable; the tests run as root here, for whom ``chmod``
does not stop a write, so every ``__pycache__`` is also a plain file (no
folder can be made there) and ``HOME`` / ``XDG_CACHE_HOME`` point below a
file. Each check runs in a fresh interpreter; one runs the import checks, a simulation and the commands
(a sweep among them, whose pool worker is another fresh interpreter importing the read-only package).
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import papercd

PACKAGE = Path(papercd.__file__).resolve().parent


@pytest.fixture(scope="module")
def readonly(tmp_path_factory):
    root = tmp_path_factory.mktemp("ro")
    dest = root / "site" / "papercd"
    shutil.copytree(PACKAGE, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc"))
    for d in [dest, *[p for p in dest.rglob("*") if p.is_dir()]]:
        (d / "__pycache__").write_text("not a folder")
    blocker = root / "home-is-a-file"
    blocker.write_text("")
    work = root / "work"
    work.mkdir()
    for p in [*dest.rglob("*"), dest]:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHONPATH", "XDG_", "MPLCONFIG"))}
    env.update(HOME=str(blocker), XDG_CACHE_HOME=str(blocker / "cache"), PYTHONPATH=str(root / "site"),
               PYTHONDONTWRITEBYTECODE="1", MPLBACKEND="Agg")
    yield {"env": env, "work": work, "package": dest}
    for p in [dest, *dest.rglob("*")]:
        p.chmod(p.stat().st_mode | stat.S_IWUSR)


def _run(ro, code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], env=ro["env"], cwd=ro["work"],
                          capture_output=True, text=True, timeout=600)


def test_import_compiles_nothing_and_commands_run_without_a_cache(readonly):
    work = readonly["work"]
    (work / "sim.toml").write_text(CONFIG)
    (work / "sweep.toml").write_text(SWEEP)
    out = _run(readonly, """
        import sys
        import numba
        import papercd as pc
        assert pc.__file__.startswith(sys.argv[1]), pc.__file__
        from papercd._jit import cache_location
        from papercd.sim import fast, fast_transport, fast_metrics
        from papercd.control import fuzzy, fuzzy_pid_smith
        kernels = [v for m in (fast, fast_transport, fast_metrics, fuzzy, fuzzy_pid_smith) for v in vars(m).values()
                   if isinstance(v, numba.core.registry.CPUDispatcher)]
        assert len(kernels) > 10
        assert all(not k.signatures for k in kernels), "compiled at import"
        assert all(cache_location(k) is None for k in kernels)
        plant = pc.FOPDT(1.14, 2.43, 2.0)
        a = pc.simulate(plant, pc.PI(0.3, 0.1, 0.1), 20, 0.1, backend="numba")
        b = pc.simulate(plant, pc.PI(0.3, 0.1, 0.1), 20, 0.1, backend="numpy")
        assert (a.u == b.u).all()
        from papercd.cli import app
        # one command that runs the compiled path; a sweep, whose pool worker is a fresh interpreter importing
        # the read-only package too; the others' imports (their work is not numba's)
        for args in (["simulate", "sim.toml", "--out", "out-simulate"],
                     ["sweep", "sweep.toml", "--out", "out-sweep", "--workers", "1"], ["analyze", "--help"],
                     ["reproduce", "--help"], ["tune", "--help"], ["cd", "--help"]):
            try:
                code = app(args, prog_name="papercd", standalone_mode=False)
            except SystemExit as exc:
                code = exc.code
            assert code in (0, None), (args, code)
        print("ok")
    """, str(readonly["package"]))
    assert out.returncode == 0, (out.stdout[-2000:], out.stderr[-3000:])
    assert out.stdout.strip().endswith("ok")
    assert not any(readonly["package"].rglob("*.nbi"))  # nothing was written into the install
    assert (work / "out-simulate" / "metrics.csv").is_file()
    assert sorted(p.name for p in (work / "out-sweep").glob("chunk-*.parquet")) == ["chunk-000000.parquet",
                                                                                   "chunk-000001.parquet"]


CONFIG = """
[simulation]
t_end = 30.0
dt = 0.1

[plant]
gain = 1.14
time_constant = 2.43
delay = 2.0

[controller]
kind = "pi"
ts = 0.1
kp = 0.3
ki = 0.1
"""

SWEEP = CONFIG + """
[sweep]
mode = "random"
runs = 4
seed = 1
chunk_size = 2

[sweep.params]
"plant.gain" = { low = 1.0, high = 1.3 }
"""


def test_cache_key_covers_the_modules_kernels_inline_from(tmp_path):
    # a kernel in sim/fast.py inlines scalar step functions of control/*.py: numba keys its cache on
    # fast.py alone, so an edit of a controller module would have kept the old compiled arithmetic
    dest = tmp_path / "papercd"
    shutil.copytree(PACKAGE, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc"))
    code = """
        import sys, pathlib
        from papercd import _jit
        for rel in sys.argv[2:]:
            before = _jit._package_stamp()
            p = pathlib.Path(sys.argv[1]) / rel
            p.write_text(p.read_text() + "\\n# edited\\n")
            after = _jit._package_stamp()
            print(rel, before != after, _jit._package_stamp() == after)
    """
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(tmp_path)
    # one interpreter edits the three files in turn (each edit changes the file's mtime and size, which is what
    # the stamp's memo is keyed on); an interpreter costs about 0.6 s of CPU to import papercd
    cases = {"control/ladrc.py": True, "sim/fast_transport.py": True, "cli.py": False}
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code), str(dest), *cases], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert [line.split() for line in out.stdout.splitlines()] == [[rel, str(changes), "True"]
                                                                  for rel, changes in cases.items()]
