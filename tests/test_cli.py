"""`python -m train.trpo` end to end on a tiny config: outputs, test evaluation, exact resume, bad flags."""

import csv
import json

import numpy as np
import pytest

from train import cli

TINY = ["--objects", "donut", "--preset", "tiny", "--num-envs", "4", "--no-progress", "--checkpoint-every", "1"]


@pytest.fixture(scope="module", autouse=True)
def fast_compile():
    """XLA's fast-compile mode for this module's tiny trainings (as `train.experiments --quick` uses it): about
    half the compile time of each program on CPU, and compile is nearly all of a tiny run. Restored afterwards,
    since pytest-xdist runs other test files in the same process."""
    import jax

    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", before)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    summary = cli.main(TINY + ["--iterations", "3", "--eval-max", "16", "--time-limit", "100000", "--out", str(out)])
    return out, summary


@pytest.mark.slow
def test_cli_writes_checkpoint_csv_plot_and_eval(uninterrupted):
    out, summary = uninterrupted
    for name in ("args.json", "metrics.csv", "learning_curve.png", "eval.json", "eval.md", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    assert list((out / "checkpoints").iterdir())
    assert list((out / "tb").iterdir())
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert {"success", "episode_return", "kl", "env/reward/drop/last"} <= set(rows[0])
    (res,) = json.loads((out / "eval.json").read_text())
    assert res["object"] == "donut" and res["n"] == 16  # the first 16 test pre-grasps, once each
    assert 0 <= res["ci95_low"] <= res["success_rate"] <= res["ci95_high"] <= 1
    # the untrained policy is evaluated on the same pre-grasps, for the "before -> after" line
    (before,) = summary["test_untrained"]
    assert before["n"] == res["n"] and before["object"] == res["object"]
    assert summary["iterations_done"] == 3   # --time-limit not reached


@pytest.mark.slow
def test_resume_equals_uninterrupted(uninterrupted, tmp_path):
    full, _ = uninterrupted
    cli.main(TINY + ["--iterations", "2", "--out", str(tmp_path), "--no-eval"])
    cli.main(["--resume", str(tmp_path), "--iterations", "3", "--no-eval"])
    a = list(csv.DictReader(open(full / "metrics.csv")))
    b = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert len(a) == len(b) == 3
    for ra, rb in zip(a, b):
        for key in ("episode_return", "success", "kl", "value_loss", "entropy"):
            np.testing.assert_allclose(float(ra[key]), float(rb[key]), rtol=1e-6, atol=1e-7, err_msg=key)


@pytest.mark.parametrize("argv, message", [
    (["--objects", "spoon"], "unknown object 'spoon'"),
    (["--num-envs", "0"], "--num-envs must be >= 1"),
    (["--iterations", "-1"], "--iterations must be >= 1"),
    (["--preset", "huge"], "unknown --preset"),
    (["--objects", "donut", "drill", "--num-envs", "3"], "multiple of the number of objects"),
    (["--objects", "donut", "drill", "--num-runs", "2"], "--num-runs > 1 needs a single object"),
    (["--max-pairs", "-2"], "--max-pairs must be -1"),
])
def test_bad_flags_fail_fast(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv + ["--out", "/nonexistent/never-written"])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
