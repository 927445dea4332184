"""mpiexec -n N python -m mpi4py tests/mpi/_batch.py SCRIPT...: several MPI test scripts in one launch.

Each script runs as ``__main__`` (what ``mpiexec -n N python -m mpi4py tests/mpi/SCRIPT`` runs), one after the
other, in the same N processes: Python, Warp, warpmic and their kernel modules start and load once per launch
instead of once per script. Rank 0 frames each script's own verdict (its ``Checks.finish`` lines) by

    === SCRIPT begin
    ... (the script's output: "NAME: OK on N rank(s)" or one line per failed check)
    === SCRIPT end CODE (WALL s wall, CPU s CPU over the ranks)

so that tests/test_mpi.py reports and fails every script by name. ``Checks.finish`` agrees its exit code over
the ranks (an allgather) before ``sys.exit``, so every rank goes on to the next script together; a script that
returns without finishing is reported with code "none" (a failure). An exception escapes to ``python -m mpi4py``,
which aborts the whole job (rather than leaving the other ranks waiting in a collective): the script has begun
without ending, and tests/test_mpi.py fails it with the traceback, and every later script as not run.
"""

import os
import runpy
import sys
import time

from mpi4py import MPI

HERE = os.path.dirname(os.path.abspath(__file__))
comm = MPI.COMM_WORLD
for name in sys.argv[1:]:
    if comm.rank == 0:
        print(f"=== {name} begin", flush=True)
    sys.argv = [os.path.join(HERE, name)]
    code = "none"
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        runpy.run_path(sys.argv[0], run_name="__main__")
    except SystemExit as done:
        code = "0" if done.code in (0, None) else str(done.code)
    sys.stdout.flush()
    cpu = comm.allreduce(time.process_time() - cpu)
    if comm.rank == 0:
        print(f"=== {name} end {code} ({time.perf_counter() - wall:.1f} s wall, {cpu:.1f} s CPU over the ranks)", flush=True)
