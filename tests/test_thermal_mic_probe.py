"""benchmarks/thermal_2a_mic.py, the MIC Blankenbach 2a probe: its option parser and its per-step diagnostics on
a CI-size run (8², two steps)."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def probe():
    sys.path.insert(0, str(ROOT / "benchmarks"))  # the script imports _common and thermal as siblings
    try:
        spec = importlib.util.spec_from_file_location("thermal_2a_mic_probe", ROOT / "benchmarks" / "thermal_2a_mic.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_variant_options_are_typed_and_a_bare_key_is_an_error(probe):
    assert probe.parse_options("courant:0.5;transfer:increments;per_cell:6") == {
        "courant": 0.5, "transfer": "increments", "per_cell": 6}
    assert probe.parse_options("") == {}
    with pytest.raises(ValueError, match="courant"):
        probe.parse_options("courant")


def test_probe_diagnostics_on_a_values_run(probe, tmp_path):
    # transfer "values" sets every marker to the new nodal T at its position (the bilinear gather), so the probe's
    # own bilinear interpolation of the nodal T at the markers must give them back to rounding: catches a wrong
    # cell index, a swapped axis or weight in sample(). The default run's markers differ from the nodes (the
    # increments keep sub-grid detail). 16 markers a cell on average; both wall Nu are the conduction value 1.
    out = probe.main(["--cells", "8", "--steps", "2", "--log-every", "1", "--results", str(tmp_path),
                      "--variant", "values=transfer:values", "--variant", "default="])
    values, default = out["runs"]
    assert [r["step"] for r in values["log"]] == [1, 2]
    assert values["log"][-1]["marker_minus_nodal_rms"] < 1e-12, values["log"][-1]
    assert default["log"][-1]["marker_minus_nodal_rms"] > 1e-4, default["log"][-1]
    for run in out["runs"]:
        for row in run["log"]:
            assert row["cell_markers_min"] <= 16 <= row["cell_markers_max"], row
            assert 0.0 <= row["marker_T_min"] < row["marker_T_max"] <= 1.0 + 1e-9, row
            assert all(math.isfinite(row[k]) for k in ("nusselt", "nusselt_fourth", "nusselt_volume", "vrms")), row
            # two steps from the published T₀ = 1 − y + 0.01 cos πx sin πy: still conduction, Nu = 1 by both formulas
            # (a wrong spacing or weight normalisation in the fourth-order one is off by a factor)
            assert abs(row["nusselt_fourth"] - 1.0) < 0.05 and abs(row["nusselt"] - 1.0) < 0.05, row
    saved = json.loads(next(tmp_path.glob("thermal_2a_mic_probe_*.json")).read_text())
    assert [r["variant"] for r in saved["runs"]] == ["values", "default"]
    assert np.isclose(saved["runs"][1]["log"][0]["vrms"], default["log"][0]["vrms"])
