"""Device-side bookkeeping of the MIC loop: the model clock, v_rms, and the diagnostics history.

Everything here stays on the device so that a time step never waits for the host: the time
``t`` (float64 whatever the grid precision, so that 10⁴ steps do not lose the clock), the step ``dt``
(the grid scalar, as advection reads it) and, accumulated in float64, the root-mean-square velocity

    v_rms = sqrt( (1/V) ∫ |v|² dV ) ≈ sqrt( (1/N_cells) Σ_cells Σ_d v̄_d² ),

with v̄_d the mean of the two face values of component d around each cell centre.
"""

import functools
from typing import NamedTuple

import warp as wp

from .lattice import DIMS, SCALARS


class ClockKernels(NamedTuple):
    """The clock's kernels: cut dt to reach ``until``, advance t (the diagnostics rows are
    :func:`diagnostics_kernels`')."""

    limit_dt: wp.Kernel
    advance: wp.Kernel


@functools.cache
def clock_kernels(scalar: type) -> ClockKernels:
    @wp.func
    def clamp_dt(dt: scalar, time: wp.float64, until: wp.float64) -> scalar:
        """The step, shortened so that the clock does not pass ``until`` (never negative)."""
        left = until - time
        if wp.float64(dt) > left:
            return scalar(wp.max(left, wp.float64(0.0)))
        return dt

    @wp.kernel(module="unique", enable_backward=False)
    def limit_dt(dt: wp.array(dtype=scalar), time: wp.array(dtype=wp.float64), until: wp.float64):
        dt[0] = clamp_dt(dt[0], time[0], until)

    @wp.kernel(module="unique", enable_backward=False)
    def advance(dt: wp.array(dtype=scalar), time: wp.array(dtype=wp.float64), until: wp.float64,
                start: wp.array(dtype=wp.float64)):
        """t ← t + dt, landing exactly on ``until`` when the step was cut to reach it."""
        t = time[0]
        start[0] = t
        step = wp.float64(dt[0])
        new = t + step
        if step >= until - t:  # the step was cut by limit_dt: land on until, not next to it
            new = until
        time[0] = new

    return ClockKernels(limit_dt, advance)


@functools.cache
def vrms_kernel(dim: int, scalar: type):
    half = scalar(0.5)

    if dim == 2:

        @wp.kernel(module="unique", enable_backward=False)
        def sum_sq2(vx: wp.array(dtype=scalar, ndim=2), vy: wp.array(dtype=scalar, ndim=2), out: wp.array(dtype=wp.float64)):
            i, j = wp.tid()
            u = half * (vx[i, j] + vx[i + 1, j])
            v = half * (vy[i, j] + vy[i, j + 1])
            wp.atomic_add(out, 0, wp.float64(u * u + v * v))

        return sum_sq2

    @wp.kernel(module="unique", enable_backward=False)
    def sum_sq3(vx: wp.array(dtype=scalar, ndim=3), vy: wp.array(dtype=scalar, ndim=3), vz: wp.array(dtype=scalar, ndim=3),
                out: wp.array(dtype=wp.float64)):
        i, j, k = wp.tid()
        u = half * (vx[i, j, k] + vx[i + 1, j, k])
        v = half * (vy[i, j, k] + vy[i, j + 1, k])
        w = half * (vz[i, j, k] + vz[i, j, k + 1])
        wp.atomic_add(out, 0, wp.float64(u * u + v * v + w * w))

    return sum_sq3


class DiagnosticsKernels(NamedTuple):
    """The simulation's device table of diagnostics rows (float64, one row per step)."""

    record_row: wp.Kernel
    copy_rows: wp.Kernel


@functools.cache
def diagnostics_kernels(scalar: type) -> DiagnosticsKernels:
    @wp.kernel(module="unique", enable_backward=False)
    def record_row(row: int, start: wp.array(dtype=wp.float64), dt: wp.array(dtype=scalar),
                   sum_sq: wp.array(dtype=wp.float64), cells: int, nonfinite: wp.array(dtype=wp.int32),
                   time: wp.array(dtype=wp.float64), table: wp.array2d(dtype=wp.float64)):
        """Columns 0-4 of a row: the time at the start of the step, its dt, v_rms of the step's flow,
        the markers' non-finite count so far, the time after the step (the clock now)."""
        table[row, 0] = start[0]
        table[row, 1] = wp.float64(dt[0])
        table[row, 2] = wp.sqrt(sum_sq[0] / wp.float64(cells))
        table[row, 3] = wp.float64(nonfinite[0])
        table[row, 4] = time[0]

    @wp.kernel(module="unique", enable_backward=False)
    def copy_rows(old: wp.array2d(dtype=wp.float64), grown: wp.array2d(dtype=wp.float64)):
        """grown[r, c] = old[r, c] (a grown table: more rows and maybe more columns; not ``new``, a C++ keyword
        that the CPU build rejects)."""
        r, c = wp.tid()
        grown[r, c] = old[r, c]

    return DiagnosticsKernels(record_row, copy_rows)


@functools.cache
def counter_kernel(dtype: type) -> wp.Kernel:
    """table[row, column] = float64(counter[0]) (exact for int32 and float64 counters, and int64 below 2⁵³)."""
    @wp.kernel(module="unique", enable_backward=False)
    def record_counter(counter: wp.array(dtype=dtype), row: int, column: int, table: wp.array2d(dtype=wp.float64)):
        table[row, column] = wp.float64(counter[0])

    return record_counter


for _dtype in (wp.int32, wp.int64, wp.float32, wp.float64):
    counter_kernel(_dtype)
for _scalar in SCALARS:
    diagnostics_kernels(_scalar)
    clock_kernels(_scalar)
    for _dim in DIMS:
        vrms_kernel(_dim, _scalar)
