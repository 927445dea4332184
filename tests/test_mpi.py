"""The MPI tests: the scripts of tests/mpi/ under `mpiexec -n 2` and `-n 4` (CPU ranks, tiny grids).

Each script asserts on every rank and reports every failed check by what differed (see its docstring for what
it checks and which broken code it catches); a script's test fails with those lines. The scripts of one rank
count run in one launch (tests/mpi/_batch.py: Python, Warp and the kernel modules start once per launch, not
once per script), 2 ranks first: on a cold cache its two ranks compile the kernels side by side, so that the
4-rank launch loads them (the ranks of one launch never all JIT-compile the same modules at once on more
ranks than cores). RANKS says which scripts run at which counts, and why.
Skipped, saying so, only where mpi4py or mpiexec is missing (`pip install -e ".[mpi]"` brings both).
"""

import csv
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / "tests" / "mpi"
# the mpich wheel puts mpiexec beside the interpreter, which a venv's PATH may not show
_BESIDE = Path(sys.executable).parent / "mpiexec"
MPIEXEC = str(_BESIDE) if _BESIDE.exists() else shutil.which("mpiexec")

try:
    import mpi4py  # noqa: F401

    HAVE_MPI4PY = True
except ImportError:
    HAVE_MPI4PY = False

needs_mpi = pytest.mark.skipif(
    not (HAVE_MPI4PY and MPIEXEC),
    reason="MPI tests need mpi4py and mpiexec on PATH: pip install -e '.[mpi]' (mpi4py + mpich)",
)

