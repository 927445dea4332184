"""Replayable launches for the CPU, where CUDA graphs do not exist.

A V-cycle launches the same kernels with the same arguments every time it is applied (the buffers
are fixed and the scalars change only when the hierarchy is refreshed): the condition under which
it is captured in a CUDA graph on the GPU. On the CPU, :func:`recording` keeps each operation of
one application as a replayable command (``wp.launch(..., record_cmd=True)``: the arguments are
packed once), and later applications replay the list, which skips Warp's per-launch argument
packing (about a quarter of a multigrid solve's time on the CPU at 128²). The replay runs the same
kernels on the same arrays, so results are bitwise those of plain launches.
"""

from __future__ import annotations

import contextlib
from typing import Callable

import warp as wp

_tape: list[Callable[[], None]] | None = None


@contextlib.contextmanager
def recording(tape: list):
    """Within the block, every operation issued through this module runs and is appended to ``tape``."""
    global _tape
    previous, _tape = _tape, tape
    try:
        yield tape
    finally:
        _tape = previous


def launch(kernel, dim, inputs, device) -> None:
    if _tape is None:
        wp.launch(kernel, dim=dim, inputs=inputs, device=device)
        return
    command = wp.launch(kernel, dim=dim, inputs=inputs, device=device, record_cmd=True)
    command.launch()
    _tape.append(command.launch)


def run(operation: Callable[[], None]) -> None:
    """A non-launch operation (copy, fill, reduction into a device array): runs, and is recorded."""
    operation()
    if _tape is not None:
        _tape.append(operation)
