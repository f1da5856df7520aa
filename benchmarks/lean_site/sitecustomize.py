"""`bench_lean.py`'s switch: with ``TELEOP_BENCH_LEAN`` set (not 0) in the environment, a process started with this
directory on ``PYTHONPATH`` runs `lean_loop.run_loop` in place of `runtime.loop.run_loop` (a probe)."""

import os

if os.environ.get("TELEOP_BENCH_LEAN", "0") != "0":
    import lean_loop

    import runtime.loop

    runtime.loop.run_loop = lean_loop.run_loop
