"""The FSSA translation mode: a rank-one correction of the lumped Schur scaling (issue 13).

With the free-surface stabilisation the momentum rows carry θΔt g_d (v·∇ρ_d). A rigid translation w
of the whole domain, with the pressure p = −θΔt g_d w ρ, then nearly balances every interior row:
the FSSA term of a uniform vertical velocity is θΔt g_d w ∂ρ_d/∂x_d at the v_d nodes, the pressure
gradient of the cell density

    z(c) = ½ (ρ_d(c) + ρ_d(c + e_d))    (the density between the cell's two faces along gravity)

is the same central difference (ρ_d(n + e_d) − ρ_d(n − e_d)) / 2h_d, and a translation has no viscous
stress; only the walls, which hold the translation, resist it. So the Schur complement
S = C − D A⁻¹ G is small along z, much smaller than the lumped diagonal Ŝ says, and the more so the
larger θΔt: the preconditioned Schur complement Ŝ⁻¹ S has one outlying eigenvalue, 0.069 at 32²
(θ = 0.5, Δt = 10 kyr, drunken-sailor column at a 1e6 contrast), 0.065 at 64², 0.004 at θ = 1,
Δt = 100 kyr, its eigenvector z (the rest of the spectrum, [0.19, 1.5], is that of the solve without
FSSA), and FGMRES stalls a few iterations on it (benchmarks/free_surface.py ``--part schur``).

The correction adds that mode exactly (an additive coarse space of one vector) in the block upper
triangular preconditioner P = [[Â, G], [0, Ŝ]] of :mod:`.multigrid`:

    c = zᵀ r_p,   p̂ = Ŝ⁻¹ r_p + z c / E,   v̂ = Â⁻¹ (r_u − G Ŝ⁻¹ r_p) + u c / E,
    E = zᵀ S z,   u = −A⁻¹ G z,

so the mode's velocity u is the exact response to its pressure, not one more V-cycle's (one V-cycle
on G z alone leaves a residual 6.5 times G z at 32²: it is a force at the surface whose response is
the whole domain's translation). u, and E = (K (u, z))_p · z, are computed at each refresh by
``STEPS`` steps of conjugate gradients preconditioned by the velocity solve (the V-cycle, deflated
where the multigrid deflates; 2 steps: E within 0.6 % at 32²). Measured (``--part schur``): at 32²,
exact A⁻¹ (scipy), the corrected spectrum is that of the solve without FSSA ([0.19, 1.5]) and
FGMRES takes 14 iterations as without FSSA (17-19 with the lumped diagonal alone); E within a factor
of two is enough. With the multigrid the remaining increase at large θΔt is the V-cycle's
(benchmarks/results/README.md, session 8). Off (``schur_fssa=False``), or without FSSA, the
preconditioner is bit for bit the plain one.

Reuse (session 9): the set-up costs ~2 V-cycles (at 128², CPU: 40 ms, 7 % of the solve; one CG step
instead of two costs 1-2 FGMRES iterations at 64²-192², so it stays two). ``refresh(reuse=True)``
(``StokesSolver.solve(reuse_setup=True)``, the Picard solves of a step) keeps z, u and E while θΔt, the
cell density z and the viscosity moved by at most the preconditioner's ``reuse_tolerance`` (relative;
z by its largest change against its largest value, η as the coarsest inverse's check) since they were
computed; they only precondition, so a kept mode changes iterations, never the solution. Without
``reuse`` the mode depends on the current coefficients alone (restarts repeat a run bit for bit).
Option ``schur_fssa="reuse"`` (e.g. a model's ``stokes={"schur_fssa": "reuse"}``) keeps it so across every
refresh, the time steps' too: the kept mode is not checkpointed, so a restarted run then repeats an
uninterrupted one to the solve tolerance, not bit for bit (off by default for that reason).

Coarse set-up (session 9b, the default ``SETUP = "coarse"``): u = −A⁻¹Gz is a smooth, domain-wide response, so
G z is restricted (the V-cycle's restriction) to level ``COARSE_LEVEL`` (1: half the resolution), solved there by
the cycle from that level (the coarsest: its dense inverse), prolonged back, and scaled to its Galerkin amplitude
α = (wᵀb)/(wᵀAw) by one CG step along it (one fine operator application, α on the device); E as before.
Measured (benchmarks/free_surface.py ``--part cost``/``cost-loop``, CPU): at 128² the set-up takes 13 ms
against 36 ms for the two CG steps (1.9 % of the solve), the same iterations (64²-192² cold, 21/22/23), and in
the drunken sailor's time loop, where the solves are short, the set-up's share is largest (results README,
session 9b). From the coarsest level (16²) u loses 1-2 iterations at 128², from level 2 one. u is within 7 %
of the exact one at 32² (level 1), E within 7 %. ``SETUP = "cg"`` restores the CG set-up.
The coarse set-up needs the coarse levels' FSSA term to be that of the fine operator: until session 9b the
coarsest level's dense inverse was assembled without it (the coarse systems' own θ and Δt stayed 0 in
:func:`~.multigrid.coarsen_fssa`), which the warm-started time-loop solves paid for with 2-3 iterations
(the "stall" of session 9a: 104 against 79 plain at 64×76 over 10 steps; 85 with the fix).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .._kernels import multigrid_kernels as MK
from .._kernels.surface_kernels import translation_mode_kernels
from . import _tape as tape

__all__ = ["TranslationMode", "refresh_mode", "applies", "coarse_term", "coarse_term_moved", "STEPS", "SETUP",
           "COARSE_LEVEL", "SMOOTHING"]

STEPS = 2
"""Conjugate-gradient steps (V-cycle preconditioned) for u and E at each refresh, set-up ``"cg"`` (module doc)."""

SETUP = "coarse"
"""How u ≈ −A⁻¹ G z is computed at each refresh: ``"cg"`` (``STEPS`` V-cycle-preconditioned CG steps) or
``"coarse"`` (G z restricted to level ``COARSE_LEVEL``, a V-cycle from there, prolonged back, ``SMOOTHING``
fine Chebyshev steps, u scaled to its Galerkin amplitude; module doc, "Coarse set-up")."""

COARSE_LEVEL = 1
"""The level (0: finest) on which the ``"coarse"`` set-up solves for u (the coarsest where the hierarchy is shallower)."""

SMOOTHING = 0
"""Fine-level Chebyshev steps after the ``"coarse"`` set-up's prolongation."""


