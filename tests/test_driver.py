"""The one training driver (train.driver) behind both commands, and the import graph of the training side.

`python -m train.trpo` and `python -m train.experiments` train through `driver.train` on an env from
`driver.training_env`: the same settings and seed give the same checkpoint, byte for byte. The learner imports
neither a command nor the grasp env (a fresh interpreter's sys.modules)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from train import checkpoint as ckpt
from train import cli, config, driver
from train.experiments import Runner

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def fast_compile():
    """XLA's fast-compile mode for the tiny trainings (as test_reliability.py); restored afterwards."""
    import jax

    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", before)


@pytest.mark.slow
def test_cli_and_experiments_train_the_same_through_the_driver(tmp_path, monkeypatch):
    calls = []
    real = driver.train

    def spy(env, training, run_dir, *args, **kw):
        calls.append((env, training))
        return real(env, training, run_dir, *args, **kw)

    monkeypatch.setattr(driver, "train", spy)
    out = tmp_path / "cli"
    cli.main(["--objects", "donut", "--preset", "tiny", "--num-envs", "4", "--iterations", "1", "--fixed-pregrasps",
              "0", "--trpo-preset", "baselines", "--max-kl", "0.001", "--no-eval", "--no-progress",
              "--checkpoint-every", "1", "--out", str(out)])
    exp = config.QUICK.replace(out=str(tmp_path / "exp"), num_envs=4, iterations=1, columns=("C",),
                               checkpoint_every=1)
    training, paired = Runner(exp).multi_training("donut", 2, "C", True, False)
    assert not paired
    (env_cli, tr_cli), (env_exp, tr_exp) = calls
    assert env_cli is env_exp                      # one env (and one compiled program) for both
    assert tr_cli.config == tr_exp.config and tr_cli.seed == tr_exp.seed == 0
    a = ckpt.latest(out / "checkpoints")
    b = ckpt.latest(Path(training["record"]["run_dir"]) / "checkpoints")
    assert a.name == b.name == "ckpt_00000001.msgpack"
    assert a.read_bytes() == b.read_bytes()


def test_learner_and_experiment_library_import_no_command(tmp_path):
    """Importing the learner, and writing a checkpoint (its uses of mjx_grasp: the stdlib-only mjx_grasp.io and
    the jax-only rollout helper mjx_grasp.acting), loads no command, no grasp env and no MuJoCo; importing the
    experiment library after it loads neither command (one fresh interpreter for both: ~10 s of imports each)."""
    code = ("import sys, numpy as np, train.trpo, train.networks, train.normalize, train.cg; "
            "from train import checkpoint; "
            f"checkpoint.save({str(tmp_path)!r}, 1, {{'w': np.zeros(3)}}); "
            "bad = sorted(m for m in sys.modules if (m.startswith('mjx_grasp') and m not in ('mjx_grasp', "
            "'mjx_grasp.io', 'mjx_grasp.acting')) or m.split('.')[0] == 'mujoco' or m in "
            "('train.cli', 'train.run', 'train.experiments', 'train.experiments.cli', 'train.config')); "
            "print(bad); "
            "import train.experiments; print('train.experiments.cli' in sys.modules, 'train.cli' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 0, r.stderr
    learner, experiments = r.stdout.strip().splitlines()[-2:]
    assert learner == "[]"
    assert experiments.split() == ["False", "False"]
