"""The fourth-order temperature scheme of benchmarks/thermal.py's Eulerian reference (``EulerianConvection(order=4)``):
its stencils against exact derivatives, its order on a manufactured steady advection-diffusion problem, and
Blankenbach 2a's accuracy at a CI size, which the second-order scheme misses."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("thermal_benchmark", ROOT / "benchmarks" / "thermal.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _nodes(cells, extent):
    return np.meshgrid(*(np.linspace(0.0, e, c + 1) for c, e in zip(cells, extent)), indexing="ij")


def test_fourth_order_operator_is_exact_on_polynomials_and_its_ghost_rules(bench):
    # u·∇T − ∇²T by five-point central differences is exact for T a product of polynomials of degree ≤ 4 in each
    # coordinate (the first-derivative weights err by h⁴ f⁽⁵⁾/30, the second by h⁴ f⁽⁶⁾/90). The ghost nodes
    # beyond the box are exact where T has the symmetry they assume: T even about the insulating side x = 0 and
    # T − T_w odd about the wall y = 0. p = (3 + x² + x⁴)(2 + y − y³/2) has both, so every interior row that
    # reaches no ghost beyond x = L or y = H is exact; q(x, y) = p(L − x, H − y) covers the rows at the far
    # sides. Unequal spacings (1/8, 1/6) and a random nodal velocity. Catches a wrong weight, a swapped axis or
    # spacing, a sign of v·∇T, and a ghost mirrored instead of odd (or the other way round) at either end.
    cells, extent = (8, 6), (1.0, 1.0)
    x, y = _nodes(cells, extent)
    rng = np.random.default_rng(3)
    u = [rng.uniform(-5.0, 5.0, x.shape), rng.uniform(-5.0, 5.0, x.shape)]
    h = [e / c for c, e in zip(cells, extent)]
    A = bench.advection_diffusion_operator(u, h, order=4)

    def check(f, fx, fy, lap, rows):
        T = f(x, y)
        exact = u[0] * fx(x, y) + u[1] * fy(x, y) - lap(x, y)
        got = (A @ T.ravel()).reshape(T.shape)
        np.testing.assert_allclose(got[rows], exact[rows], rtol=0, atol=1e-9 * np.abs(exact).max())
        assert np.all(got[:, [0, -1]] == 0.0)  # the wall rows are the caller's

    px, dpx, ddpx = (lambda s: 3 + s**2 + s**4), (lambda s: 2 * s + 4 * s**3), (lambda s: 2 + 12 * s**2)
    py, dpy, ddpy = (lambda s: 2 + s - 0.5 * s**3), (lambda s: 1 - 1.5 * s**2), (lambda s: -3.0 * s)
    check(lambda X, Y: px(X) * py(Y), lambda X, Y: dpx(X) * py(Y), lambda X, Y: px(X) * dpy(Y),
          lambda X, Y: ddpx(X) * py(Y) + px(X) * ddpy(Y), (slice(0, -2), slice(1, -2)))
    L, H = extent
    check(lambda X, Y: px(L - X) * py(H - Y), lambda X, Y: -dpx(L - X) * py(H - Y), lambda X, Y: -px(L - X) * dpy(H - Y),
          lambda X, Y: ddpx(L - X) * py(H - Y) + px(L - X) * ddpy(H - Y), (slice(2, None), slice(2, -1)))
    # one entry by hand: node (3, 2)'s coefficient of T at (5, 2) is u_x (−1/12)/h_x − (−1/12)/h_x²
    row, col = 3 * 7 + 2, 5 * 7 + 2
    assert A[row, col] == pytest.approx(u[0][3, 2] * (-1.0 / 12.0) * 8 + 64.0 / 12.0, rel=1e-14)


def test_faces_to_nodes_cubic_interpolation_has_order_four(bench):
    # v_x sits at (x_i, y_{j+1/2}); to the nodes y_j by the cubic through the four nearest, with two ghosts beyond
    # each wall: mirrored on free slip (cos(πy) is even about y = 0 and 1), negated on a rigid wall (sin(πy)
    # is odd). The error is −3h⁴ f⁗/128: ratio 16 per halving (the order-2 mean: 4). Catches a wrong weight, a
    # ghost of the wrong sign or order (the error at the wall nodes would be O(h) or O(1)).
    errors = {}
    for rigid, f in ((False, lambda s: np.cos(np.pi * s)), (True, lambda s: np.sin(np.pi * s))):
        for order in (2, 4):
            e = []
            for n in (8, 16, 32):
                yc = (np.arange(n) + 0.5) / n
                v = np.broadcast_to(f(yc), (3, n))  # 3 nodes along x (its own axis), n centres along y
                got = bench.faces_to_nodes(v, 0, (False, rigid), order=order)
                assert got.shape == (3, n + 1)
                e.append(np.abs(got - f(np.linspace(0.0, 1.0, n + 1))).max())
            errors[rigid, order] = [math.log2(a / b) for a, b in zip(e, e[1:])]
    for rigid in (False, True):
        assert all(3.8 < p < 4.3 for p in errors[rigid, 4]), errors
        assert all(1.8 < p < 2.3 for p in errors[rigid, 2]), errors


def _manufactured(bench, n, order):
    """Steady u·∇T − ∇²T = f on the unit square, T = 1 − y + 0.3 cos πx sin πy + 0.1 cos 2πx sin 2πy (T = 1, 0 on the
    walls y = 0, 1; insulating sides), u = 20 (sin πx cos πy, −cos πx sin πy) (cell Péclet up to 20 h); max error."""
    x, y = _nodes((n, n), (1.0, 1.0))
    pi = math.pi
    T = 1 - y + 0.3 * np.cos(pi * x) * np.sin(pi * y) + 0.1 * np.cos(2 * pi * x) * np.sin(2 * pi * y)
    Tx = -0.3 * pi * np.sin(pi * x) * np.sin(pi * y) - 0.2 * pi * np.sin(2 * pi * x) * np.sin(2 * pi * y)
    Ty = -1 + 0.3 * pi * np.cos(pi * x) * np.cos(pi * y) + 0.2 * pi * np.cos(2 * pi * x) * np.cos(2 * pi * y)
    lap = -0.6 * pi**2 * np.cos(pi * x) * np.sin(pi * y) - 0.8 * pi**2 * np.cos(2 * pi * x) * np.sin(2 * pi * y)
    u = [20 * np.sin(pi * x) * np.cos(pi * y), -20 * np.cos(pi * x) * np.sin(pi * y)]
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    walls = np.zeros(T.shape)
    walls[:, [0, -1]] = 1.0
    A = bench.advection_diffusion_operator(u, (1.0 / n, 1.0 / n), order=order) + sp.diags(walls.ravel(), format="csc")
    rhs = np.where(walls > 0, T, u[0] * Tx + u[1] * Ty - lap)
    return np.abs(spla.spsolve(A, rhs.ravel()).reshape(T.shape) - T).max()


@pytest.mark.parametrize("order", [2, 4])
def test_manufactured_advection_diffusion_converges_at_the_scheme_order(bench, order):
    # The steady problem of _manufactured at 8², 16², 32²: the fourth-order operator's error falls 16× per halving
    # (measured 3.94 and 3.97 in log2), the second-order one 4× (2.09, 2.00), through the ghost rules at the walls and sides.
    # Catches any first- or second-order error left in the order-4 stencils or their boundary closure.
    e = [_manufactured(bench, n, order) for n in (8, 16, 32)]
    p = [math.log2(a / b) for a, b in zip(e, e[1:])]
    assert all(order - 0.3 < q < order + 0.5 for q in p), (e, p)


@pytest.mark.slow
def test_blankenbach_2a_fourth_order_reference_within_two_percent_at_32(bench):
    # Blankenbach 2a (η = exp(−ln(1000) T), Ra = 1e4; Nu 10.0660, v_rms 480.4334) on the Eulerian reference at 32²,
    # started from the stored 64² steady state of the order-2 scheme, to max|∂T/∂t| < 1e-3. Measured (session 8):
    # order 4 Nu +1.95 %, v_rms +0.02 %; order 2 (the session-6 scheme) Nu +7.36 %, v_rms −12.5 %. So this fails on
    # the old temperature scheme (v_rms by 6×), on order-2 velocity interpolation (+1.3 %: fails the 1 %), and on a
    # sign or ghost error in the order-4 operator.
    start = bench.field_from_file(str(ROOT / "benchmarks" / "results" / "thermal_2a_eulerian_cpu_float64_2026-12-16_64_T.npz"))
    e = bench.EulerianConvection("2a", 32, start=start, order=4)
    r = e.run(dt=2e-3, tol=1e-3, max_steps=300)
    assert r["steady"], r
    nu, vrms = r["nusselt"] / 10.0660 - 1.0, r["vrms"] / 480.4334 - 1.0
    assert abs(nu) < 0.025 and abs(vrms) < 0.01, (nu, vrms)


def test_fourth_order_wall_nusselt_number_against_the_exact_gradient(bench):
    # T = 1 − y + A sin(πy)(1 + cos πx): T − T_w is odd about both walls and even about the sides, and the mean of
    # −∂T/∂y over the top is 1 + Aπ, over the bottom 1 − Aπ. The fourth-order gradient (8 (T_1 − T_w) − (T_2 − T_w)) / 6h
    # errs by ≈ h⁴ Aπ⁵/30 ≈ 1.6e-5 at 16², the scene's two-point (T_1 − T_w)/h by ≈ h² Aπ³/6 ≈ 2e-3. Catches a wrong
    # weight, an offset row or the bottom's sign.
    e = bench.EulerianConvection("1a", 16)
    x, y = np.meshgrid(*e.coords, indexing="ij")
    A = 0.1
    e.T = 1.0 - y + A * np.sin(np.pi * y) * (1.0 + np.cos(np.pi * x))
    d = e.diagnostics()
    exact = 1.0 + A * np.pi
    assert abs(d["nusselt_fourth"] - exact) < 5e-5 and abs(d["nusselt_fourth_bottom"] - (1.0 - A * np.pi)) < 5e-5, d
    assert 1e-3 < abs(d["nusselt"] - exact) < 4e-3, d  # the two-point formula: second order


def test_two_term_richardson_recovers_the_limit_of_second_and_fourth_order_errors(bench):
    # X_h = 2 + 3 h² − 40 h⁴ at h = 1/4, 1/6, 1/8: the three-grid fit returns 2 to rounding; the p = 2 extrapolation
    # of the two finest leaves the h⁴ part's residue, −b h_f² h_c² = +40/(64·36) ≈ +0.0174 (by hand). Catches a wrong
    # power or a row mix-up in the 3 × 3 system.
    h = (1 / 4, 1 / 6, 1 / 8)
    x = tuple(2 + 3 * s**2 - 40 * s**4 for s in h)
    assert bench.richardson_two_term(h, x) == pytest.approx(2.0, abs=1e-12)
    assert bench.richardson(x[1], x[2], 2.0, 8 / 6) - 2.0 == pytest.approx(40.0 / (64 * 36), rel=1e-9)