class TranslationMode:
    """z, u, E⁻¹ and their buffers for one multigrid preconditioner (module doc); :meth:`measure` and
    :meth:`add` are device only (capturable): one dot product, one axpy on each block."""

    def __init__(self, preconditioner, *, steps: int | None = None) -> None:
        system = preconditioner.system
        grid = system.grid
        sc, dev = grid.scalar, grid.device
        self.preconditioner = preconditioner
        self.steps = int(STEPS if steps is None else steps)
        self.method = SETUP
        """``"cg"`` or ``"coarse"`` (:data:`SETUP`)."""
        self.level, self.smoothing = int(COARSE_LEVEL), int(SMOOTHING)
        self.z = grid.zeros("centers")
        """The translation mode's pressure [kg/m³] at the cells (z(c), module doc)."""
        self.c = wp.zeros(1, dtype=sc, device=dev)  # zᵀ r of the application
        self.e_inv = wp.zeros(1, dtype=sc, device=dev)  # 1 / E (0: no correction)
        self.energy = 0.0
        """E = zᵀ S z of the last refresh (host float)."""
        self._x = system.zeros()
        self._y = system.zeros()
        n = system.velocity_size
        self._b, self._u = wp.zeros(n, dtype=sc, device=dev), wp.zeros(n, dtype=sc, device=dev)
        self.setups = 0
        """How often u and E were computed (:meth:`setup`; a kept mode does not count)."""
        self._basis: tuple | None = None  # (θΔt, z, η) of the last set-up (host copies), for ``reuse``
        self._z_now = grid.zeros("centers")
        self._cg = None  # the set-up CG's vectors and device scalars (:meth:`_velocity`)

    def _axis(self) -> int:
        """The component along which gravity is strongest, of those with the FSSA term."""
        system = self.preconditioner.system
        enabled = [d for d in range(system.dim) if system.fssa[d].enabled]
        return max(enabled, key=lambda k: abs(float(system.fssa[k].gravity)))

    def _coefficients(self, z: wp.array) -> tuple[float, np.ndarray, dict]:
        """θΔt, the cell density z (computed into ``z``) and the viscosity of the system now (host copies)."""
        system = self.preconditioner.system
        kernels = translation_mode_kernels(system.dim, system.grid.scalar)
        d = self._axis()
        wp.launch(kernels.mode, dim=system.shapes[system.dim], inputs=[system.fssa_density[d], d, z],
                  device=system.grid.device)
        theta_dt = float(system.fssa_theta.numpy()[0]) * float(system.fssa_dt.numpy()[0])
        return theta_dt, z.numpy().astype(np.float64), {at: v.copy() for at, v in system.eta_np.items()}

    def current(self) -> bool:
        """Whether the kept z, u and E may serve the system's coefficients now (module doc, "Reuse"): θΔt,
        z and η each within the preconditioner's ``reuse_tolerance`` of those of the last set-up."""
        if self._basis is None:
            return False
        pre = self.preconditioner
        tolerance = pre.reuse_tolerance
        theta_dt, z, eta = self._coefficients(self._z_now)
        old_theta_dt, old_z, old_eta = self._basis
        if not _within(old_theta_dt, theta_dt, tolerance) or not _within(old_z, z, tolerance):
            return False
        return not pre._stale(old_eta, eta, True)

    def setup(self) -> None:
        """z from the FSSA density of the component along which gravity is strongest, u and E (module doc);
        host reads: θ, Δt, z and η (kept for ``reuse``) and E."""
        pre = self.preconditioner
        system, top = pre.system, pre.levels[0]
        self._basis = self._coefficients(self.z)
        nv = system.velocity_size
        z = self.z.flatten()
        zero = pre._zero_velocity()
        # b = −G z: the momentum rows of F_0 at zero velocity and pressure z
        system._launch(zero, 0.0, 1.0, zero, 0.0, self._b, velocity_only=True, pressure=self.z)
        self._velocity(pre, top)
        wp.copy(self._x[:nv], self._u)
        wp.copy(self._x[nv:], z)
        system.apply(self._x, self._y, self._y, 1.0, 0.0)  # y = K (u, z): (≈ 0, S z)
        energy = float(np.dot(self._basis[1].ravel(), self._y[nv:].numpy().astype(np.float64)))
        self.energy = energy
        self.e_inv.fill_(1.0 / energy if math.isfinite(energy) and energy != 0.0 else 0.0)
        self.setups += 1

    def _velocity(self, pre, top) -> None:
        """u ≈ A⁻¹ b by ``steps`` conjugate-gradient steps preconditioned by the velocity solve, taken as the
        velocity part of the preconditioner's own application P⁻¹ (r, 0) (p̂ = 0 and zᵀ0 = 0, so it is the
        V-cycle's output, the deflation and edge blocks included): the application is then recorded (CPU)
        or captured (CUDA) here, and the FGMRES replays it, where the set-up's V-cycles would otherwise be
        launched one kernel at a time (263 launches at 128²). Where that application is itself an inner CG
        (``inner_iterations`` > 1: not a fixed map), by
        :meth:`~.multigrid.MultigridPreconditioner._inner_cg`, as before session 9."""
        if self.method == "coarse" and pre._cycle32 is None and pre.inner_iterations <= 1:
            self._coarse_velocity(pre)
            return
        if pre.inner_iterations > 1:
            wp.copy(top.b, self._b)
            pre._inner_cg(self._u, steps=self.steps)
            return
        nv, sc, dev = self._u.shape[0], self._u.dtype, self._u.device
        step, direction = MK.cg_kernels(sc)
        (r, z, p, q), (rho, rho_new, pq) = self._cg_work()
        self._x[nv:].zero_()

        def precondition(residual: wp.array, out: wp.array) -> None:  # out = (P⁻¹ (residual, 0))_v
            wp.copy(self._x[:nv], residual)
            pre.apply(self._x, self._y)
            wp.copy(out, self._y[:nv])

        wp.copy(r, self._b)
        self._u.zero_()
        precondition(r, p)
        wp.utils.array_inner(r, p, out=rho)
        for k in range(self.steps):
            top.apply_A(p, q)
            wp.utils.array_inner(p, q, out=pq)
            wp.launch(step, dim=nv, inputs=[rho, pq, p, q, self._u, r], device=dev)
            if k == self.steps - 1:
                break
            precondition(r, z)
            wp.utils.array_inner(r, z, out=rho_new)
            wp.launch(direction, dim=nv, inputs=[rho_new, rho, z, p], device=dev)
            rho, rho_new = rho_new, rho

    def _coarse_velocity(self, pre) -> None:
        """u ≈ A⁻¹ b from a coarse level (module doc, "Coarse set-up"): b restricted level by level to
        ``level`` (the V-cycle's own restriction), one V-cycle from there (the coarsest: its dense
        inverse), the result w prolonged back to the finest level, ``smoothing`` Chebyshev steps on the fine
        A w = b, then u = α w, α = (wᵀ b) / (wᵀ A w), its Galerkin amplitude: one CG step along w (one fine
        operator application; α stays on the device)."""
        from .multigrid import transfer  # (multigrid imports this module)

        levels = pre.levels
        last = min(self.level, len(levels) - 1)
        top = levels[0]
        (r, _, w, q), (rho, _, wq) = self._cg_work()
        source = self._b
        if last == 0:
            wp.copy(top.b, self._b)
        for k in range(last):
            levels[k + 1].b.zero_()
            transfer(levels[k], levels[k + 1], restrict=True, source=source, target=levels[k + 1].b)
            source = levels[k + 1].b
        pre._vcycle(last)
        for k in range(last - 1, -1, -1):
            target = w if k == 0 else levels[k].x
            target.zero_()
            transfer(levels[k], levels[k + 1], restrict=False, source=levels[k + 1].x, target=target)
        if last == 0:
            wp.copy(w, top.x)
        if self.smoothing > 0:
            wp.copy(top.b, self._b)
            wp.copy(top.x, w)
            pre._smooth(top, self.smoothing, False)
            wp.copy(w, top.x)
        step, _ = MK.cg_kernels(w.dtype)
        wp.utils.array_inner(w, self._b, out=rho)
        top.apply_A(w, q)
        wp.utils.array_inner(w, q, out=wq)
        wp.copy(r, self._b)
        self._u.zero_()
        wp.launch(step, dim=w.shape[0], inputs=[rho, wq, w, q, self._u, r], device=w.device)

    def _cg_work(self) -> tuple:
        """The set-up's CG vectors (r, z, p, q) and device scalars (ρ, ρ_new, pᵀq), kept across refreshes."""
        if self._cg is None:
            nv, sc, dev = self._u.shape[0], self._u.dtype, self._u.device
            self._cg = [wp.zeros(nv, dtype=sc, device=dev) for _ in range(4)], [wp.zeros(1, dtype=sc, device=dev) for _ in range(3)]
        return self._cg

    def measure(self, p_in: wp.array) -> None:
        """c = zᵀ p_in (p_in: the pressure block of the preconditioner's input, flat)."""
        z = self.z.flatten()
        tape.run(lambda: wp.utils.array_inner(z, p_in, out=self.c))

    def add(self, p_out: wp.array, v_out: wp.array | None) -> None:
        """p_out += z c / E and v_out += u c / E (the mode's exact velocity, u = −A⁻¹ G z), c of :meth:`measure`."""
        z = self.z.flatten()
        add = translation_mode_kernels(self.z.ndim, self.z.dtype).add
        tape.launch(add, dim=z.shape[0], inputs=[z, self.c, self.e_inv, p_out], device=z.device)
        if v_out is not None:
            tape.launch(add, dim=self._u.shape[0], inputs=[self._u, self.c, self.e_inv, v_out], device=z.device)


