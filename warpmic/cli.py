"""The ``warpmic`` command: run a registered scene or any scene script, list the scenes.

    warpmic list
    warpmic run falling-block [--device cpu|cuda] [--steps N] [--until T] [--out DIR] [-- extra scene args]
    warpmic bench advection|stokes|transfer|stages|rayleigh-taylor|stability|falling-block [-- benchmark args]
    warpmic run path/to/scene.py [...]
    python -m warpmic ...

A scene is an example script with a ``main(argv)`` function taking at least ``--device``, ``--steps``
and ``--out`` (and ``--until`` where it has a stop time, in the script's own time unit, see its
docstring); ``warpmic run`` forwards those options and anything after ``--`` to it.
"""

from __future__ import annotations

import argparse
import importlib.util
import runpy
import sys
from pathlib import Path

from .simulation import Simulation

__all__ = ["main", "SCENES", "scene_path"]

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

# benchmark suite -> script in benchmarks/ (each takes --device where it makes sense; see its docstring)
SUITES: dict[str, str] = {
    "advection": "advection.py",
    "stokes": "stokes.py",
    "transfer": "transfer.py",
    "stages": "model_stages.py",
    "rayleigh-taylor": "rayleigh_taylor.py",
    "stability": "stability.py",
    "falling-block": "falling_block.py",
}

# scene name -> script in examples/
SCENES: dict[str, str] = {
    "falling-block": "falling_block.py",
    "rotating-disk": "rotating_disk.py",
    "rayleigh-taylor": "rayleigh_taylor.py",
    "sinking-sphere": "sinking_sphere.py",
}


def scene_path(scene: str) -> Path:
    """The script of a registered scene name, or ``scene`` itself when it is a path to a .py file."""
    if scene in SCENES:
        path = EXAMPLES / SCENES[scene]
        if not path.is_file():
            raise SystemExit(f"warpmic: scene {scene!r} needs {path}, which is missing (the examples/ folder ships "
                             "with the source tree: run from a checkout, or give the script's path)")
        return path
    path = Path(scene)
    if path.suffix == ".py":
        if not path.is_file():
            raise SystemExit(f"warpmic: no such script: {scene}")
        return path
    raise SystemExit(f"warpmic: unknown scene {scene!r}; known scenes: {', '.join(SCENES)} (or give a script.py)")


def _summary_line(path: Path) -> str:
    """The first line of a script's docstring, without importing it."""
    import ast

    try:
        doc = ast.get_docstring(ast.parse(path.read_text()))
    except (OSError, SyntaxError):
        doc = None
    return (doc or "").strip().split("\n")[0]