def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["WARPMIC_DEVICE"] = os.environ.get("WARPMIC_MPI_DEVICE", "cpu")  # WARPMIC_MPI_DEVICE=cuda: the CUDA path
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _run(command: list[str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(command, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)  # CI has no standard input; mpiexec forwards it to rank 0


def _run_together(*commands: list[str], timeout: float) -> list[subprocess.CompletedProcess]:
    """``commands`` started at once, each as :func:`_run` (a one-rank reference run beside the 2-rank run: alone,
    the one process would leave a core of the 2-core CI machine idle)."""
    with ThreadPoolExecutor(len(commands)) as pool:
        return list(pool.map(lambda command: _run(command, timeout), commands))


# What each script checks: its docstring. The rank counts each runs at (CI time: on the 2-core CI machine a 4-rank
# launch runs at half speed, and every rank also runs the one-rank reference; measured per script under
# tests/mpi/_batch.py, whose end line gives each script's wall and CPU seconds):
# - 2 and 4 ranks: the scripts whose 4-rank layouts check what no 2-rank layout can: a 2x2 split's corners (halos
#   and scatter sums at block corners, markers crossing a corner, the corner node shared by four .pvtr pieces, a
#   marker fill rounding across two faces, the APT's cross-derivative stencils reading a diagonal block, the whole
#   MIC loop of falling_block.py on 2x2, checkpoints redistributed over four blocks), a block with neighbours on
#   both sides of an axis, 3D splits over two axes (edges), a marker two blocks away (dims[0] = 4), coarse multigrid
#   levels over 4 blocks along one axis and their iteration counts, population control where four blocks meet (3D
#   (1, 2, 2): the flow converges on the line of the four blocks' common edge);
# - 2 ranks only: the model-level scripts (wm.Model, wm.Simulation, the temperature stage, rheology): what they add
#   to the unit scripts -- reductions over the ranks (dt, diagnostics, Nusselt sums, CG and Picard residuals),
#   per-rank files and restarts, migration and warm starts inside a model step, fields migrated with their
#   markers -- shows on 2 ranks, and the corner/edge/4-block pieces they are built of (halo exchange, scatter,
#   migration, APT, multigrid) are the unit scripts' above at 4 ranks. Each still runs at 4 by hand:
#   `mpiexec -n 4 python -m mpi4py tests/mpi/SCRIPT` (CPU seconds at 4 ranks, 2026-12-16: thermal_convection 38,
#   visco_elastic 36, model_falling_block 19, simulation 19: about a minute of CI on 2 cores);
# - 1 rank (a plain process: MPI's one-rank world, the decomposition's one-block path with a real communicator):
#   the cheap scripts that have one-rank branches of their own (refusals, census and file checks).
RANKS = {
    "marker_fill.py": (1, 2, 4), "halo_exchange.py": (1, 2, 4), "migration.py": (1, 2, 4), "parallel_vtk.py": (1, 2, 4),
    "checkpoint.py": (1, 2, 4), "stokes_pt.py": (2, 4), "stokes_multigrid.py": (2, 4), "population.py": (2, 4),
    "falling_block.py": (2, 4), "model_falling_block.py": (2,), "simulation.py": (2,), "thermal_convection.py": (2,),
    "visco_elastic.py": (2,),
}
SCRIPT_NAMES = list(RANKS)
# the 2-rank launch first: its two ranks compile (cold cache) what the 4-rank one then loads
CASES = [(script, ranks) for ranks in (2, 4, 1) for script in SCRIPT_NAMES if ranks in RANKS[script]]
_launched: dict[int, dict[str, tuple[str, str]]] = {}


def _launch(scripts: list[str], ranks: int) -> dict[str, tuple[str, str]]:
    """{script: (exit code or why it has none, its output)} of one launch of tests/mpi/_batch.py running
    ``scripts`` one after the other on ``ranks`` ranks (1: a plain process)."""
    batch = str(SCRIPTS / "_batch.py")
    # python -m mpi4py: an exception on one rank aborts the job instead of leaving the others waiting
    command = [sys.executable, batch] if ranks == 1 else [MPIEXEC, "-n", str(ranks), sys.executable, "-m", "mpi4py", batch]
    try:
        result = _run([*command, *scripts], timeout=1800)
        stdout, stderr, rc = result.stdout, result.stderr, result.returncode
    except subprocess.TimeoutExpired as late:
        stdout, stderr, rc = late.stdout or "", late.stderr or "", "timeout (1800 s)"
        stdout, stderr = (s.decode() if isinstance(s, bytes) else s for s in (stdout, stderr))
    out: dict[str, tuple[str, str]] = {}
    aborted = None
    for name in scripts:
        begin, end = f"=== {name} begin\n", f"=== {name} end "
        if begin not in stdout:
            out[name] = (f"not run: the launch stopped in {aborted} (exit {rc})" if aborted else
                         f"not run: the launch exited {rc}", stdout + stderr)
            continue
        text = stdout.split(begin, 1)[1]
        if end not in text:
            aborted = name
            out[name] = (f"no verdict: the launch stopped in it (exit {rc})", text + "\n" + stderr)
            continue
        body, code = text.split(end, 1)
        verdict = code.split("\n", 1)[0].split(" ", 1)  # "CODE (W s wall, C s CPU over the ranks)"
        out[name] = (verdict[0], body + " ".join(verdict[1:]))
    if rc != 0 and aborted is None:  # every script ended, yet the launch failed (at MPI_Finalize, say): all fail
        out = {name: (f"the launch exited {rc} after the scripts", stdout + stderr) for name in out}
    return out


def run_script(name: str, ranks: int, selected: list[str]) -> None:
    """The verdict of ``name`` on ``ranks`` ranks, from the one launch of every selected script at that count."""
    if ranks not in _launched:
        _launched[ranks] = _launch(selected, ranks)
    code, output = _launched[ranks].get(name) or _launch([name], ranks)[name]
    where = f"mpiexec -n {ranks}" if ranks > 1 else "one process"
    assert code == "0", f"{where} {name}: {code}\n{output}"
    assert f"OK on {ranks} rank(s)" in output, output


@pytest.fixture
def selected_scripts(request):
    """The scripts at each rank count that this session runs (so that -k or one test id launches only those)."""
    chosen: dict[int, list[str]] = {}
    for item in request.session.items:
        if getattr(item, "originalname", None) == "test_mpi_script":
            chosen.setdefault(item.callspec.params["ranks"], []).append(item.callspec.params["script"])
    return chosen


@needs_mpi
@pytest.mark.parametrize("script, ranks", CASES, ids=[f"{s}-{r}" for s, r in CASES])
def test_mpi_script(script, ranks, selected_scripts):
    run_script(script, ranks, selected_scripts.get(ranks, [script]))


@needs_mpi
def test_warpmic_run_ranks_starts_mpiexec():
    """`warpmic run SCRIPT --ranks 2 -- --expect 2` runs the script on 2 ranks (the script checks it sees 2 and
    exchanges a halo); a registered scene is refused with exit 2 and a one-line reason."""
    script = str(SCRIPTS / "ranks_command.py")
    result, refused = _run_together([sys.executable, "-m", "warpmic", "run", script, "--ranks", "2", "--", "--expect", "2"],
                                    [sys.executable, "-m", "warpmic", "run", "shear-band", "--ranks", "2"], timeout=300)
    assert result.returncode == 0 and "ranks_command: OK on 2 rank(s)" in result.stdout, result.stdout + result.stderr
    assert refused.returncode == 2 and "cannot run over MPI ranks" in refused.stderr, refused.stderr
    assert "plasticity" in refused.stderr, refused.stderr


def _diagnostics(folder: Path) -> dict[str, np.ndarray]:
    with open(folder / "diagnostics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {name: np.array([float(r[name]) for r in rows]) for name in rows[0]}


@needs_mpi
def test_warpmic_run_falling_block_over_ranks(tmp_path):
    """`warpmic run falling-block --ranks 2 --steps 3 -- --cells 32` (mpiexec started by the command) ends with the
    diagnostics of the one-rank run: time, dt and v_rms to 1e-7 (the one-rank direct solve against the multigrid
    over the ranks to rtol 1e-8: measured 3e-9), the same marker count and per-cell census, and the block velocity
    of the summary to 1e-7. It writes one diagnostics.csv, run.log (the layout in its header) and a .pvtr of two
    pieces, and no per-rank copies. Catches: Markers.fill on a block placing other markers than the one-rank fill
    (v_rms differs at 1e-3), a block velocity or marker count of rank 0's block only, diagnostics not reduced over
    the ranks, the scene not decomposed (one rank's run twice: the layout missing from run.log)."""
    scene = ["--", "--cells", "32"]
    one, two = _run_together(
        [sys.executable, "-m", "warpmic", "run", "falling-block", "--steps", "3", "--vtk-every", "3",
         "--out", str(tmp_path / "one"), *scene],
        [sys.executable, "-m", "warpmic", "run", "falling-block", "--ranks", "2", "--steps", "3", "--vtk-every",
         "3", "--out", str(tmp_path / "two"), *scene], timeout=600)
    assert one.returncode == 0, one.stdout + one.stderr
    assert two.returncode == 0, two.stdout + two.stderr
    assert two.stdout.count("3 steps to t = ") == 1, two.stdout  # rank 0 alone reports
    a, b = _diagnostics(tmp_path / "one"), _diagnostics(tmp_path / "two")
    assert set(a) == set(b) and len(a["vrms [cm/yr]"]) == len(b["vrms [cm/yr]"]) == 3, (sorted(a), sorted(b))
    for name in ("time [Myr]", "dt [Myr]", "vrms [cm/yr]"):
        np.testing.assert_allclose(b[name], a[name], rtol=1e-7, atol=0.0, err_msg=name)
    for name in ("marker_count", "empty_cells", "min_per_cell", "max_per_cell", "markers_added", "markers_removed"):
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    s1 = json.loads((tmp_path / "one" / "falling_block.json").read_text())
    s2 = json.loads((tmp_path / "two" / "falling_block.json").read_text())
    assert s2["markers"] == s1["markers"] == 32 * 32 * 16
    for key in ("block_velocity_start_cm_per_yr", "block_velocity_end_cm_per_yr", "time_myr"):
        assert abs(s2[key] - s1[key]) <= 1e-7 * abs(s1[key]), (key, s1[key], s2[key])
    log = (tmp_path / "two" / "run.log").read_text()
    assert "2 MPI ranks" in log and "over cells [32, 32]" in log, log
    pieces = sorted(p.name for p in (tmp_path / "two" / "vtk").iterdir())
    assert pieces == ["grid_000003.pvtr", "grid_000003_0000.vtr", "grid_000003_0001.vtr"], pieces
    assert not list((tmp_path / "two").glob("rank_*")), "per-rank output folders besides the checkpoints"


@needs_mpi
def test_warpmic_run_thermal_convection_over_ranks(tmp_path):
    """`warpmic run thermal-convection --ranks 2 --steps 4 -- --cells 16` (Blankenbach 1a, the temperature stage and
    population control over the ranks) ends with the one-rank diagnostics: time, dt, v_rms, Nu (top, bottom) and the
    mean T to 1e-5 relative (Stokes to rtol 1e-6 on both: measured 2e-7), the same marker census, and the summary's
    Nu and v_rms to 1e-5; rank 0 alone writes diagnostics.csv and thermal_convection.json/.png. Catches the scene's
    grid not decomposed (no layout in run.log), Nu or v_rms of one rank's block, diagnostics not reduced."""
    scene = ["--", "--cells", "16"]
    one, two = _run_together(
        [sys.executable, "-m", "warpmic", "run", "thermal-convection", "--steps", "4", "--out", str(tmp_path / "one"),
         *scene],
        [sys.executable, "-m", "warpmic", "run", "thermal-convection", "--ranks", "2", "--steps", "4", "--out",
         str(tmp_path / "two"), *scene], timeout=600)
    assert one.returncode == 0, one.stdout + one.stderr
    assert two.returncode == 0, two.stdout + two.stderr
    assert two.stdout.count("4 steps to t = ") == 1, two.stdout  # rank 0 alone reports
    a, b = _diagnostics(tmp_path / "one"), _diagnostics(tmp_path / "two")
    assert set(a) == set(b) and len(a["vrms"]) == len(b["vrms"]) == 4, (sorted(a), sorted(b))
    for name in ("time", "dt", "vrms", "nusselt", "nusselt_bottom", "mean_temperature"):
        np.testing.assert_allclose(b[name], a[name], rtol=1e-5, atol=0.0, err_msg=name)
    for name in ("marker_count", "empty_cells", "min_per_cell", "max_per_cell", "markers_added", "markers_removed"):
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    s1 = json.loads((tmp_path / "one" / "thermal_convection.json").read_text())
    s2 = json.loads((tmp_path / "two" / "thermal_convection.json").read_text())
    assert s1["cells"] == s2["cells"] == [16, 16] and s2["markers_per_cell"] == s1["markers_per_cell"] == 16
    for key in ("nusselt", "vrms", "time"):
        assert abs(s2[key] - s1[key]) <= 1e-5 * abs(s1[key]), (key, s1[key], s2[key])
    log = (tmp_path / "two" / "run.log").read_text()
    assert "2 MPI ranks" in log and "over cells [16, 16]" in log, log
    assert (tmp_path / "two" / "thermal_convection.png").is_file()