def refresh_mode(preconditioner, *, reuse: bool = False) -> TranslationMode | None:
    """The preconditioner's translation mode, set up for its current coefficients (``reuse``: kept where
    :meth:`TranslationMode.current`, module doc), or None where the correction does not apply: option
    ``schur_fssa`` off, a Schur approximation other than the lumped diagonal, or no FSSA term. The object
    (its device arrays) is kept across refreshes."""
    if not applies(preconditioner):
        return None
    mode = preconditioner.__dict__.get("_fssa_mode_work")
    if mode is None:
        mode = preconditioner._fssa_mode_work = TranslationMode(preconditioner)
    if not ((reuse or preconditioner.schur_fssa == "reuse") and mode.current()):
        preconditioner._fssa_mode = mode  # what the set-up's applications record (zᵀ0 = 0: they add nothing)
        mode.setup()
    return mode


def _within(old, new, tolerance: float) -> bool:
    """Whether ``new`` (a number or an array) moved from ``old`` by at most ``tolerance`` relative: its largest
    change against the largest |old|."""
    old, new = np.asarray(old, dtype=np.float64), np.asarray(new, dtype=np.float64)
    if old.shape != new.shape:
        return False
    return bool(np.max(np.abs(new - old), initial=0.0) <= tolerance * np.max(np.abs(old), initial=0.0))