def run_script(path: Path, argv: list[str]):
    """Run ``path``'s ``main(argv)`` (or the script as ``__main__`` with ``sys.argv`` set)."""
    spec = importlib.util.spec_from_file_location(f"warpmic_scene_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if hasattr(module, "main"):
        return module.main(argv)
    saved = sys.argv
    sys.argv = [str(path), *argv]
    try:
        return runpy.run_path(str(path), run_name="__main__")
    finally:
        sys.argv = saved


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="warpmic", description="Marker-in-cell geodynamic modelling on NVIDIA Warp.")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("list", help="list the registered scenes and benchmark suites")
    bench = commands.add_parser("bench", help="run a benchmark suite from benchmarks/ (results in benchmarks/results/)")
    bench.add_argument("suite", help=f"one of {', '.join(SUITES)}")
    run = commands.add_parser("run", help="run a scene (a registered name or a script.py)")
    run.add_argument("scene", help=f"one of {', '.join(SCENES)}, or a path to a scene script")
    run.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: CUDA when present, else CPU)")
    run.add_argument("--steps", type=int, default=None, help="stop after this many steps")
    run.add_argument("--until", type=float, default=None, help="stop at this model time (the scene's unit)")
    run.add_argument("--out", default=None, help="output directory (default: the scene's)")
    run.add_argument("--checkpoint-every", type=int, default=None,
                     help="write a checkpoint every N steps (into OUT/checkpoints) for simulations the scene starts")
    restart = commands.add_parser("restart", help="continue a run from its checkpoint (a file, or a folder: its newest)")
    restart.add_argument("checkpoint", help="checkpoint_NNNNNN.npz, or the folder holding them")
    restart.add_argument("--device", default=None, help="where to continue (default: the device it was saved from)")
    restart.add_argument("--steps", type=int, default=None, help="run this many more steps")
    restart.add_argument("--until", type=float, default=None, help="stop at this model time [s, the model's unit]")
    restart.add_argument("--out", default=None, help="output directory (default: the run's own)")
    restart.add_argument("--checkpoint-every", type=int, default=None, help="checkpoint interval (default: as saved)")
    parser.epilog = "Options after a lone -- go to the scene unchanged, e.g. warpmic run falling-block -- --cells 128"
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = []
    if "--" in argv:  # everything after a lone -- belongs to the scene
        cut = argv.index("--")
        argv, extra = argv[:cut], argv[cut + 1:]
    args = _parser().parse_args(argv)
    if args.command == "list":
        width = max(len(name) for name in (*SCENES, *SUITES))
        print("scenes (warpmic run NAME):")
        for name, script in SCENES.items():
            path = EXAMPLES / script
            print(f"  {name:<{width}}  {_summary_line(path) if path.is_file() else '(script missing)'}")
        print("benchmark suites (warpmic bench NAME):")
        for name, script in SUITES.items():
            path = BENCHMARKS / script
            print(f"  {name:<{width}}  {_summary_line(path) if path.is_file() else '(script missing)'}")
        return 0
    if args.command == "bench":
        if args.suite not in SUITES:
            raise SystemExit(f"warpmic: unknown benchmark suite {args.suite!r}; known: {', '.join(SUITES)}")
        path = BENCHMARKS / SUITES[args.suite]
        if not path.is_file():
            raise SystemExit(f"warpmic: suite {args.suite!r} needs {path}, which is missing (benchmarks/ ships with "
                             "the source tree: run from a checkout)")
        saved = sys.argv
        sys.argv = [str(path), *extra]
        try:  # as __main__: the benchmark scripts parse sys.argv themselves
            runpy.run_path(str(path), run_name="__main__")
        finally:
            sys.argv = saved
        return 0
    if args.command == "restart":
        return _restart(args)
    path = scene_path(args.scene)
    if args.checkpoint_every is not None:
        if args.checkpoint_every < 1:
            raise SystemExit(f"warpmic: --checkpoint-every must be a positive number of steps, got {args.checkpoint_every}")
        Simulation.default_checkpoint_every = args.checkpoint_every
    forwarded = []
    for option in ("device", "steps", "until", "out"):
        value = getattr(args, option)
        if value is not None:
            forwarded += [f"--{option}", str(value)]
    try:
        run_script(path, forwarded + extra)
    finally:
        Simulation.default_checkpoint_every = None
    return 0


def _restart(args) -> int:
    """``warpmic restart``: the saved simulation, continued (scene callbacks are not saved, so a
    scene's own summary is not rewritten; the diagnostics, frames and checkpoints go on)."""
    from .checkpoint import load

    saved = load(args.checkpoint)
    options = {}
    if args.steps is not None:
        if args.steps < 0:
            raise SystemExit(f"warpmic: --steps must be non-negative, got {args.steps}")
        options["stop_iteration"] = int(saved.iteration) + args.steps
    if args.until is not None:
        options["stop_time"] = args.until
    if args.out is not None:
        options["output_dir"] = args.out
    if args.checkpoint_every is not None:
        options["checkpoint_every"] = args.checkpoint_every
    sim = Simulation.restart(saved, device=args.device, **options)  # read once: a checkpoint holds every marker
    sim.run()
    model = sim.model
    print(f"restarted from {saved.path} (step {saved.iteration}): now step {model.iteration}, t = {model.time:.6g}, "
          f"on {model.grid.device}; stopped: {sim.stop_reason}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
