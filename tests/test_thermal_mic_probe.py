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


def test_scatter_bias_is_zero_on_a_linear_profile_and_negative_on_a_convex_layer(probe, tmp_path):
    # T = 1 − y is reproduced by the multilinear marker T and the bilinear scatter up to the jittered markers'
    # sampling (their weighted first moment about a node is not exactly 0: 0.2-0.3 % at 8², 16 a cell). T = exp(−y/δ)-like hot layer at the bottom, cold linear top:
    # the scatter averages a convex profile over ±h, so T⁰ beside the bottom wall is too warm and its Nu falls,
    # while the linear top stays exact. Catches a wrong wall value, the sign or a wall swap.
    y = np.linspace(0.0, 1.0, 9)
    x = np.linspace(0.0, 1.0, 9)
    X, Y = np.meshgrid(x, y, indexing="ij")
    linear, layer = tmp_path / "linear_T.npz", tmp_path / "layer_T.npz"
    np.savez(linear, T=1.0 - Y, x=x, y=y)
    np.savez(layer, T=np.where(Y < 0.5, 0.5 + 0.5 * np.exp(-Y / 0.1) - 0.5 * np.exp(-5.0) * Y / 0.5, 1.0 - Y), x=x, y=y)
    out = probe.main(["--cells", "8", "--results", str(tmp_path), "--scatter-bias", str(linear), "--scatter-bias", str(layer)])
    flat, convex = out["rows"]
    assert all(abs(v) < 1.0 for v in flat["bias_percent"].values()), flat
    assert convex["bias_percent"]["nusselt_bottom"] < -5.0 and convex["row1_bottom_T0_minus_saved"] > 0.0, convex
    assert abs(convex["bias_percent"]["nusselt"]) < 1.0, convex
    assert next(tmp_path.glob("thermal_2a_mic_scatter_bias_*.json")).exists()


def test_debiased_scatter_reads_the_2a_bottom_layer(probe, tmp_path):
    # Blankenbach 2a's fourth-order Eulerian steady state at 64², markers with its cubic T: the plain scatter reads
    # the hot, thin bottom layer's fourth-order wall Nu 4.7 % low (session 8), the debiased T⁰ = S + ½ (S − R S)
    # 0.67 % low (measured). Catches a debiased path that does not reach the cycle's T⁰ (the plain value) or that
    # overcorrects (a positive bias).
    state = ROOT / "benchmarks" / "results" / "thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_64_T.npz"
    out = probe.main(["--results", str(tmp_path), "--scatter-bias", f"{state}:cubic:plain",
                      "--scatter-bias", f"{state}:cubic:debiased"])
    plain, debiased = (row["bias_percent"]["nusselt_fourth_bottom"] for row in out["rows"])
    assert plain < -4.0 and -1.0 < debiased < 0.0, (plain, debiased)


def test_frozen_velocity_mode_keeps_a_conduction_state(probe, tmp_path):
    # a conduction state T = 1 − y has no buoyancy-free flow to freeze: its Stokes solution with ρ = 1 − T is
    # hydrostatic (v = 0 to rounding), so the marker cycle keeps T = 1 − y: top and bottom Nu 1 and equal to the
    # saved state's; every mixed-order steady solve gives T = 1 − y exactly (Nu 1). Catches a wrong wall row of the
    # steady solve, an axis swap of the frozen velocity, or a Nu normalisation.
    y = np.linspace(0.0, 1.0, 9)
    X, Y = np.meshgrid(y, y, indexing="ij")
    linear = tmp_path / "linear_T.npz"
    np.savez(linear, T=1.0 - Y, x=y, y=y)
    out = probe.main(["--frozen", "--start-file", str(linear), "--steps", "3", "--log-every", "3", "--results",
                      str(tmp_path), "--variant", "plain="])
    for row in out["steady_mixed_orders"]:
        assert abs(row["nusselt"] - 1.0) < 1e-9 and abs(row["nusselt_bottom"] - 1.0) < 1e-9, row
    last = out["runs"][0]["log"][-1]
    assert abs(last["nusselt"] - 1.0) < 0.02 and abs(last["nusselt_bottom"] - 1.0) < 0.02, last
    assert abs(last["nusselt_against_saved_percent"]) < 2.0, last
    assert next(tmp_path.glob("thermal_2a_mic_frozen_*.json")).exists()


def test_viscosity_bias_of_the_marker_mean_is_one_sided_at_the_walls_and_zero_at_the_nodes(probe, tmp_path):
    # T = 1 − y at 8²: the law from the grid T ("nodes") is the reference itself (0 % in every row); the markers'
    # geometric mean sees only the inside markers beside a wall, warmer below the top (η too low) and colder above
    # the bottom (too high), by ~γ ΔT ≈ 6.9 · 0.012 at the centres of the wall rows. Catches a row order or sign.
    y = np.linspace(0.0, 1.0, 9)
    X, Y = np.meshgrid(y, y, indexing="ij")
    linear = tmp_path / "linear_T.npz"
    np.savez(linear, T=1.0 - Y, x=y, y=y)
    out = probe.main(["--results", str(tmp_path), "--viscosity-bias", str(linear), "--viscosity-bias", f"{linear}:linear:nodes"])
    markers, nodes = (r["row_mean_error_percent"] for r in out["rows"])
    assert markers["centers"][-1] < -4.0 and markers["centers"][0] > 4.0, markers
    assert max(abs(v) for v in markers["centers"][2:-2]) < 1.5, markers
    assert max(abs(v) for at in nodes for v in nodes[at]) < 1e-9, nodes
