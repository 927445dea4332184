"""Smoke test of benchmarks/stability.py: the ``--quick`` sweep runs and writes its tables.

The benchmark's targets live in the benchmark and its README section; this test only keeps the script
from rotting (it runs in a subprocess, as a user would, in well under 20 s on a 2-core CPU).
"""

from quick_benchmarks import has_metadata, rows, run_quick


def test_stability_quick(tmp_path):
    run_quick("stability.py", tmp_path)
    tables = {p.name.split("_cpu_")[0]: p for p in tmp_path.glob("stability_*_quick.csv")}
    assert set(tables) == {"stability_courant", "stability_courant_dynamic", "stability_viscosity",
                           "stability_long", "stability_blowup"}
    assert has_metadata(tables["stability_courant"])
    courant = rows(tables["stability_courant"])
    # upwind FD at C = 2 must be caught blowing up; RK4 must come back to the start within 0.1 cell
    assert all(r["fd_verdict"].startswith("BLOW-UP") for r in courant if float(r["courant"]) == 2.0)
    assert all(float(r["rms_error_cells"]) < 0.1 for r in courant if r["scheme"] == "rk4")
    # no Stokes solve fails silently: every row either converged or carries the StokesError message
    for r in rows(tables["stability_viscosity"]):
        assert r["converged"] == "True" or "does not meet rtol" in r["message"]
    assert list(tmp_path.glob("stability_long_*_quick.png"))
