"""The simulation: runs a :class:`~warpmic.Model` until a stop criterion, with outputs and checks.

The model owns the physics and one step; the simulation owns when to stop (``stop_time``,
``stop_iteration``, ``wall_time_limit``), what to write and how often (PNG frames of the markers,
VTK files for ParaView, diagnostics as CSV and JSON, checkpoints), callbacks, a progress line, and
the NaN/divergence check.

Diagnostics are recorded on the device — one row per step, ``time`` (at the start of the step,
the state the step's flow was solved for), ``dt`` and ``vrms`` — and copied to the host in blocks
(at checks, outputs and the end), so a step does not wait for the host to bookkeep it.

Checkpoints (:mod:`warpmic.checkpoint`) hold the model's state and the simulation's: its options,
diagnostics so far, the frames, VTK files and checkpoints written. :meth:`Simulation.restart`
continues from one; on the CPU the continued run is the uninterrupted one, bit for bit. A
checkpoint is written only after the divergence check has passed for every step before it, so
"the last good checkpoint" an error names is one a restart can use.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import tempfile
import time as _time
import warnings
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import warp as wp

from . import checkpoint as _checkpoint
from .checkpoint import CheckpointError
from ._kernels.model_kernels import clock_kernels
from .model import Model
from .output import VtkSeries, replace_atomically
from .stokes import StokesError

__all__ = ["Simulation", "SimulationError"]


class SimulationError(RuntimeError):
    """A run that cannot go on: NaN or runaway velocities, a non-positive time step."""


def _interactive() -> bool:
    return bool(hasattr(sys, "ps1") or sys.flags.interactive)


class Simulation:
    """Run ``model`` until ``stop_time`` [s] or ``stop_iteration`` steps (whichever comes first).

    ``output_dir``: where frames ``frame_NNNNNN.png`` and ``diagnostics.csv``/``.json`` go (checked
    for writing at construction); ``output_every``: a frame every so many steps (0: first and last
    only). ``callbacks``: callables ``f(sim)`` run after every step, or ``(f, every)`` pairs.
    ``progress``: print a progress line every so many steps (True: 10; default: only on a terminal).
    ``check_every``: the NaN / divergence check interval in steps (a few scalars read from the
    device); ``max_vrms`` [m/s]: a v_rms above it counts as divergence. ``wall_time_limit`` [s]
    (of this run, not counting the runs before a restart).
    ``vtk_every``: write ``vtk/step_NNNNNN_grid.vtr`` and ``_markers.vtu`` under ``output_dir``, with
    ``grid.pvd``/``markers.pvd`` collections for ParaView (see :mod:`warpmic.output`), every so many
    steps (0: first and last only; None: never).
    ``checkpoint_every``: write ``checkpoint_NNNNNN.npz`` every so many steps and at the end of the
    run (None: never) into ``checkpoint_dir`` (default ``output_dir/checkpoints``), keeping the last
    ``keep_checkpoints`` that this run (and the runs it was restarted from) wrote; other files there
    are never touched.
    """

    default_checkpoint_every: int | None = None
    """The ``checkpoint_every`` of simulations that do not set one (``warpmic run --checkpoint-every``
    sets it for the scenes it runs)."""

    def __init__(
        self,
        model: Model,
        *,
        stop_time: float | None = None,
        stop_iteration: int | None = None,
        wall_time_limit: float | None = None,
        output_dir: str | os.PathLike | None = None,
        output_every: int = 0,
        callbacks: Sequence[Callable | tuple[Callable, int]] = (),
        progress: bool | int | None = None,
        check_every: int = 1,
        max_vrms: float = np.inf,
        vtk_every: int | None = None,
        checkpoint_every: int | None = None,
        checkpoint_dir: str | os.PathLike | None = None,
        keep_checkpoints: int = 2,
    ) -> None:
        self.model = model
        self.stop_time = None if stop_time is None else float(stop_time)
        self.stop_iteration = None if stop_iteration is None else int(stop_iteration)
        self.wall_time_limit = wall_time_limit
        if self.stop_time is not None and not self.stop_time > 0.0:
            raise ValueError(f"stop_time must be positive, got {stop_time!r}")
        if self.stop_iteration is not None and self.stop_iteration < 0:
            raise ValueError(f"stop_iteration must be non-negative, got {stop_iteration!r}")
        self.output_every = int(output_every)
        self.check_every = max(1, int(check_every))
        self.max_vrms = float(max_vrms)
        self.callbacks: list[tuple[Callable, int]] = [c if isinstance(c, tuple) else (c, 1) for c in callbacks]
        if progress is None:
            progress = sys.stderr.isatty()
        self.progress_every = (10 if progress is True else int(progress)) if progress else 0
        self.output_dir = None if output_dir is None else Path(output_dir)
        if self.output_dir is not None:
            _check_writable(self.output_dir)
        self.vtk_every = None if vtk_every is None else int(vtk_every)
        if self.vtk_every is not None and self.output_dir is None:
            raise ValueError("vtk_every needs an output_dir to write the VTK files into")
        self.vtk = None if self.vtk_every is None else VtkSeries(self.output_dir)
        """The VTK files written so far (:class:`~warpmic.output.VtkSeries`), None without ``vtk_every``."""
        if checkpoint_every is None and (output_dir is not None or checkpoint_dir is not None):
            checkpoint_every = self.default_checkpoint_every  # only where there is a folder to write into
        self.checkpoint_every = None if checkpoint_every is None else int(checkpoint_every)
        if self.checkpoint_every is not None and self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be a positive number of steps, got {checkpoint_every!r}")
        self._checkpoint_dir_option = None if checkpoint_dir is None else str(checkpoint_dir)  # a restart elsewhere re-derives it
        if checkpoint_dir is None and self.output_dir is not None:
            checkpoint_dir = self.output_dir / "checkpoints"
        self.checkpoint_dir = None if checkpoint_dir is None else Path(checkpoint_dir)
        if self.checkpoint_every is not None:
            if self.checkpoint_dir is None:
                raise ValueError("checkpoint_every needs an output_dir or a checkpoint_dir")
            _check_writable(self.checkpoint_dir)
        if int(keep_checkpoints) < 1:
            raise ValueError(f"keep_checkpoints must be at least 1, got {keep_checkpoints!r}")
        self.keep_checkpoints = int(keep_checkpoints)
        self.checkpoints: list[tuple[Path, int, float]] = []
        """The checkpoints this run and the runs it was restarted from wrote and kept: (path, iteration, time)."""
        self._last_good: tuple[Path, int, float] | None = None  # the newest checkpoint, scheduled or not

        grid = model.grid
        self._capacity = 0
        self._rows = 0  # rows recorded on the device
        self._flushed = 0  # rows copied to the host
        self._checked = 0  # rows the divergence check has seen
        self._buffers: dict[str, wp.array] = {}
        self._grow(min(self.stop_iteration, 1 << 20) if self.stop_iteration else 1024)
        self._diagnostics: dict[str, list] = {"iteration": [], "time": [], "dt": [], "vrms": [],
                                              "stokes_iterations": [], "stokes_seconds": []}
        self._host_rows: list[tuple[int, int, float]] = []  # (model iteration, Stokes iterations, seconds) per row
        self.frames: list[Path] = []
        self.wall_seconds = 0.0
        """Wall time of the steps of this run [s] (``wall_seconds_before``: of the runs before a restart)."""
        self.wall_seconds_before = 0.0
        self._cells = grid.cell_count

    # ------------------------------------------------------------------ running
    @property
    def stop_reason(self) -> str | None:
        """Why the run stops now (None while it goes on). Reads the model clock when stop_time is set."""
        if self.stop_iteration is not None and self.model.iteration >= self.stop_iteration:
            return f"stop_iteration = {self.stop_iteration}"
        if self.stop_time is not None and self.model.time >= self.stop_time:
            return f"stop_time = {self.stop_time:g} s"
        if self.wall_time_limit is not None and self.wall_seconds >= self.wall_time_limit:
            return f"wall_time_limit = {self.wall_time_limit:g} s"
        return None

    @property
    def running(self) -> bool:
        return self.stop_reason is None

    def run(self) -> "Simulation":
        """Step until a stop criterion holds; write the last frame and the diagnostics."""
        if self.stop_time is None and self.stop_iteration is None and self.wall_time_limit is None:
            message = "nothing would stop this run: give stop_time, stop_iteration or wall_time_limit"
            if not _interactive():
                raise ValueError(message)
            warnings.warn(message + " (interrupt it with Ctrl-C)", stacklevel=2)
        if self.output_dir is not None and self.model.iteration == 0:
            self.write_frame()
            if self.vtk is not None:
                self.vtk.add(self.model)
        completed = False
        try:
            while self.running:
                self.step()
            completed = True
        except KeyboardInterrupt:
            if not _interactive():
                raise
        finally:
            if self.progress_every:
                print(file=sys.stderr)  # end the progress line
            self.write_outputs(final=True)
        if completed and self.checkpoint_every is not None and not self._checkpointed_now():
            self.checkpoint()
        return self

    def step(self) -> None:
        """One model step, recorded, checked and written on schedule."""
        model = self.model
        start = _time.perf_counter()
        try:
            model.step(until=np.inf if self.stop_time is None else self.stop_time)
        except StokesError as error:
            raise StokesError(f"{error}; {self._last_checkpoint_note()}", error.residuals, error.iterations) from error
        except (ValueError, ArithmeticError) as error:  # e.g. a NaN property or prescribed velocity mid-run
            where = f"step {model.iteration + 1} (t = {model.time:.6g} s)"
            raise SimulationError(f"{where}: {error}; {self._last_checkpoint_note()}") from error
        self._record()
        self.wall_seconds += _time.perf_counter() - start
        i = model.iteration
        if i % self.check_every == 0:
            self.check()
        if self.output_dir is not None and self.output_every > 0 and i % self.output_every == 0:
            self.write_frame()
        if self.vtk is not None and self.vtk_every > 0 and i % self.vtk_every == 0:
            self.vtk.add(model)
        for function, every in self.callbacks:
            if i % every == 0:
                function(self)
        if self.checkpoint_every is not None and i % self.checkpoint_every == 0:
            self.checkpoint()
        if self.progress_every and i % self.progress_every == 0:
            self._print_progress()

    # ------------------------------------------------------------------ diagnostics
    def _grow(self, capacity: int) -> None:
        device = self.model.grid.device
        new = {k: wp.zeros(capacity, dtype=wp.float64, device=device) for k in ("time", "dt", "vrms")}
        for k, old in self._buffers.items():
            wp.copy(new[k], old, count=self._rows)
        self._buffers = new
        self._capacity = capacity

    def _record(self) -> None:
        model = self.model
        if self._rows == self._capacity:
            self._grow(2 * self._capacity)
        model.vrms()
        record = clock_kernels(model.grid.scalar)[3]
        b = self._buffers
        wp.launch(record, dim=1, inputs=[self._rows, model._step_start, model.dt, model._sum_sq, self._cells,
                                         b["time"], b["dt"], b["vrms"]], device=model.grid.device)
        solution = model.stokes_solution
        its, seconds = (0, 0.0) if model.kinematic or solution is None else (solution.iterations, solution.seconds)
        self._host_rows.append((model.iteration, its, seconds))
        self._rows += 1

    def _flush(self) -> None:
        """Copy the rows recorded on the device since the last flush to the host lists."""
        start, stop = self._flushed, self._rows
        if stop == start:
            return
        d = self._diagnostics
        for key in ("time", "dt", "vrms"):
            d[key].extend(self._buffers[key][start:stop].numpy().tolist())
        for iteration, its, seconds in self._host_rows[start:stop]:
            d["iteration"].append(iteration)
            d["stokes_iterations"].append(its)
            d["stokes_seconds"].append(seconds)
        self._flushed = stop

    @property
    def diagnostics(self) -> dict[str, list]:
        """One entry per step: ``iteration`` (after the step), ``time`` [s] at the start of the step,
        ``dt`` [s], ``vrms`` [m/s] of the step's flow, ``stokes_iterations``, ``stokes_seconds``."""
        self._flush()
        return self._diagnostics

    def check(self) -> None:
        """Raise :class:`SimulationError` if a step since the last check produced NaN, a runaway
        v_rms or a non-positive dt (naming the first bad step and its time, and the last good checkpoint)."""
        problem = self._first_problem()
        if problem is not None:
            raise SimulationError(f"{problem}; {self._last_checkpoint_note()}")

    def _first_problem(self) -> str | None:
        """The first bad row since the last check (rows flushed for other reasons are checked too)."""
        first, self._checked = self._checked, self._rows
        self._flush()
        d = self._diagnostics
        for row in range(first, self._rows):
            t, dt, vrms = d["time"][row], d["dt"][row], d["vrms"][row]
            where = f"step {d['iteration'][row]} (t = {t:.6g} s)"
            if not math.isfinite(vrms):
                return f"{where}: the velocity is not finite (v_rms = {vrms}); last dt = {dt:.3g} s"
            if vrms > self.max_vrms:
                return f"{where}: v_rms = {vrms:.3g} m/s exceeds max_vrms = {self.max_vrms:.3g} m/s"
            # courant_dt returns the largest float for a flow at rest and no max_dt
            unbounded = dt >= float(np.finfo(self.model.grid.dtype).max)
            if unbounded or not (math.isfinite(dt) and (dt > 0.0 or (self.stop_time is not None and t >= self.stop_time))):
                return f"{where}: time step dt = {dt} s; a flow at rest needs Model(max_dt=...) to set the pace"
            if not math.isfinite(t):
                return f"{where}: the model time is not finite"
        if self._rows > first:
            bad = self.model.markers.nonfinite_count  # counted by the advection kernel, one small read
            if bad:
                last = self._diagnostics["iteration"][self._rows - 1]
                return (f"{bad} marker position(s) became NaN or infinite by step {last} "
                        f"(steps {self._diagnostics['iteration'][first]}-{last} checked)")
        return None

    # ------------------------------------------------------------------ checkpoints
    def _last_checkpoint_note(self) -> str:
        if self._last_good is not None:
            path, iteration, t = self._last_good
            return (f"last good checkpoint: {str(path)!r} (step {iteration}, t = {t:.6g} s); "
                    "continue from it with wm.Simulation.restart(path, ...)")
        if self.checkpoint_every is None:
            return "no checkpoint was written (Simulation(checkpoint_every=...) keeps some)"
        return "no checkpoint was written yet"

    def _checkpointed_now(self) -> bool:
        return bool(self.checkpoints) and self.checkpoints[-1][1] == self.model.iteration

    def checkpoint(self, path: str | os.PathLike | None = None) -> Path:
        """Write a checkpoint of the model and this simulation now (atomically, see
        :mod:`warpmic.checkpoint`); default path ``checkpoint_dir/checkpoint_NNNNNN.npz``.

        The steps since the last check are checked first (a checkpoint is always a good state). Of
        the checkpoints written to the default paths, the last ``keep_checkpoints`` are kept.
        """
        problem = self._first_problem()
        if problem is not None:
            raise SimulationError(f"{problem}; not checkpointing this state; {self._last_checkpoint_note()}")
        model = self.model
        scheduled = path is None
        if scheduled:
            if self.checkpoint_dir is None:
                raise ValueError("no checkpoint_dir (or output_dir) to write the checkpoint into: give a path")
            path = self.checkpoint_dir / f"checkpoint_{model.iteration:06d}.npz"
        path = Path(path)
        time = model.time
        entry = (path, model.iteration, time)
        kept = [c for c in self.checkpoints if c[0] != path] + [entry] if scheduled else self.checkpoints
        state, arrays = self._state(kept)
        try:
            _checkpoint.save(path, model, simulation=state, simulation_arrays=arrays)
        except _checkpoint.NonFiniteState as error:
            raise SimulationError(f"step {model.iteration}: {error}; {self._last_checkpoint_note()}") from error
        self._last_good = entry
        if scheduled:
            # drop the oldest only once the new one is safely on disk
            for old, _, _ in kept[: -self.keep_checkpoints]:
                if old.exists() and old != path:
                    old.unlink()
            self.checkpoints = kept[-self.keep_checkpoints:]
        return path

    def _state(self, checkpoints: list[tuple[Path, int, float]]) -> tuple[dict, dict[str, np.ndarray]]:
        """What a restart needs of this simulation: JSON data, and the diagnostics as arrays (one
        entry per step, so they stay compact and exact over long runs)."""
        self._flush()
        arrays = {f"diagnostics/{k}": np.array(v, dtype=np.int64 if k in _INTEGER_COLUMNS else np.float64)
                  for k, v in self._diagnostics.items()}
        return {
            "options": {
                "stop_time": self.stop_time, "stop_iteration": self.stop_iteration,
                "wall_time_limit": self.wall_time_limit,
                "output_dir": None if self.output_dir is None else str(self.output_dir),
                "output_every": self.output_every, "check_every": self.check_every,  # progress: the new terminal's
                "max_vrms": self.max_vrms, "vtk_every": self.vtk_every, "checkpoint_every": self.checkpoint_every,
                "checkpoint_dir": self._checkpoint_dir_option,
                "keep_checkpoints": self.keep_checkpoints,
            },
            "diagnostics": list(self._diagnostics),
            "frames": [str(p) for p in self.frames],
            "vtk": None if self.vtk is None else self.vtk.entries,
            "checkpoints": [(str(p), i, t) for p, i, t in checkpoints],
            "checkpoint_folder": None if self.checkpoint_dir is None else str(self.checkpoint_dir),
            "wall_seconds": self.wall_seconds_before + self.wall_seconds,
        }, arrays

    @classmethod
    def restart(cls, path: str | os.PathLike | _checkpoint.Checkpoint, *, model: Model | None = None, device: str | None = None,
                callbacks: Sequence[Callable | tuple[Callable, int]] = (), **options) -> "Simulation":
        """A simulation continuing from the checkpoint at ``path`` (a file, or a folder: its newest
        ``checkpoint_NNNNNN.npz``; or one already read by :func:`warpmic.checkpoint.load`), with the
        options it was saved with, updated by ``options``
        (e.g. a later ``stop_time``; ``output_dir`` elsewhere).

        ``model``: a model built as the scene script builds it, put in the saved state — needed when
        its velocity is a time-dependent function; otherwise the model is rebuilt from the file, on
        ``device`` (default: the one it was saved from). ``callbacks`` are not saved: pass them again.
        Raises :class:`~warpmic.CheckpointError` for a missing, corrupt or mismatched checkpoint.
        """
        saved = path if isinstance(path, _checkpoint.Checkpoint) else _checkpoint.load(path)
        state = saved.meta.get("simulation")
        if state is None:
            raise CheckpointError(f"checkpoint {str(saved.path)!r} holds a model only (no simulation state); "
                                  "load it with warpmic.checkpoint.build_model / restore_model")
        if model is None:
            model = _checkpoint.build_model(saved, device=device)
        else:
            _checkpoint.restore_model(model, saved)
        settings = dict(state["options"])
        unknown = set(options) - set(settings)
        if unknown:
            raise TypeError(f"unknown Simulation option(s) {sorted(unknown)}")
        settings.update(options)
        sim = cls(model, callbacks=callbacks, **settings)
        sim._restore(saved)
        return sim

    def _restore(self, saved: _checkpoint.Checkpoint) -> None:
        state = saved.meta["simulation"]
        d = {k: saved.arrays[f"simulation/diagnostics/{k}"].tolist() for k in state["diagnostics"]}
        rows = len(d["time"])
        self._rows = 0
        self._grow(max(self._capacity, rows + 1))
        self._diagnostics = d
        self._host_rows = list(zip(d["iteration"], d["stokes_iterations"], d["stokes_seconds"]))
        self._rows = self._flushed = self._checked = rows
        self.wall_seconds_before = float(state["wall_seconds"])
        if _same_folder(self.output_dir, state["options"]["output_dir"]):  # the frames and VTK files go on
            self.frames = [Path(p) for p in state["frames"]]
            if self.vtk is not None and state["vtk"]:
                self.vtk.entries = [(t, i, list(paths)) for t, i, paths in state["vtk"]]
        if _same_folder(self.checkpoint_dir, state["checkpoint_folder"]):
            self.checkpoints = [(Path(p), i, t) for p, i, t in state["checkpoints"] if Path(p).exists()]
            self._last_good = self.checkpoints[-1] if self.checkpoints else None
        if self._last_good is None:  # the file this run continues from is a good state too
            self._last_good = (saved.path, saved.iteration, saved.time)

    # ------------------------------------------------------------------ output
    def write_frame(self) -> Path | None:
        """A PNG of the markers coloured by material (in 3D, the x-z section through the middle of y)."""
        if self.output_dir is None:
            return None
        path = self.output_dir / f"frame_{self.model.iteration:06d}.png"
        _plot_markers(self.model, path)
        self.frames.append(path)
        return path

    def summary(self) -> dict:
        """Run metadata and the diagnostics, as written to ``diagnostics.json``."""
        model, grid = self.model, self.model.grid
        return {
            "device": str(grid.device),
            "dtype": np.dtype(grid.dtype).name,
            "warp": wp.__version__,
            "cells": list(grid.cells),
            "extent": list(grid.extent),
            "markers": model.markers.count,
            "materials": list(model.materials.names),
            "pipeline": list(model.pipeline),
            "iterations": model.iteration,
            "time": model.time,
            "wall_seconds": self.wall_seconds,
            "wall_seconds_total": self.wall_seconds_before + self.wall_seconds,
            "checkpoints": [str(p) for p, _, _ in self.checkpoints],
            "stop_reason": self.stop_reason,
            "diagnostics": self.diagnostics,
        }

    def write_outputs(self, *, final: bool = False) -> None:
        """Write ``diagnostics.csv`` and ``diagnostics.json`` (atomically), and the last frame (and
        VTK files, with ``vtk_every``) when ``final``."""
        if self.output_dir is None:
            return
        if final and (not self.frames or self.frames[-1].name != f"frame_{self.model.iteration:06d}.png"):
            self.write_frame()
        if final and self.vtk is not None and (not self.vtk.entries or self.vtk.entries[-1][1] != self.model.iteration):
            self.vtk.add(self.model)
        d = self.diagnostics
        text = io.StringIO()
        writer = csv.writer(text)
        keys = list(d)
        writer.writerow(keys)
        writer.writerows(zip(*(d[k] for k in keys)))
        _write_atomic(self.output_dir / "diagnostics.csv", text.getvalue())
        _write_atomic(self.output_dir / "diagnostics.json", json.dumps(self.summary(), indent=1) + "\n")

    def _print_progress(self) -> None:
        d = self.diagnostics
        t, dt = d["time"][-1] + d["dt"][-1], d["dt"][-1]
        total = f"/{self.stop_iteration}" if self.stop_iteration else ""
        until = f"/{self.stop_time:.4g}" if self.stop_time else ""
        print(f"\rstep {self.model.iteration}{total}  t = {t:.4g}{until} s  dt = {dt:.3g} s  "
              f"v_rms = {d['vrms'][-1]:.3g} m/s  ({self.wall_seconds:.1f} s)", end="", file=sys.stderr, flush=True)

    def __repr__(self) -> str:
        return (f"Simulation(iteration={self.model.iteration}, stop_time={self.stop_time}, "
                f"stop_iteration={self.stop_iteration}, output_dir={self.output_dir})")


