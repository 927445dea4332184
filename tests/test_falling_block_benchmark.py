"""Smoke test of benchmarks/falling_block.py: the ``--quick`` sweep runs and writes its tables and plots.

The benchmark's findings live in the benchmark and its README section; this test only keeps the script
from rotting (a subprocess, as a user would run it; a few seconds on a 2-core CPU).
"""

from quick_benchmarks import has_metadata, rows, run_quick


def test_falling_block_quick(tmp_path):
    run_quick("falling_block.py", tmp_path)
    (velocity,) = tmp_path.glob("falling_block_velocity_*_quick.csv")
    (integrity,) = tmp_path.glob("falling_block_integrity_*_quick.csv")
    assert has_metadata(velocity)
    speeds = [float(r["sinking_speed_cm_per_yr"]) for r in rows(velocity)]
    assert len(speeds) == 2 * (3 + 2) and all(0.0 < v < 31.6 for v in speeds)  # sinking, below the Stokes scale
    series = rows(integrity)
    # markers keep their material: the block's marker count (its area) is conserved exactly
    assert len({r["block_markers"] for r in series if r["viscosity_ratio"] == series[0]["viscosity_ratio"]}) == 1
    assert list(tmp_path.glob("falling_block_*_quick.png")) and list(tmp_path.glob("*_frames.png"))
