"""The temperature cycle's debiased marker → node scatter (``scatter="debiased"``, warpmic/thermal.py):

    T⁰ = S + w (S − R S),   S = S(T_m) with the wall temperatures imposed,  R = S∘I (nodes → markers → nodes)

checked against hand values on a regular marker lattice and against a numpy implementation of S and I on
jittered markers, and through wm.Model (the option, its counter, bad values); and the subgrid step with and
without ``wall_relaxation`` against numpy."""

import numpy as np
import pytest

import warpmic as wm
from warpmic.thermal import TemperatureCycle

CELLS = 8
H = 1.0 / CELLS
# the tent moment Σw d²/Σw of 4 markers a cell on the symmetric lattice (offsets ±h/8, ±3h/8, ... from a node,
# weights 7/8, 5/8, ...): 2 (7/8·1/64 + 5/8·9/64 + 3/8·25/64 + 1/8·49/64) / 4 = 0.171875 (in h²), so the plain
# scatter of a field that is quadratic in y reads S(q) = q + ½ · 0.171875 h² q''
HALF_MOMENT = 0.5 * 0.171875 * H**2


def quadratic(y, curvature):
    """1 − y + (c/2) y (1 − y): the walls' 1 (bottom) and 0 (top), q'' = −c."""
    return 1.0 - y + 0.5 * curvature * y * (1.0 - y)


def cycle(device, positions_jitter, *, scatter="debiased", weight=0.5, curvature=8.0, two_materials=False, seed=0,
          **options):
    grid = wm.Grid(cells=(CELLS, CELLS), extent=(1.0, 1.0), device=device, dtype=np.float64)
    markers = wm.Markers.fill(grid, per_cell=4, jitter=positions_jitter, seed=seed)
    x, y = markers.positions.numpy().T
    markers.add_field("T", quadratic(y, curvature) + 0.05 * np.cos(3.0 * np.pi * x) * (positions_jitter > 0))
    fluids = [wm.Material("a", density=1.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0)]
    if two_materials:
        fluids.append(wm.Material("b", density=3.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0))
        markers.set_material(np.random.default_rng(seed).integers(0, 2, markers.count))
    return TemperatureCycle(grid, markers, wm.Materials(fluids), bc={"top": 0.0, "bottom": 1.0}, scatter=scatter,
                            debias_weight=weight, **options)


def start(c):
    return c.start(wm.GridField(c.grid, "nodes")).numpy()


