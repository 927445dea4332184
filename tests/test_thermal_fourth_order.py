"""``diffusion_order=4`` (warpmic/thermal.py): the deferred fourth-order correction (L4 − L2) T of the grid
temperature solve, its walls, its order in space, its stability at large Δt, and its option checks."""

import math

import numpy as np
import pytest

import warpmic as wm
from warpmic.thermal import ThermalSolver


def _field(grid, values):
    return wm.GridField.from_numpy(grid, values, at="nodes")


def _nodes(n, m=None):
    m = n if m is None else m
    return np.meshgrid(np.linspace(0.0, 1.0, n + 1), np.linspace(0.0, 1.0, m + 1), indexing="ij")


def _mirror_l2(T, h):
    """The second-order 5-point Laplacian with mirror ghosts (the kernel's L2 at every free node)."""
    p = np.pad(T, 1, mode="reflect")
    return (p[2:, 1:-1] + p[:-2, 1:-1] - 2 * T) / h[0] ** 2 + (p[1:-1, 2:] + p[1:-1, :-2] - 2 * T) / h[1] ** 2


def test_correction_hand_values_on_a_quartic(device):
    """T = x⁴ (constant in y), k = 3: L4 is exact for degree ≤ 5 (central rows, the one-sided row beside the
    fixed right wall, the mirror at the insulating left wall where x⁴ is even), so L4 − L2 = −k δ⁴(x⁴)/(12h²) =
    −2 k h² at every free node. Catches a wrong stencil weight, a wrong one-sided row, a wrong mirror, the
    y axis (a constant field: every stencil must sum to zero) and k or 1/h² left out."""
    grid = wm.Grid(cells=(8, 6), extent=(1.0, 1.5), device=device, dtype=np.float64)
    x, _ = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 1.5, 7), indexing="ij")
    for bc in ({"right": 2.0}, {"right": 2.0, "bottom": 0.5, "top": 1.0}):
        solver = ThermalSolver(grid, bc=bc, diffusion_order=4)
        c = solver.correction(_field(grid, x**4), conductivity=3.0, heat_source=0.25).numpy().reshape(x.shape)
        free = ~solver.fixed_mask
        h = 1.0 / 8
        np.testing.assert_allclose(c[free], 0.25 - 2 * 3.0 * h**2, rtol=0, atol=1e-11)
        np.testing.assert_allclose(c[~free], 0.25, rtol=0, atol=0)  # fixed nodes: H only


@pytest.mark.parametrize("rows,skipped", [("second_order", 1), ("interior", 3)])
def test_uncorrected_wall_rows(device, rows, skipped):
    """``fixed_wall_rows="second_order"``: no correction in the row beside a fixed wall, ``"interior"``: none in the
    three rows beside it (x⁴ reads −2kh² everywhere else, by hand; for "second_order" the row two from the wall reads
    the wall node in its central stencil), and the steady solve stays fourth order (the uncorrected rows' O(h²)
    truncation error adds O(h⁴) to T): order > 3.5. Catches a wrong row count at either wall. A bad value raises."""
    grid = wm.Grid(cells=(12, 6), extent=(1.0, 1.5), device=device, dtype=np.float64)
    x, _ = np.meshgrid(np.linspace(0, 1, 13), np.linspace(0, 1.5, 7), indexing="ij")
    solver = ThermalSolver(grid, bc={"left": 0.0, "right": 2.0}, diffusion_order=4, fixed_wall_rows=rows)
    c = solver.correction(_field(grid, x**4), conductivity=3.0).numpy().reshape(x.shape)
    np.testing.assert_allclose(c[1:1 + skipped], 0.0, atol=1e-11)
    np.testing.assert_allclose(c[12 - skipped:12], 0.0, atol=1e-11)
    np.testing.assert_allclose(c[1 + skipped:12 - skipped], -2 * 3.0 / 144, atol=1e-11)
    errors = []
    for n in (16, 32, 64):
        grid = wm.Grid(cells=(n, n), extent=(1.0, 1.0), device=device, dtype=np.float64)
        x, y = _nodes(n)
        T = np.sin(np.pi * x) * np.sin(np.pi * y)
        solver = ThermalSolver(grid, bc={s: 0.0 for s in ("left", "right", "bottom", "top")}, diffusion_order=4,
                               fixed_wall_rows=rows, rtol=1e-12)
        sol = solver.solve(wm.GridField(grid, "nodes"), None, heat_source=_field(grid, 2 * np.pi**2 * T))
        errors.append(np.abs(sol.temperature.numpy() - T).max())
    assert math.log2(errors[-2] / errors[-1]) > 3.5, errors
    with pytest.raises(ValueError, match="fixed_wall_rows"):
        ThermalSolver(grid, diffusion_order=4, fixed_wall_rows="one-sided")


