"""Temperature in the MIC loop: the marker cycle, Boussinesq buoyancy, viscosity laws, bad input."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

import warpmic as wm
from warpmic.thermal import SteadyState

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_scene(name):
    spec = importlib.util.spec_from_file_location(f"{name}_scene", EXAMPLES / f"{name}.py")
    scene = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scene)
    return scene


def test_rotating_gaussian_reference():
    # a quarter turn moves (0.5, 0.75) to (0.25, 0.5); the peak falls as σ0² / (σ0² + 2κt)
    t, kappa = 0.25, 1e-4
    peak = 0.04**2 / (0.04**2 + 2 * kappa * t)
    value = wm.thermal.rotating_gaussian(np.array([0.25]), np.array([0.5]), t, diffusivity=kappa)[0]
    assert value == pytest.approx(peak, rel=1e-12)


def blob_error(device, transfer, cells=32, turns=0.5):
    scene = load_scene("hot_blob")
    model = scene.build(cells, transfer, device=device)
    assert model.pipeline == ("courant_dt", "temperature", "advect", "population_control")
    return scene.run(model, turns)["max_error"]


def test_hot_blob_increments_and_subgrid_keep_the_peak(device):
    # half a turn on 32² (σ0 = 1.3 h, 98 steps). Measured: values 0.886 (repeated interpolation
    # smears the blob: σ² grows ~h²/3 per step), increments 0.021, subgrid 0.0128. Catches an
    # increment that is not one (old=None), the subgrid relaxation with the wrong sign or Δt_diff.
    errors = {t: blob_error(device, t) for t in ("values", "increments", "subgrid")}
    assert errors["values"] > 0.5
    assert errors["increments"] < 0.03
    assert errors["subgrid"] < 0.8 * errors["increments"], errors


def test_hot_blob_debiased_scatter_keeps_the_nodal_peak(device):
    # half a turn on 32² with subgrid diffusion. The plain scatter S reads the blob's peak low at the nodes, by
    # ½ M T'' (M the tent moment, ~h²/6; σ0 = 1.3 h): measured nodal peak 0.0755 below the exact 0.941; the
    # debiased T⁰ = S + ½ (S − R S) 0.0129 below, and the markers' max error 0.0128 → 0.0112. Catches a
    # correction of the wrong sign (a lower nodal peak) or one that does not reach the solve (the same peak).
    scene = load_scene("hot_blob")
    runs = {s: scene.run(scene.build(32, "subgrid", device=device, scatter=s), 0.5) for s in ("plain", "debiased")}
    deficit = {s: r["peak_exact"] - r["nodal_peak"] for s, r in runs.items()}
    assert deficit["plain"] > 0.05 and 0.0 < deficit["debiased"] < 0.3 * deficit["plain"], deficit
    assert runs["debiased"]["max_error"] < runs["plain"]["max_error"], runs


def test_rhocp_weighted_scatter_and_uniform_solve(device):
    # T at the nodes is Σ w ρc T / Σ w ρc (bilinear w computed here in numpy); two materials, ρc 3 and 1
    grid = wm.Grid(cells=(4, 4), extent=(1.0, 1.0), device=device)
    markers = wm.Markers.fill(grid, per_cell=3, jitter=0.8, seed=3)
    rng = np.random.default_rng(0)
    ids = rng.integers(0, 2, markers.count)
    markers.set_material(ids)
    t = rng.uniform(0.0, 1.0, markers.count)
    markers.add_field("T", t)
    mats = wm.Materials([wm.Material("a", density=3.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0),
                         wm.Material("b", density=1.0, viscosity=1.0, thermal_conductivity=2.0, heat_capacity=1.0)])
    model = wm.Model(grid, markers, mats, velocity=lambda x, y: (0 * x, 0 * y), temperature_bc={})
    p = markers.positions.numpy()
    rc = np.where(ids == 0, 3.0, 1.0)
    expected = np.zeros(grid.shape("nodes"))
    for i, j in np.ndindex(*expected.shape):
        w = np.clip(1 - np.abs(p[:, 0] * 4 - i), 0, None) * np.clip(1 - np.abs(p[:, 1] * 4 - j), 0, None)
        expected[i, j] = np.sum(w * rc * t) / np.sum(w * rc)
    assert np.allclose(model.temperature.numpy(), expected, rtol=1e-12, atol=1e-14)


def test_insulated_box_conserves_heat(device):
    # insulating walls, no source: Σ ρc T over the dual cells is conserved by the grid solve exactly
    grid = wm.Grid(cells=(8, 6), extent=(1.0, 0.75), device=device)
    solver = wm.thermal.ThermalSolver(grid, rtol=1e-14, atol=1e-300)
    rng = np.random.default_rng(2)
    T = wm.GridField.from_numpy(grid, rng.uniform(size=grid.shape("nodes")), at="nodes")
    k = wm.GridField.from_numpy(grid, rng.uniform(0.5, 2, size=grid.shape("nodes")), at="nodes")
    w = np.outer(*[np.where((np.arange(n) == 0) | (np.arange(n) == n - 1), 0.5, 1.0) for n in grid.shape("nodes")])
    before = np.sum(w * T.numpy())
    out = solver.solve(T, 0.05, conductivity=k).temperature
    assert np.sum(w * out.numpy()) == pytest.approx(before, rel=1e-12)
    assert out.numpy().std() < T.numpy().std()


def make_convection(device, *, cells=(16, 16), viscosity=1.0, **material):
    grid = wm.Grid(cells=cells, extent=(1.0, 1.0), device=device, dtype=np.float64)
    fluid = wm.Material("fluid", density=1.0, viscosity=viscosity, thermal_conductivity=1.0, heat_capacity=1.0,
                        thermal_expansion=1.0, reference_temperature=0.0, **material)
    markers = wm.Markers.fill(grid, per_cell=4, jitter=0.5, seed=0)
    x, y = markers.positions.numpy().T
    markers.add_field("T", 1.0 - y + 0.01 * np.cos(np.pi * x) * np.sin(np.pi * y))
    return wm.Model(grid, markers, wm.Materials([fluid]), gravity=(0.0, -1.0e4), bc="free_slip",
                    temperature_bc={"top": 0.0, "bottom": 1.0, "left": "insulating", "right": "insulating"},
                    flow_change=None, dt_growth=None)  # Courant steps: the growth within a few dozen steps


def test_issue_script_runs_and_convects(device):
    # the README-style scene of issue 11 on 16²: buoyancy from T drives the flow, Nu leaves 1
    model = make_convection(device)
    assert model.pipeline == ("material_properties", "scatter_density", "stokes", "courant_dt", "temperature", "advect",
                              "population_control")
    assert model.temperature.at == "nodes"
    for _ in range(40):
        model.step()
    nu = model.counters["nusselt"].numpy()[0]
    vrms = math.sqrt(model.vrms().numpy()[0] / model.grid.cell_count)
    assert nu > 1.1 and vrms > 5.0  # Ra = 1e4 > Ra_c = 779: the perturbation grows
    assert 0.4 < model.counters["mean_temperature"].numpy()[0] < 0.6


def test_boussinesq_density_on_markers(device):
    model = make_convection(device, cells=(4, 4))
    rho = model.thermal.marker_density().numpy()
    t = model.markers["T"].numpy()
    assert np.allclose(rho, 1.0 * (1.0 - 1.0 * (t - 0.0)), rtol=1e-14)  # catches α or T0 swapped / ignored


def test_viscosity_laws_on_markers(device):
    from warpmic.rheology import law_table, marker_viscosity

    grid = wm.Grid(cells=(2, 2), extent=(1.0, 1.0), device=device)
    markers = wm.Markers.fill(grid, per_cell=3, seed=0)
    markers.set_material(np.arange(markers.count) % 3)
    t = np.linspace(0.0, 1.0, markers.count)
    fk = wm.FrankKamenetskii(1.0, math.log(1000.0), minimum=1e-3, maximum=500.0)  # without minimum: η underflows to 0
    arr = wm.Arrhenius(1e10, 3e5, 4e-6, 3.0, temperature_offset=273.15, minimum=1e18, maximum=1e30)
    mats = wm.Materials([wm.Material("fk", 1.0, fk), wm.Material("arr", 1.0, arr), wm.Material("const", 1.0, 7.0)])
    pressure = np.full(markers.count, 1e9)
    eta = marker_viscosity(markers, mats, wp_array(grid, t * 1000.0), wp_array(grid, pressure), law_table(mats, grid)).numpy()
    ids = np.arange(markers.count) % 3
    T = t * 1000.0
    expected = np.where(ids == 0, np.clip(np.exp(-math.log(1000.0) * T), 1e-3, 500.0),
                        np.where(ids == 1, np.clip(1e10 * np.exp((3e5 + 1e9 * 4e-6) / (3 * 8.314462618 * (T + 273.15))), 1e18, 1e30), 7.0))
    assert np.allclose(eta, expected, rtol=1e-10)
    assert np.allclose(fk(T[ids == 0]), expected[ids == 0]) and np.allclose(arr(T[ids == 1], 1e9), expected[ids == 1])


def wp_array(grid, values):
    import warp as wp

    return wp.array(np.asarray(values, dtype=grid.dtype), dtype=grid.scalar, device=grid.device)


def test_blankenbach_2a_law_gives_contrast_1000(device):
    model = make_convection(device, cells=(8, 8), viscosity=wm.FrankKamenetskii(1.0, math.log(1000.0)))
    assert "scatter_viscosity" in model.pipeline
    t = model.markers["T"].numpy().copy()  # the law reads the temperatures at the start of the step
    model.step()
    eta = model._viscosity_values.numpy()
    assert np.allclose(eta, np.exp(-math.log(1000.0) * t), rtol=1e-12)


def test_overflowing_law_names_material_and_range(device):
    # E / (R T) ~ 1e5 at T ~ 1 K (nondimensional temperatures given to a law in kelvin): exp overflows
    model = make_convection(device, cells=(4, 4), viscosity=wm.Arrhenius(1.0, 5e5))
    with pytest.raises(ValueError, match=r"material 'fluid'.*overflows.*256 marker\(s\) with temperatures in \[0\.0\d+, 0\.9\d+\]"):
        model.step()
    bounded = make_convection(device, cells=(4, 4), viscosity=wm.Arrhenius(1.0, 5e5, maximum=1e3))
    bounded.step()  # a maximum catches it
    assert np.all(bounded._viscosity_values.numpy() == 1e3)


def test_bad_thermal_input(device):
    with pytest.raises(wm.MaterialError, match="thermal_conductivity must not be negative"):
        wm.Material("m", density=1.0, viscosity=1.0, thermal_conductivity=-1.0)
    with pytest.raises(wm.MaterialError, match="heat_capacity must not be negative"):
        wm.Material("m", density=1.0, viscosity=1.0, heat_capacity=-1.0)
    with pytest.raises(ValueError, match="positive"):
        wm.FrankKamenetskii(-1.0, 1.0)
    grid = wm.Grid(cells=(4, 4), extent=(1.0, 1.0), device=device)
    markers = wm.Markers.fill(grid, per_cell=2, seed=0)
    mats = wm.Materials([wm.Material("m", density=1.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0)])
    with pytest.raises(ValueError, match="markers.add_field"):
        wm.Model(grid, markers, mats, temperature_bc={"top": 0.0})
    markers.add_field("T", 0.0)
    with pytest.raises(ValueError, match="unknown side"):
        wm.Model(grid, markers, mats, temperature_bc={"up": 0.0})
    markers["T"].fill_(float("nan"))
    with pytest.raises(ValueError, match="NaN or infinite"):
        wm.Model(grid, markers, mats, temperature_bc={"top": 0.0})
    markers["T"].fill_(0.0)
    with pytest.raises(wm.MaterialError, match="need thermal_conductivity"):
        wm.Model(grid, markers, wm.Materials([wm.Material("m", density=1.0, viscosity=1.0)]), temperature_bc={})
    with pytest.raises(ValueError, match="temperature_bc"):
        wm.Model(grid, markers, wm.Materials([wm.Material("m", 1.0, wm.FrankKamenetskii(1.0, 1.0))]))
    assert "temperature" not in wm.Model(grid, markers, mats).pipeline  # no temperature, no stage


def test_steady_state_stops_a_run(device, tmp_path):
    # a pure-conduction box relaxes to the linear profile: Nu → 1 and the flow stays at rest (v_rms 0)
    grid = wm.Grid(cells=(8, 8), extent=(1.0, 1.0), device=device)
    markers = wm.Markers.fill(grid, per_cell=2, seed=0)
    markers.add_field("T", 0.5)
    mats = wm.Materials([wm.Material("m", density=1.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0)])
    model = wm.Model(grid, markers, mats, velocity=lambda x, y: (0 * x, 0 * y), temperature_bc={"top": 0.0, "bottom": 1.0},
                     thermal={"transfer": "values"}, max_dt=0.05)
    steady = SteadyState(1e-8)
    sim = wm.Simulation(model, stop_iteration=2000, callbacks=[steady], output_dir=tmp_path)
    sim.run()
    assert steady.reached and model.iteration < 2000
    # the MIC fixed point is linear only up to the scatter of irregular markers (first moments of w ≠ 0)
    assert model.counters["nusselt"].numpy()[0] == pytest.approx(1.0, abs=1e-2)
    assert "steady" in steady.reason and sim.stop_reason == f"stop_iteration = {model.iteration}"


def test_thermal_convection_example_runs(tmp_path):
    # the scene runs for a few steps on the CPU and writes its summary (so it cannot rot)
    import json

    scene = load_scene("thermal_convection")
    for case, cells in (("1a", "8"), ("2a", "8"), ("busse1a", "4")):
        summary = scene.main(["--case", case, "--cells", cells, "--steps", "4", "--window", "2", "--device", "cpu",
                              "--out", str(tmp_path / case)])
        assert summary["steps"] == 4 and np.isfinite(summary["nusselt"])
        assert json.loads((tmp_path / case / "thermal_convection.json").read_text())["case"] == case
        assert (tmp_path / case / "thermal_convection.png").exists()


def test_busse_scene_walls_and_pattern():
    # Busse 1a's walls are rigid top and bottom, free-slip sides (the free-slip box gave a roll at +68 % Nu);
    # the pattern measure: a roll T' = 0.3 cos(πx/L_x) at mid-depth gives a_x = 0.3, a_y = 0 ("roll"),
    # the bimodal start (both modes) a_y / a_x = 1 (exact on the nodes: the trapezoidal means of cos over
    # its half period vanish). Catches the walls reverting to free slip, an axis mix-up in pattern()
    # (a_x, a_y swapped) or a plane that is not mid-depth (sin(πz) ≠ 1 there)
    scene = load_scene("thermal_convection")
    model = scene.build("busse1a", 4, device="cpu", per_cell=1)
    assert model.bc == {"back": "no_slip", "front": "no_slip"} and scene.CASES["busse1a"]["vrms"] == 40.999
    x, y, z = np.meshgrid(*model.grid.coordinates("nodes"), indexing="ij")
    lx, ly, _ = model.grid.extent
    roll = 1.0 - z + 0.3 * np.cos(np.pi * x / lx) * np.sin(np.pi * z)
    model.thermal.temperature.data.assign(roll)
    p = scene.pattern(model)
    assert p["mode_x"] == pytest.approx(0.3, rel=1e-12) and abs(p["mode_y"]) < 1e-12 and p["pattern"] == "roll"
    model.thermal.temperature.data.assign(scene.initial_temperature_3d(x, y, z, model.grid.extent))
    p = scene.pattern(model)
    assert p["mode_x"] == pytest.approx(scene.BUSSE_AMPLITUDE, rel=1e-12) and p["ratio"] == pytest.approx(1.0, rel=1e-12)
    assert p["pattern"] == "bimodal"


def test_volume_nusselt_hand_values():
    # Nu_V = 1 + <v_z T>: still fluid → 1; v_z = 1 on every face with T = z → 1 + trapezoidal mean of z = 1.5
    # (2D and 3D). Catches a missing "1 +", the wrong velocity component, or faces averaged off their layer
    scene = load_scene("thermal_convection")
    for case, cells in (("1a", 6), ("busse1a", 4)):
        model = scene.build(case, cells, device="cpu", per_cell=1)
        z = np.meshgrid(*model.grid.coordinates("nodes"), indexing="ij")[-1]
        model.thermal.temperature.data.assign(z)
        for c in model.velocity.components:
            c.zero_()
        assert scene.volume_nusselt(model) == pytest.approx(1.0, abs=1e-14)
        model.velocity.components[-1].fill_(1.0)
        assert scene.volume_nusselt(model) == pytest.approx(1.5, rel=1e-12)


def test_steady_state_window_ignores_jitter():
    # Nu = 5 ± 1 % alternating (marker jitter) never passes a per-step test, but its 10-step means
    # agree at once: the windowed test stops after 2 windows; a drifting mean does not stop it
    import warp as wp

    class Fake:
        def __init__(self):
            self.grid = type("G", (), {"cell_count": 1})()
            self.counters = {"nusselt": wp.zeros(1, dtype=wp.float64, device="cpu")}
            self.iteration = 0

        def vrms(self):
            return wp.array([4.0], dtype=wp.float64, device="cpu")

    class Sim:
        def __init__(self):
            self.model, self.stop_iteration = Fake(), None

    for window, drift, stops in ((1, 0.0, False), (10, 0.0, True), (10, 1e-3, False)):
        sim, test = Sim(), SteadyState(1e-4, window=window)
        for i in range(40):
            sim.model.iteration = i + 1
            sim.model.counters["nusselt"].fill_(5.0 * (1 + 0.01 * (-1) ** i) * (1 + drift * i))
            test(sim)
        assert test.reached == stops, (window, drift)
        if stops:
            assert sim.stop_iteration == 20 and test.values[0] == pytest.approx(5.0) and test.values[1] == pytest.approx(2.0)


def test_cooling_lithosphere_matches_half_space_cooling(tmp_path):
    # the MIC cycle (markers, subgrid diffusion, increments) reproduces q = k ΔT / sqrt(π κ t) and the
    # erf profile; catches a wall flux or ΔT scaling error in the Nusselt counter and lost increments
    scene = load_scene("cooling_lithosphere")
    # measured: +1.24 % at 50 cells, +0.65 % at 100 (dt = 0.25 Myr)
    s = scene.main(["--cells", "50", "--until", "20", "--dt", "0.25", "--device", "cpu", "--out", str(tmp_path)])
    assert s["steps"] == 80 and abs(s["heat_flow_error"]) < 0.02, s
    assert s["temperature_max_error_relative"] < 0.02, s


def _stop_of(test: SteadyState, nusselt, steps: int, dt: float = 1.0):
    """Feed ``test`` Nu = nusselt(t) at t = dt, 2 dt, ... (v_rms 1) until it stops: (step, t, its Nu mean)."""
    import warp as wp

    model = type("M", (), {})()
    model.grid = type("G", (), {"cell_count": 1})()
    model.counters = {"nusselt": wp.zeros(1, dtype=wp.float64, device="cpu")}
    model.vrms = lambda: wp.array([1.0], dtype=wp.float64, device="cpu")
    sim = type("S", (), {"model": model, "stop_iteration": None})()
    for i in range(steps):
        model.iteration, model.time = i + 1, dt * (i + 1)
        model.counters["nusselt"].fill_(nusselt(model.time))
        test(sim)
        if test.reached:
            return i + 1, model.time, test.values[0]
    return None


def test_steady_state_growing_windows_stop_later_on_a_slow_approach():
    # Nu = 5 (1 + 0.01 exp(−i/50)): fixed 10-step windows call it steady once 10 steps of the decay fit
    # in the tolerance; windows of 30 % of the run see the longer drift and wait (catches fraction ignored)
    def stop_step(**options):
        out = _stop_of(SteadyState(1e-4, **options), lambda t: 5.0 * (1 + 0.01 * math.exp(-(t - 1.0) / 50)), 1000)
        return None if out is None else out[0]

    fixed, growing = stop_step(window=10), stop_step(window=10, fraction=0.3)
    assert fixed is not None and growing is not None and growing > fixed + 50, (fixed, growing)
    with pytest.raises(ValueError, match="fraction"):
        SteadyState(1e-3, window=10, fraction=0.6)


def test_steady_state_span_waits_out_an_overshoot():
    # Nu = 5 (1 + 0.02 (t/τ) e^{1 − t/τ}), τ = 0.3, dt = 1e-3: Nu overshoots by 2 % at t = τ and falls back
    # slowly (Busse 1a's history). 50-step windows (0.05 in time) meet 1e-3 around the overshoot and stop
    # with the +2 % value; windows of span = 0.2 in model time, three of them compared, wait for the decay
    # (stop at t ≈ 2.1, within 1e-3 of 5). Catches span ignored, or a two-window test at a turning point.
    def stop(**options):
        _, t, nu = _stop_of(SteadyState(1e-3, **options), lambda t: 5.0 * (1 + 0.02 * (t / 0.3) * math.exp(1 - t / 0.3)),
                            5000, dt=1e-3)
        return t, nu / 5.0 - 1.0

    t_steps, e_steps = stop(window=50)
    t_span, e_span = stop(window=50, span=0.2)
    assert t_steps < 0.4 and e_steps > 0.015, (t_steps, e_steps)
    assert 1.5 < t_span < 3.0 and abs(e_span) < 1e-3, (t_span, e_span)
    with pytest.raises(ValueError, match="span"):
        SteadyState(1e-3, window=10, span=-1.0)


def test_simulation_until_steady_stops_on_the_steady_state(tmp_path):
    """Simulation(until_steady=...) stops a thermal run once its Nu and v_rms are steady (the reason says so)
    and is refused for a model without temperature. A conductive box at rest (T = 1 − y, Ra below critical
    with no perturbation) is steady from the first step: with windows of 2 steps it stops after 4."""
    grid = wm.Grid(cells=(8, 8), extent=(1.0, 1.0), device="cpu", dtype=np.float64)
    fluid = wm.Material("fluid", density=1.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0,
                        thermal_expansion=1.0, reference_temperature=0.0)
    markers = wm.Markers.fill(grid, per_cell=2, jitter=0.0, seed=0)
    markers.add_field("T", 1.0 - markers.positions.numpy()[:, 1])
    model = wm.Model(grid, markers, wm.Materials([fluid]), gravity=(0.0, -1.0), bc="free_slip", max_dt=1e-3,
                     temperature_bc={"top": 0.0, "bottom": 1.0, "left": "insulating", "right": "insulating"})
    sim = wm.Simulation(model, until_steady=wm.thermal.SteadyState(1e-3, window=2), stop_iteration=50)
    sim.run()
    assert sim.steady.reached and model.iteration == 4, (model.iteration, sim.stop_reason)
    assert sim.stop_reason.startswith("steady")
    plain = wm.Model(grid, wm.Markers.fill(grid, per_cell=2, seed=0), wm.Materials([fluid]), bc="free_slip")
    with pytest.raises(ValueError, match="until_steady needs a model with temperature"):
        wm.Simulation(plain, until_steady=1e-3)


S11 = {"scheme": "backward_euler", "scatter": "debiased", "debias_weight": 1.0, "diffusion_order": 4,
       "correction_from": "previous", "wall_relaxation": True, "buoyancy": "nodes"}


@pytest.mark.parametrize("scatter", ["plain", "debiased", "s11"])
def test_thermal_checkpoint_restarts_bit_for_bit(tmp_path, scatter):
    """A thermal model with a viscosity law checkpoints and continues as the uninterrupted run, bit for
    bit on the CPU: the checkpoint carries temperature_bc, the law (by name and parameters) and the nodal T
    (nodes no marker reaches keep the last T). Catches a restart that rebuilds a model without temperature,
    with another scheme, with a constant viscosity or (``debiased``) with the plain scatter; ``s11``: the session-11
    options (order 4 from the last T¹, which the checkpoint's nodal T must carry, the nodal buoyancy)."""
    options = S11 if scatter == "s11" else {"scheme": "crank_nicolson", "scatter": scatter}

    def build():
        grid = wm.Grid(cells=(8, 8), extent=(1.0, 1.0), device="cpu", dtype=np.float64)
        fluid = wm.Material("fluid", density=1.0, viscosity=wm.FrankKamenetskii(1.0, math.log(10.0)),
                            thermal_conductivity=1.0, heat_capacity=1.0, thermal_expansion=1.0)
        markers = wm.Markers.fill(grid, per_cell=2, jitter=0.5, seed=3)
        x, y = markers.positions.numpy().T
        markers.add_field("T", 1.0 - y + 0.05 * np.cos(np.pi * x) * np.sin(np.pi * y))
        return wm.Model(grid, markers, wm.Materials([fluid]), gravity=(0.0, -1.0e4), bc="free_slip",
                        temperature_bc={"top": 0.0, "bottom": 1.0, "left": "insulating", "right": "insulating"},
                        thermal=options, stokes={"method": "direct"})

    whole = build()
    wm.Simulation(whole, stop_iteration=5, progress=False).run()
    first = build()
    wm.Simulation(first, stop_iteration=3, output_dir=tmp_path / "run", checkpoint_every=3, progress=False).run()
    resumed = wm.Simulation.restart(tmp_path / "run" / "checkpoints", steps=2, progress=False)
    assert resumed.model.temperature_bc == whole.temperature_bc and "temperature" in resumed.model.pipeline
    assert isinstance(resumed.model.materials[0].viscosity, wm.FrankKamenetskii)
    assert resumed.model.thermal.scatter == options["scatter"]
    assert (resumed.model.thermal.buoyancy, resumed.model.thermal.correction_from) == (
        options.get("buoyancy", "markers"), options.get("correction_from", "start"))
    resumed.run()
    model = resumed.model
    assert model.iteration == 5 and model.time == whole.time
    np.testing.assert_array_equal(model.markers.positions.numpy(), whole.markers.positions.numpy())
    np.testing.assert_array_equal(model.markers["T"].numpy(), whole.markers["T"].numpy())
    np.testing.assert_array_equal(model.temperature.numpy(), whole.temperature.numpy())


def test_eulerian_reference_converges_at_order_two_on_blankenbach_1a():
    # benchmarks/thermal.py's marker-free reference (the scene's Stokes operator, backward Euler on the nodes):
    # Blankenbach 1a steady at 8² and 16² has Nu −10.2 % and −2.46 % (measured), order ≈ 2; its volume Nusselt
    # number 1 + ⟨v_y T⟩ agrees with the wall's to the discretisation. Catches a wrong sign of v·∇T, a
    # wall ghost rule, or the buoyancy averaged to the wrong faces (each moves Nu by far more).
    spec = importlib.util.spec_from_file_location("thermal_benchmark", Path(__file__).resolve().parents[1] / "benchmarks" / "thermal.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    errors = []
    for n in (8, 16):
        e = bench.EulerianConvection("1a", n)
        r = e.run(dt=5e-3, tol=1e-5, max_steps=300)
        assert r["steady"], r
        errors.append(r["nusselt"] / 4.884409 - 1.0)
        assert abs(r["nusselt_volume"] / r["nusselt"] - 1.0) < 0.1
    order = math.log2(errors[0] / errors[1])
    assert errors[0] < 0 and errors[1] < 0 and abs(errors[1]) < 0.03, errors
    assert 1.7 < order < 2.4, (errors, order)


def test_blankenbach_2a_scene_takes_the_law_at_the_mean_temperature(device):
    # Blankenbach 2a, η = exp(−γ T), γ = ln 1000, with T = 1 − y on markers of a regular lattice: each viscosity
    # location's marker footprint (±h) is symmetric in y (all but the rows next to the bottom and top walls), so the scene's
    # geometric mean exp(Σ w ln η_m / Σ w) = exp(−γ Σ w T_m / Σ w) is the law at the location, exp(−γ T(x)),
    # to rounding. The harmonic mean (the scene's η before session 7, the model's default) is pulled to the
    # hot, soft markers: γ h = 0.86 across a cell at 8², so it is several % low (measured below). Catches the
    # 2a scene averaging η harmonically or arithmetically, or the law read at other temperatures than the markers'.
    scene = load_scene("thermal_convection")
    assert scene.case_viscosity_average("2a") == "geometric" and scene.case_viscosity_average("1a") == "harmonic"
    gamma = math.log(1000.0)
    errors = {}
    for average in (None, "harmonic"):
        model = scene.build("2a", 8, device=device, jitter=0.0, initial=lambda x, y: 1.0 - y, viscosity_average=average,
                            viscosity_laws_at="markers")  # the marker mean (the scene's 2a default is "nodes")
        model.step()
        worst = 0.0
        for at in ("nodes", "centers"):
            eta = model._viscosity_fields[at].numpy()
            y = model.grid.coordinates(at)[1][None, :]
            rel = np.abs(eta / np.exp(-gamma * (1.0 - y)) - 1.0)
            worst = max(worst, float(rel[:, 1:-1].max()))
        errors[average] = worst
    assert errors[None] < 1e-12, errors
    assert errors["harmonic"] > 0.03, errors
    # since session 10 the scene evaluates 2a's law at the nodes from the grid T (tests/test_thermal_viscosity_nodes.py)
    assert scene.case_viscosity_laws_at("2a") == "nodes" and scene.case_viscosity_laws_at("1a") == "markers"
    assert scene.build("2a", 8, device=device).viscosity_laws_at == "nodes"


def test_scene_case_thermal_options(device):
    """Since session 11 the thermal-convection scene runs 2a's temperature cycle with the debiased T⁰ (w = 1), the
    fourth-order grid diffusion, the wall relaxation and the nodal buoyancy (``case_thermal``), the isoviscous cases with the library's
    cycle; an explicit ``thermal`` (even {}) replaces the case's. Catches the scene ignoring its case options, giving
    them to 1a, or overriding what a caller passes (the probes' variants rely on that)."""
    scene = load_scene("thermal_convection")
    two = scene.build("2a", 8, device=device).thermal
    assert (two.scatter, two.debias_weight, two.solver.diffusion_order, two.wall_relaxation, two.buoyancy) == (
        "debiased", 1.0, 4, True, "nodes")
    assert two.solver.fixed_wall_rows == "one_sided"
    for model in (scene.build("1a", 8, device=device), scene.build("2a", 8, device=device, thermal={})):
        t = model.thermal
        assert (t.scatter, t.solver.diffusion_order, t.wall_relaxation, t.buoyancy) == ("plain", 2, False, "markers")
    assert scene.case_thermal("1a") == {} and scene.case_thermal("2a")["diffusion_order"] == 4