@pytest.mark.parametrize("curvature", [0.0, 8.0])
@pytest.mark.parametrize("weight", [0.0, 0.5, 1.0])
def test_hand_values_on_the_symmetric_lattice(device, weight, curvature):
    # T_m = q(y) on the symmetric lattice. Plain: S(q) = q + c at the free nodes, c = ½ M q'' (M the tent moment
    # 0.171875 h²), and the round trip adds as much again (the bilinear gather's ½ d (h − d) q'' has the same tent
    # moment): R S = S + 2c two rows or more from a fixed wall. So T⁰ = q + (1 − 2w) c there: exact for w = ½,
    # −c for w = 1, plain's +c for w = 0; a linear field (q'' = 0) is read exactly by all. Catches a wrong sign or
    # weight of the correction, R applied without the wall values, a correction at the fixed nodes.
    c = cycle(device, 0.0, weight=weight, curvature=curvature)
    t0 = start(c)
    y = np.linspace(0.0, 1.0, CELLS + 1)
    q = np.broadcast_to(quadratic(y, curvature), t0.shape)
    offset = -curvature * HALF_MOMENT  # c = ½ M q'', q'' = −curvature
    np.testing.assert_allclose(t0[:, 2:-2], q[:, 2:-2] + (1.0 - 2.0 * weight) * offset, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(t0[:, [0, -1]], np.broadcast_to([1.0, 0.0], (CELLS + 1, 2)))
    plain = start(cycle(device, 0.0, scatter="plain", curvature=curvature))
    np.testing.assert_allclose(plain[:, 1:-1], q[:, 1:-1] + offset, rtol=0, atol=1e-13)
    if weight == 0.0:  # w = 0 is the plain scatter, bit for bit
        np.testing.assert_array_equal(t0, plain)
    largest = float(c.counters["scatter_correction"].numpy()[0])
    assert largest == pytest.approx(np.abs(t0 - plain).max(), abs=1e-15)


def tent_weights(positions, grid):
    """(markers, nodes) bilinear tent weights: the scatter's weights and the gather's interpolation alike."""
    n = CELLS + 1
    f = positions / H
    wx = np.clip(1.0 - np.abs(f[:, :1] - np.arange(n)[None, :]), 0.0, None)
    wy = np.clip(1.0 - np.abs(f[:, 1:] - np.arange(n)[None, :]), 0.0, None)
    return (wx[:, :, None] * wy[:, None, :]).reshape(len(positions), n * n)


@pytest.mark.parametrize("two_materials", [False, True], ids=["uniform", "rhocp_weighted"])
def test_matches_numpy_on_jittered_markers(device, two_materials):
    # the whole field against an independent numpy S (ρc-weighted where ρc varies) and I on jittered markers
    # with x-structure: catches the gather or the scatter at the wrong positions, an unweighted round trip in a
    # two-material box, the correction left out at the side walls' nodes
    c = cycle(device, 0.5, two_materials=two_materials, seed=4)
    t0 = start(c)
    markers = c.markers
    W = tent_weights(markers.positions.numpy(), c.grid)
    rhocp = np.array([1.0, 3.0])[markers.material.numpy()]
    scatter = lambda v: (W.T @ (rhocp * v)) / (W.T @ rhocp)  # noqa: E731
    s = scatter(markers["T"].numpy()).reshape(CELLS + 1, CELLS + 1)
    s[:, 0], s[:, -1] = 1.0, 0.0
    expected = s + 0.5 * (s - scatter(W @ s.ravel()).reshape(s.shape))
    expected[:, 0], expected[:, -1] = 1.0, 0.0
    np.testing.assert_allclose(t0, expected, rtol=0, atol=1e-13)
    assert np.abs(expected - s).max() > 1e-3  # the test is not blind: the correction is not small here


def test_model_option_counter_and_bad_values(device):
    grid = wm.Grid(cells=(8, 8), extent=(1.0, 1.0), device=device, dtype=np.float64)
    fluid = wm.Material("fluid", density=1.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0,
                        thermal_expansion=1.0)

    def model(**thermal):
        markers = wm.Markers.fill(grid, per_cell=3, seed=1)
        x, y = markers.positions.numpy().T
        markers.add_field("T", 1.0 - y + 0.1 * np.cos(np.pi * x) * np.sin(np.pi * y))
        return wm.Model(grid, markers, wm.Materials([fluid]), gravity=(0.0, -1e4), bc="free_slip",
                        temperature_bc={"top": 0.0, "bottom": 1.0}, thermal=thermal, stokes={"method": "direct"})

    plain, debiased = model(), model(scatter="debiased")
    assert plain.pipeline == debiased.pipeline and "scatter_correction" not in plain.counters
    plain.step()
    debiased.step()
    largest = float(debiased.counters["scatter_correction"].numpy()[0])
    assert 1e-4 < largest < 0.1  # a curved field: some correction, O(h² T'')
    assert not np.array_equal(plain.temperature.numpy(), debiased.temperature.numpy())
    with pytest.raises(ValueError, match="unknown temperature scatter 'sharp'"):
        model(scatter="sharp")
    with pytest.raises(ValueError, match="debias_weight must be in"):
        model(scatter="debiased", debias_weight=1.5)
    with pytest.raises(ValueError, match="wall_relaxation must be True or False"):
        model(wall_relaxation="yes")


@pytest.mark.parametrize("wall_relaxation", [False, True])
def test_subgrid_step_and_the_wall_relaxation_against_numpy(device, wall_relaxation):
    # one cycle on jittered markers at rest, against numpy (Gerya eqs. 10.16-10.20): T⁰ = S(T_m) with the walls
    # imposed, δ_m = (I(T⁰) − T_m)(1 − exp(−d Δt k Σ 2/h² / ρc)), δ_n = S(δ_m), T_m += δ_m + I(T¹ − T⁰ − δ_n).
    # wall_relaxation=True takes δ_n = 0 at the fixed-temperature nodes: the markers beside a wall keep their
    # relaxation toward its temperature (without it the wall node's −δ_n gives most of it back). Catches the
    # option changing the default path, or acting at other nodes than the fixed ones.
    c = cycle(device, 0.5, scatter="plain", seed=2, wall_relaxation=wall_relaxation)
    markers = c.markers
    t_m = markers["T"].numpy().copy()
    W = tent_weights(markers.positions.numpy(), c.grid)
    scatter = lambda v: (W.T @ v) / W.sum(axis=0)  # noqa: E731
    fixed = np.zeros((CELLS + 1, CELLS + 1), dtype=bool)
    fixed[:, [0, -1]] = True
    t0 = scatter(t_m).reshape(fixed.shape)
    t0[:, 0], t0[:, -1] = 1.0, 0.0
    dt = 2e-3
    c.step(dt)
    t1 = c.temperature.numpy()
    delta = (W @ t0.ravel() - t_m) * (1.0 - np.exp(-dt * 2.0 * 2.0 * CELLS**2))
    delta_n = scatter(delta).reshape(fixed.shape)
    kept = np.where(fixed, 0.0, delta_n)
    expected = {False: t_m + delta + W @ (t1 - t0 - delta_n).ravel(), True: t_m + delta + W @ (t1 - t0 - kept).ravel()}
    np.testing.assert_allclose(markers["T"].numpy(), expected[wall_relaxation], rtol=0, atol=1e-13)
    assert np.abs(expected[True] - expected[False]).max() > 1e-3  # the two paths differ beside the walls