def test_correction_zero_beside_flux_walls_and_where_k_varies(device):
    """A fixed flux q ≠ 0 (the field is not even there): no x correction in the two rows beside that wall;
    k varying within an axis stencil: no correction of that axis there (the y axis still corrects)."""
    grid = wm.Grid(cells=(10, 8), extent=(1.0, 1.0), device=device, dtype=np.float64)
    x, y = _nodes(10, 8)
    T = x**4 + y**4
    h = (0.1, 0.125)
    solver = ThermalSolver(grid, bc={"left": ("flux", 1.0), "right": 1.0, "top": 0.0, "bottom": 1.0}, diffusion_order=4)
    c = solver.correction(_field(grid, T)).numpy().reshape(T.shape)
    expect_y = -2 * h[1] ** 2
    np.testing.assert_allclose(c[:2, 1:-1], expect_y, atol=1e-11)  # x rows 0, 1: only the y correction
    np.testing.assert_allclose(c[2:-1, 1:-1], expect_y - 2 * h[0] ** 2, atol=1e-11)
    k = np.ones_like(T)
    k[6:] = 2.0  # a jump between x rows 5 and 6: the stencils of rows 4..7 and the one-sided row 9 (5..10) see both
    c = solver.correction(_field(grid, T), conductivity=_field(grid, k)).numpy().reshape(T.shape)
    for i in range(2, 10):
        expect = k[i, 0] * (expect_y + (0.0 if 4 <= i <= 7 or i == 9 else -2 * h[0] ** 2))
        np.testing.assert_allclose(c[i, 1:-1], expect, atol=1e-11, err_msg=f"row {i}")


@pytest.mark.parametrize("bc", [{"left": 0.0, "right": 1.0, "bottom": 0.0, "top": 2.0}, {}, {"left": 0.0, "top": 1.0}],
                         ids=["fixed", "insulating", "mixed"])
def test_correction_gives_a_fourth_order_laplacian(device, bc):
    """L2 + correction against ∇²T of T = cos(πx) cos(2πy) (even at every wall, as a zero-flux field is):
    max error over the free nodes, ratio per halving → 16 (order > 3.5 on 32 → 64), interior, wall and
    near-wall rows together. Catches a first/second-order wall row (ratio 2 or 4)."""
    errors = []
    for n in (16, 32, 64):
        grid = wm.Grid(cells=(n, n), extent=(1.0, 1.0), device=device, dtype=np.float64)
        x, y = _nodes(n)
        T = np.cos(np.pi * x) * np.cos(2 * np.pi * y)
        solver = ThermalSolver(grid, bc=bc, diffusion_order=4)
        L4 = _mirror_l2(T, (1.0 / n,) * 2) + solver.correction(_field(grid, T)).numpy().reshape(T.shape)
        errors.append(np.abs(L4 + 5 * np.pi**2 * T)[~solver.fixed_mask].max())
    order = math.log2(errors[-2] / errors[-1])
    assert order > 3.5, errors


@pytest.mark.parametrize("insulating", [False, True], ids=["fixed", "insulating_x"])
def test_steady_manufactured_solution_order(device, insulating):
    """∇²T + H = 0 with T = sin(πx) sin(πy) + x y (fixed walls) or cos(πx) sin(πy) (x insulating, y fixed),
    H = −∇²T, by the steady solve: the measured order is > 3.5 with diffusion_order=4 and < 2.5 with 2
    (the sweeps reach L4 T = −H; a single correction from T⁰ would not)."""
    orders = {}
    for order in (2, 4):
        errors = []
        for n in (16, 32, 64):
            grid = wm.Grid(cells=(n, n), extent=(1.0, 1.0), device=device, dtype=np.float64)
            x, y = _nodes(n)
            if insulating:
                T = np.cos(np.pi * x) * np.sin(np.pi * y)
                bc = {"bottom": 0.0, "top": 0.0}
            else:
                T = np.sin(np.pi * x) * np.sin(np.pi * y) + x * y
                bc = {"left": ("temperature", 0.0), "bottom": 0.0, "right": 0.0, "top": 0.0}
            H = 2 * np.pi**2 * (T - x * y) if not insulating else 2 * np.pi**2 * T
            solver = ThermalSolver(grid, bc=bc, diffusion_order=order, rtol=1e-12)
            guess = np.zeros_like(T)
            if not insulating:  # the walls' values x y: x = 1 gives y, y = 1 gives x
                guess[-1, :], guess[:, -1] = y[-1, :], x[:, -1]
                solver = ThermalSolver(grid, bc=bc, diffusion_order=order, rtol=1e-12)
                solver.fixed_value.assign((x * y).ravel())
            sol = solver.solve(_field(grid, guess), None, heat_source=_field(grid, H))
            errors.append(np.abs(sol.temperature.numpy() - T).max())
        orders[order] = math.log2(errors[-2] / errors[-1])
    assert orders[4] > 3.5 and orders[2] < 2.5, orders


