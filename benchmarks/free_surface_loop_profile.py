"""Where the drunken sailor's FSSA solves spend their extra time (issue 13, session 9c): the loop of
``free_surface.py --part cost-loop`` (examples/drunken_sailor.py, FSSA θ 0.5, dt 10 kyr, multigrid; each step's
solve repeated without FSSA by a plain solver, the order alternating), with process-time timers around the parts
of the solve (the refresh's coarsening, the coarsest dense inverse, the Chebyshev power iterations, the deflation and
edge-block set-ups, the FSSA band marking and translation-mode set-up; the Krylov loop) and wall time per kernel
(warp's CPU invoke). Printed per step, plain against FSSA.

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=$PWD python3 benchmarks/free_surface_loop_profile.py N STEPS   (CPU only)
"""
import os
import sys, time, collections
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import warp as wp
wp.config.quiet = True
import warpmic as wm
import _common
from warpmic.stokes import multigrid as MG, fssa_schur as FS, system as SY, solve as SO
from warp._src import context as C
n = int(sys.argv[1]); steps = int(sys.argv[2])
KYR = 1e3 * 365.25 * 86400
acc = collections.defaultdict(float); cnt = collections.defaultdict(int)
kern = collections.defaultdict(float); kcnt = collections.defaultdict(int)
case = ["none"]; on = [False]; stack = []
def wrap(owner, name, label):
    f = getattr(owner, name)
    def g(*a, **k):
        if not on[0]: return f(*a, **k)
        t = time.process_time(); stack.append(label)
        try: return f(*a, **k)
        finally:
            stack.pop(); acc[(case[0], label)] += time.process_time() - t; cnt[(case[0], label)] += 1
    setattr(owner, name, g)
for owner, name, label in [
    (SO.StokesSolver, "solve", "solve total"), (SO.StokesSolver, "_prepare", "prepare (update, set_fssa, refresh)"),
    (SY.StokesSystem, "update", " system.update"), (SY.StokesSystem, "set_fssa", " set_fssa"),
    (SY.StokesSystem, "update_fssa_band", "  band marking"),
    (MG.MultigridPreconditioner, "refresh", " refresh"),
    (MG, "coarsen_viscosity", "  coarsen viscosity"), (MG, "coarsen_fssa", "  coarsen fssa"),
    (SY.StokesSystem, "_fill_inv_diag", "  inv diag"),
    (MG, "velocity_block", "  coarsest assemble"), (MG, "dense_inverse", "  coarsest dense inverse"),
    (MG.MultigridPreconditioner, "_chebyshev_bounds", "  chebyshev power its"),
    (MG.MultigridPreconditioner, "_schur_scaling", "  schur scaling"),
    (MG.MultigridPreconditioner, "_setup_deflation", "  deflation"),
    (MG, "rigid_body_basis", "  rigid body basis"),
    (MG.MultigridPreconditioner, "_setup_edge_blocks", "  edge blocks"),
    (FS, "refresh_mode", "  fssa mode set-up"),
    (MG, "solve_multigrid", "krylov (solve_multigrid)"),
]:
    wrap(owner, name, label)
orig_invoke = C.invoke
def invoke(kernel, hooks, params, adjoint):
    if not on[0]: return orig_invoke(kernel, hooks, params, adjoint)
    t = time.perf_counter(); r = orig_invoke(kernel, hooks, params, adjoint)
    key = (case[0], "krylov" if "krylov (solve_multigrid)" in stack else "setup", kernel.key)
    kern[key] += time.perf_counter() - t; kcnt[key] += 1
    return r
C.invoke = invoke
scene = _common.load_scene("drunken_sailor")
model = scene.build(n, device="cpu", dt=10 * KYR, fssa=0.5, stokes={"method": "multigrid"})
sim = wm.Simulation(model, stop_iteration=steps + 3, units=wm.Units.geological())
sim.step()
own = model._stokes_solver
plain = wm.StokesSolver(model.grid, gravity=model.gravity, bc=model.bc, method="multigrid", schur_fssa=True)
original = own.solve
its = collections.defaultdict(list); turn = [0]
def solve(viscosity, **kw):
    order = ["plain", "fssa"] if turn[0] % 2 == 0 else ["fssa", "plain"]
    turn[0] += 1
    res = None
    for key in order:
        args = kw if key == "fssa" else {k: v for k, v in kw.items() if k != "fssa"}
        case[0] = key
        s = (original if key == "fssa" else plain.solve)(viscosity, **args)
        case[0] = "none"
        if on[0]: its[key].append(s.iterations)
        if key == "fssa": res = s
    return res
own.solve = solve
sim.step()
on[0] = True
for _ in range(steps):
    sim.step()
on[0] = False
print("its", dict(its), {k: sum(v) for k, v in its.items()})
labels = list(dict.fromkeys(l for (_, l) in acc))
print(f"{'part (s per step)':40s} {'plain':>8s} {'fssa':>8s} {'diff':>8s}")
for l in labels:
    p, f = acc[("plain", l)] / steps, acc[("fssa", l)] / steps
    print(f"{l:40s} {p:8.4f} {f:8.4f} {f-p:+8.4f}   calls {cnt[('plain', l)]} {cnt[('fssa', l)]}")
print("--- kernels (wall s per step, invoke) with |diff| > 1 ms")
keys = set((ph, k) for (_, ph, k) in kern)
rows = []
for ph, k in keys:
    p, f = kern[("plain", ph, k)] / steps, kern[("fssa", ph, k)] / steps
    rows.append((f - p, ph, k, p, f, kcnt[("plain", ph, k)] / steps, kcnt[("fssa", ph, k)] / steps))
for d, ph, k, p, f, cp, cf in sorted(rows, key=lambda r: -abs(r[0])):
    if abs(d) > 1e-3 or p > 5e-3:
        print(f"{ph:7s} {k[:60]:60s} {p:8.4f} {f:8.4f} {d:+8.4f}  launches/step {cp:.0f} {cf:.0f}")
for ph in ("setup", "krylov"):
    p = sum(v for (c, h, k), v in kern.items() if c == "plain" and h == ph) / steps
    f = sum(v for (c, h, k), v in kern.items() if c == "fssa" and h == ph) / steps
    print(f"all kernels {ph}: plain {p:.4f} fssa {f:.4f}")
