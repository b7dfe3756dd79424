"""Instructions per loop-step of the compiled M-PADRC kernel, counted by valgrind's callgrind.

Wall time on a shared 2-core host moves by 20-100 % between runs, which hides
changes of 10 % (see ``docs/performance-diary.md``). An instruction count does not
move: this script runs the ADRC kernel of :mod:`papercd.sim.fast` alone, at
batch 1000 on ``bench_fast.py``'s loop (M-PADRC filtered, the paper's plant,
dt = ts = 0.01 s), under callgrind for 16 and for 2016 steps, and prints

    (instructions of the 2016-step run - those of the 16-step run) / (2000 x 1000)

Everything else in the two processes (interpreter, imports, the numba cache
load, a 1 s simulation that captures the kernel's arguments) is the same and
cancels. The code is generated for a fixed CPU (``NUMBA_CPU_NAME=haswell``,
AVX2) so that the count does not depend on the host, in a fresh numba cache
that a first (uncounted) run under valgrind fills: compiling under valgrind
takes 10-15 minutes, the two counted runs about 3 minutes each.

An instruction is not a nanosecond (the kernel is bound by its loads and stores
more than by its instruction count), but a change that removes instructions
from the vector loop shows here when wall time cannot resolve it.

Needs valgrind (not a Python package: ``apt install valgrind``).
Run: ``python benchmarks/callgrind_kernel.py [--generic]`` (``--generic``: PADRC,
which runs the ADRC body shared by the other modes).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BATCH = 1000
SHORT, LONG = 16, 2016


def child(n_steps: int, generic: bool) -> None:
    """Capture the kernel's arguments from a short simulation, then run the kernel for ``n_steps``."""
    import numpy as np

    import papercd as pc
    from papercd.sim import fast

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _timing import kernel_args
    from bench_fast import DT, K, L, T, controller

    ctrl = (pc.PADRC(b0=2 * K / T, wc=np.full(BATCH, 0.3), wo=1.6, model=pc.FOPDT(K, T, L), ts=DT) if generic
            else controller(BATCH))
    a = kernel_args(lambda: pc.simulate(pc.FOPDT(K, T, L), ctrl, 1.0, DT, disturbance=pc.Step(0.5, -0.5),
                                        backend="numba"))
    a[0] = n_steps
    # setpoint and input disturbance as (N, 1) signals of the new length; fresh records. Indexed from the
    # end (..., r, d_in, d_out, noise, yf, uf, B): the kernel's leading arguments change more often
    a[-7], a[-6] = np.ones((n_steps + 1, 1)), np.zeros((n_steps + 1, 1))
    a[-3], a[-2] = np.zeros((n_steps + 1) * BATCH), np.zeros((n_steps + 1) * BATCH)
    fast._adrc_kernel(*a)


def counted(n_steps: int, generic: bool, env: dict[str, str], work: Path) -> int:
    """Instructions of one child process under callgrind."""
    log = work / f"callgrind-{n_steps}.log"
    cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={work / f'callgrind-{n_steps}.out'}",
           f"--log-file={log}", sys.executable, __file__, "--child", str(n_steps)] + (["--generic"] if generic else [])
    subprocess.run(cmd, env=env, check=True)
    m = re.search(r"Collected\s*:\s*(\d+)", log.read_text())
    if m is None:
        raise RuntimeError(f"no instruction count in {log}")
    return int(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generic", action="store_true", help="PADRC (the shared ADRC body) instead of M-PADRC")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    opts = ap.parse_args()
    if opts.child is not None:
        child(opts.child, opts.generic)
        return
    if shutil.which("valgrind") is None:
        sys.exit("callgrind_kernel.py needs valgrind on PATH (e.g. apt install valgrind); nothing was measured")
    with tempfile.TemporaryDirectory(prefix="papercd-callgrind-") as tmp:
        work = Path(tmp)
        env = dict(os.environ, NUMBA_CACHE_DIR=str(work / "numba"), NUMBA_CPU_NAME="haswell",
                   OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        print("compiling under valgrind (10-15 min) ...", flush=True)
        counted(SHORT, opts.generic, env, work)  # fills the cache: not counted
        short = counted(SHORT, opts.generic, env, work)
        long_ = counted(LONG, opts.generic, env, work)
    per = (long_ - short) / ((LONG - SHORT) * BATCH)
    name = "PADRC (generic ADRC body)" if opts.generic else "M-PADRC filtered"
    print(f"{name}, batch {BATCH}: {short:,} instructions for {SHORT} steps, {long_:,} for {LONG}")
    print(f"  {per:.2f} instructions per loop-step (haswell code, callgrind)")


if __name__ == "__main__":
    main()