def coarse_term(system) -> tuple | None:
    """The FSSA term of a (coarse) system as its assembled block reads it: (θΔt, [ρ_d or None per component])
    host copies (:meth:`~.system.StokesSystem.fssa_host`), None when it is off. What
    :func:`coarse_term_moved` compares for the coarsest level's dense inverse."""
    host = system.fssa_host()
    return None if host is None else (host[0], host[1])


def coarse_term_moved(saved: tuple | None, now: tuple | None, tolerance: float, reuse: bool) -> bool:
    """Whether the coarsest level's dense inverse, computed with the FSSA term ``saved`` (:func:`coarse_term`),
    must be computed again for the term ``now``: always without ``reuse``; with it, when the term was switched
    on or off, or θΔt or some component's density moved by more than ``tolerance`` (relative, as
    :meth:`TranslationMode.current`: the largest change against the largest value). The inverse only
    preconditions (as with the viscosity's ``reuse_tolerance``), so a kept one changes iterations, never the
    solution. Until session 9c the inverse was computed again at every refresh while FSSA was on (the
    Picard solves of a step, whose FSSA density and θΔt do not move, each paid for one)."""
    if not reuse or (saved is None) != (now is None):
        return True
    if now is None:
        return False
    if not _within(saved[0], now[0], tolerance) or len(saved[1]) != len(now[1]):
        return True
    return any((old is None) != (new is None) or (new is not None and not _within(old, new, tolerance))
               for old, new in zip(saved[1], now[1]))


def applies(preconditioner) -> bool:
    """Whether :func:`refresh_mode` gives the preconditioner a translation mode (before it is set up)."""
    return bool(getattr(preconditioner, "schur_fssa", False) and preconditioner.schur == "lumped"
                and preconditioner.system.fssa_enabled)