_INTEGER_COLUMNS = ("iteration", "stokes_iterations")


def _same_folder(a: Path | None, b: str | None) -> bool:
    return a is not None and b is not None and os.path.abspath(a) == os.path.abspath(b)


def _check_writable(folder: Path) -> None:
    """Create ``folder`` and write a probe file in it, or raise a clear error before any step runs."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as error:
        raise OSError(f"output_dir {str(folder)!r} cannot be written: {error.strerror or error}") from error


def _write_atomic(path: Path, text: str) -> None:
    """Write to a temporary file beside ``path``, then rename it over: a crash never leaves half a file."""
    replace_atomically(path, lambda tmp: Path(tmp).write_text(text))


def _format_time(seconds: float) -> str:
    """Model time for a title: geological units once it is long (SI scenes), else as it is."""
    year = 365.25 * 24 * 3600.0
    if seconds >= 1.0e3 * year:
        return f"{seconds / (1.0e6 * year):.4g} Myr"
    return f"{seconds:.4g} s"


def _material_raster(x: np.ndarray, ids: np.ndarray, n: int, bins: tuple[int, int], box) -> tuple[np.ndarray, int]:
    """Majority material per raster pixel (2 per cell and axis); pixels without a marker take their
    cell's majority; cells without any marker stay masked and are counted."""
    (x0, x1), (y0, y1) = box
    sub = np.stack([np.histogram2d(x[ids == k, 0], x[ids == k, 1], bins=bins, range=box)[0] for k in range(n)])
    cell = sub.reshape(n, bins[0] // 2, 2, bins[1] // 2, 2).sum(axis=(2, 4))
    cell_major = np.repeat(np.repeat(cell.argmax(axis=0), 2, axis=0), 2, axis=1)
    cell_empty = np.repeat(np.repeat(cell.sum(axis=0) == 0, 2, axis=0), 2, axis=1)
    raster = np.where(sub.sum(axis=0) > 0, sub.argmax(axis=0), cell_major)
    return np.ma.masked_where(cell_empty, raster), int((cell.sum(axis=0) == 0).sum())


def _plot_markers(model: Model, path: Path) -> None:
    """The material field from the markers on the vertical section (x-y in 2D; in 3D x-z through the
    mid-plane, the markers of the one-cell slab around it), at twice the grid resolution; cells no
    marker reaches are left white and counted in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap

    grid, markers, materials = model.grid, model.markers, model.materials
    x = markers.positions.numpy()
    ids = markers.material.numpy()
    across = 1
    if grid.dim == 3:
        ymid = grid.origin[1] + 0.5 * grid.extent[1]
        keep = np.abs(x[:, 1] - ymid) <= 0.5 * grid.spacing[1]
        x, ids, across = x[keep][:, [0, 2]], ids[keep], 2
    n = len(materials)
    box = ((grid.lower[0], grid.upper[0]), (grid.lower[across], grid.upper[across]))
    raster, empty = _material_raster(x, ids, n, (2 * grid.cells[0], 2 * grid.cells[across]), box)
    cmap = ListedColormap(plt.get_cmap("viridis")(np.linspace(0.0, 1.0, n))).with_extremes(bad="white")  # perceptually uniform
    norm = BoundaryNorm(np.arange(-0.5, n + 0.5), cmap.N)
    width = 6.0
    fig, ax = plt.subplots(figsize=(width + 1.5, width * grid.extent[across] / grid.extent[0]), constrained_layout=True)
    image = ax.imshow(raster.T, origin="lower", extent=(*box[0], *box[1]), cmap=cmap, norm=norm,
                      interpolation="nearest", aspect="equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("xyz"[across] + " [m]")
    title = f"step {model.iteration}, t = {_format_time(model.time)}"
    if empty:
        title += f", {empty} cell(s) without markers"
    ax.set_title(title)
    bar = fig.colorbar(image, ax=ax, ticks=range(n), shrink=0.8)
    bar.ax.set_yticklabels(materials.names)
    fig.savefig(path, dpi=100)
    plt.close(fig)