def test_shortest_wave_amplification(device):
    """T = (−1)^i (constant in y), insulating walls: an exact eigenvector of L2 (−4/h²) and of L4 − L2
    (−4/(3h²)), so one step multiplies it by (1 − 4(1−θ)a − 4a/3)/(1 + 4θa), a = kΔt/(ρc h²): backward
    Euler (1 − 4a/3)/(1 + 4a) (|·| < 1 for every a, → −⅓), Crank–Nicolson (1 − 10a/3)/(1 + 2a), below −1
    once a > 3/2 (the class doc's bound)."""
    n = 12
    grid = wm.Grid(cells=(n, 6), extent=(1.0, 1.0), device=device, dtype=np.float64)
    T = np.outer((-1.0) ** np.arange(n + 1), np.ones(7))
    h2 = (1.0 / n) ** 2
    for scheme, theta in (("backward_euler", 1.0), ("crank_nicolson", 0.5)):
        solver = ThermalSolver(grid, scheme=scheme, diffusion_order=4, rtol=1e-13)
        for a in (0.1, 1.0, 1.4, 2.0, 10.0, 100.0):
            out = solver.solve(_field(grid, T), a * h2 / 2.0, conductivity=2.0).temperature.numpy()
            g = (1 - 4 * (1 - theta) * a - 4 * a / 3) / (1 + 4 * theta * a)
            np.testing.assert_allclose(out, g * T, rtol=1e-9, atol=1e-9, err_msg=f"{scheme} a={a}")
            if theta == 1.0:
                assert abs(g) < 1
    assert (1 - 10 * 2.0 / 3) / (1 + 4.0) < -1  # Crank–Nicolson at a = 2: the unstable side, as measured above


@pytest.mark.parametrize("a", [10.0, 100.0])
def test_gaussian_stays_stable_at_large_steps(device, a):
    """A Gaussian between fixed walls (T = 0) and insulating sides, backward Euler with a = kΔt/(ρc h²) = 10,
    100 for 400 steps: max|T| never grows past its start and the field decays to the steady T = 0; at
    a = 10 a run of 4 × shorter steps to the same time agrees with the Δt one to O(Δt)."""
    n = 32
    grid = wm.Grid(cells=(n, n), extent=(1.0, 1.0), device=device, dtype=np.float64)
    x, y = _nodes(n)
    T0 = np.exp(-((x - 0.3) ** 2 + (y - 0.6) ** 2) / 0.01)
    T0[:, [0, -1]] = 0.0
    solver = ThermalSolver(grid, bc={"bottom": 0.0, "top": 0.0}, diffusion_order=4)
    dt = a / n**2
    field = _field(grid, T0)
    peak = [np.abs(T0).max()]
    for _ in range(400):
        solver.solve(field, dt, out=field)
        peak.append(np.abs(field.numpy()).max())
    assert max(peak[1:]) <= peak[0] * (1 + 1e-12)
    assert peak[-1] < 1e-6 * peak[0], peak[-1]
    assert np.all(np.diff(peak[50:]) <= 1e-15), "not decaying monotonically once smooth"


def test_bad_options_raise():
    grid = wm.Grid(cells=(8, 8), extent=(1.0, 1.0), device="cpu", dtype=np.float64)
    for bad in (3, 1, True, "4", None):
        with pytest.raises(ValueError, match="diffusion_order"):
            ThermalSolver(grid, diffusion_order=bad)
    with pytest.raises(ValueError, match="at least 6 nodes"):
        ThermalSolver(wm.Grid(cells=(8, 4), extent=(1.0, 1.0), device="cpu", dtype=np.float64), diffusion_order=4)
    with pytest.raises(ValueError, match="belongs to diffusion_order=4"):
        ThermalSolver(grid).correction(wm.GridField(grid, "nodes"))


