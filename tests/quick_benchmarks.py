"""Running a benchmark script's ``--quick`` smoke run as a user would, and reading its tables."""

import csv
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_quick(script: str, out: Path) -> None:
    """``python benchmarks/<script> --quick --out <out>`` in a subprocess (fails on a non-zero exit)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--quick", "--out", str(out)],
                   check=True, env=env, cwd=ROOT, timeout=120, capture_output=True)


def rows(path: Path) -> list[dict]:
    """The rows of a results CSV (its ``#`` metadata lines skipped)."""
    with open(path) as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def has_metadata(path: Path) -> bool:
    """Whether the table's header names the Warp version and the dtype, as every result must."""
    header = path.read_text().splitlines()[:12]
    return any(line.startswith("# warp:") for line in header) and any(line.startswith("# dtype:") for line in header)
