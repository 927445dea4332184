"""The warpmic command: scene and benchmark-suite listing, and a benchmark run through it."""

import pytest

from warpmic import cli


def test_list_names_scenes_and_suites(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in (*cli.SCENES, *cli.SUITES):
        assert name in out
    for name, script in cli.SUITES.items():
        assert (cli.BENCHMARKS / script).is_file(), name


def test_bench_runs_a_suite_and_rejects_an_unknown_one(tmp_path):
    with pytest.raises(SystemExit, match="unknown benchmark suite 'nope'"):
        cli.main(["bench", "nope"])
    cli.main(["bench", "stages", "--", "--device", "cpu", "--sizes2d", "8", "--sizes3d", "--steps", "1",
              "--method", "direct", "--dtypes", "float64", "--out", str(tmp_path)])
    written = sorted(p.name for p in tmp_path.iterdir())
    assert any(name.startswith("model_stages_cpu_") and name.endswith(".csv") for name in written), written


def test_run_with_checkpoints_then_restart_continues(tmp_path, capsys):
    """warpmic run --checkpoint-every writes checkpoints from the scene's own Simulation;
    warpmic restart continues the run from the newest, appending to its diagnostics."""
    import csv

    from warpmic import checkpoint as ck

    out = tmp_path / "fb"
    cli.main(["run", "falling-block", "--device", "cpu", "--steps", "4", "--out", str(out), "--checkpoint-every", "2",
              "--", "--cells", "16", "--per-cell", "2"])
    assert [p.name for p in ck.checkpoints_in(out / "checkpoints")] == ["checkpoint_000002.npz", "checkpoint_000004.npz"]
    assert cli.Simulation.default_checkpoint_every is None  # the default does not outlive the command
    capsys.readouterr()
    assert cli.main(["restart", str(out / "checkpoints"), "--steps", "3"]) == 0
    assert "now step 7" in capsys.readouterr().out
    rows = list(csv.DictReader((out / "diagnostics.csv").open()))
    assert [int(r["iteration"]) for r in rows] == list(range(1, 8))
    with pytest.raises(SystemExit, match="--steps must be non-negative"):
        cli.main(["restart", str(out / "checkpoints"), "--steps", "-1"])
    with pytest.raises(ck.CheckpointError):
        cli.main(["restart", str(tmp_path / "nothing-here")])