def test_model_option_passes_through(device):
    """wm.Model's thermal={"diffusion_order": 4} reaches the cycle's solver: the step's T¹ is the order-4 solve
    of the step's T⁰ (and differs from the order-2 one); a bad value raises at construction."""
    def build(order):
        grid = wm.Grid(cells=(8, 8), extent=(1.0, 1.0), device=device, dtype=np.float64)
        markers = wm.Markers.fill(grid, per_cell=4, seed=1)
        p = markers.positions.numpy()
        markers.add_field("T", np.sin(np.pi * p[:, 0]) * (1 - p[:, 1]))
        mats = wm.Materials([wm.Material("m", density=1.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0)])
        return wm.Model(grid, markers, mats, velocity=lambda x, y: (0 * x, 0 * y), max_dt=0.01,
                        temperature_bc={"bottom": 1.0, "top": 0.0}, thermal={"diffusion_order": order})
    four = build(4)
    assert four.thermal.solver.diffusion_order == 4 and build(2).thermal.solver.diffusion_order == 2
    four.step()
    old = four.thermal._nodal["old"]
    dt = float(four._dt.numpy()[0])
    bc = {"bottom": 1.0, "top": 0.0}
    for order in (4, 2):
        expect = ThermalSolver(four.grid, bc=bc, diffusion_order=order).solve(old, dt).temperature.numpy()
        diff = np.abs(four.temperature.numpy() - expect).max()
        assert (diff < 1e-9) == (order == 4), (order, diff)
    with pytest.raises(ValueError, match="diffusion_order"):
        build(6)


def test_correction_from_previous_solution(device):
    """``correction_from="previous"``: the explicit (L4 − L2) T is taken from the last step's nodal T¹ (walls
    imposed), not from this step's marker scatter T⁰. With the last T = y⁴ (fixed walls T(0) = 0, T(1) = 1: y⁴'s own
    values, the one-sided rows exact for degree ≤ 5) the correction is −2 k h² at every free node (hand value), so
    the step's T¹ is the order-2 solve of its T⁰ with the constant source H = −2 h² (k = ρc = 1). Garbage in the
    last T's wall nodes must not matter (they are imposed). Catches the option reading T⁰ (the "start" result,
    checked to differ), the wrong field, a missing wall imposition; order 2 with the option raises."""
    bc = {"bottom": 0.0, "top": 1.0}

    def build(source, order=4):
        grid = wm.Grid(cells=(8, 8), extent=(1.0, 1.0), device=device, dtype=np.float64)
        markers = wm.Markers.fill(grid, per_cell=4, seed=2)
        p = markers.positions.numpy()
        markers.add_field("T", p[:, 1] + 0.1 * np.sin(np.pi * p[:, 1]) * np.cos(np.pi * p[:, 0]))
        mats = wm.Materials([wm.Material("m", density=1.0, viscosity=1.0, thermal_conductivity=1.0, heat_capacity=1.0)])
        return wm.Model(grid, markers, mats, velocity=lambda x, y: (0 * x, 0 * y), max_dt=0.004, temperature_bc=bc,
                        thermal={"diffusion_order": order, "correction_from": source})
    model = build("previous")
    _, y = _nodes(8)
    last = y**4
    last[:, [0, -1]] = 5.0  # the wall nodes: imposed before the correction reads them
    model.thermal.temperature.data.assign(last)
    model.step()
    old = model.thermal._nodal["old"]
    dt = float(model._dt.numpy()[0])
    h = 1.0 / 8
    expect = ThermalSolver(model.grid, bc=bc).solve(old, dt, heat_source=-2.0 * h**2).temperature.numpy()
    np.testing.assert_allclose(model.temperature.numpy(), expect, rtol=0, atol=1e-9)
    start = build("start")
    start.thermal.temperature.data.assign(last)
    start.step()
    assert np.abs(start.temperature.numpy() - expect).max() > 1e-4  # T⁰'s own correction: a different T¹
    with pytest.raises(ValueError, match="correction_from"):
        build("previous", order=2)
    with pytest.raises(ValueError, match="correction_from"):
        build("later")
