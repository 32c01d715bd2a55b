"""`python -m train.trpo`'s flags and inputs, checked before anything compiles: bad flags, an unusable --out, a
--resume without a checkpoint, a damaged pre-grasp file, the help text, a quiet import. End-to-end trainings
(outputs, resume, fall-back, a user's mesh) are in test_reliability.py."""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from train import cli, config

TINY = ["--objects", "donut", "--preset", "tiny", "--num-envs", "4", "--no-progress", "--checkpoint-every", "1",
        "--fixed-pregrasps", "0"]


@pytest.fixture
def no_training(monkeypatch):
    """cli.run replaced by a recorder: a test that reaches it without meaning to fails, and nothing compiles."""
    calls = []

    def fake_run(config, launch):
        calls.append((config, launch))
        return {}
    monkeypatch.setattr(cli, "run", fake_run)
    return calls


@pytest.mark.parametrize("argv, message", [
    (["--objects", "spoon"], "unknown object 'spoon'"),
    (["--num-envs", "0"], "--num-envs must be >= 1"),
    (["--iterations", "-1"], "--iterations must be >= 1"),
    (["--preset", "huge"], "unknown --preset"),
    (["--objects", "donut", "drill", "--num-envs", "3"], "multiple of the number of objects"),
    (["--objects", "donut", "drill", "--num-runs", "2"], "--num-runs > 1 needs a single object"),
    (["--max-pairs", "-2"], "--max-pairs must be -1"),
    (["--num-envs", "48", "--fixed-pregrasps", "32"], "must be a multiple of it"),
    (["--start-fresh"], "--start-fresh goes with --resume"),
    (["--mesh", "x.obj", "--objects", "drill"], "leave out --objects"),
    (["--mass", "0.2"], "go with --mesh"),
])
def test_bad_flags_fail_fast(argv, message, capsys, no_training):
    with pytest.raises(SystemExit) as e:
        cli.main(argv + ["--out", "/nonexistent/never-written"])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not no_training


def test_help_is_generated_from_the_defaults_the_code_uses(capsys, monkeypatch, no_training, tmp_path):
    """Issue 20: --help said the CPU default is 16 envs while the code used 32."""
    monkeypatch.setattr(config, "CPU_DEMO", config.CPU_DEMO.replace(num_envs=24, fixed_pregrasps=8))
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "parallel episodes per run (CPU 24, GPU 4096)" in text
    assert f"(CPU {config.CPU_DEMO.iterations}, GPU {config.GPU_PAPER.iterations})" in text
    assert "16" not in text.split("--num-envs")[1].split("--iterations")[0]
    cli.main(["--out", str(tmp_path / "x")])     # and the same preset is what a CPU run resolves to
    ((c, launch),) = no_training
    assert c == config.CPU_DEMO and launch.out == str(tmp_path / "x") and not launch.resume


def _unusable_outs(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    ro = tmp_path / "read_only"
    ro.mkdir()
    ro.chmod(0o555)
    ro_out = ro / "run"
    try:   # root writes into a 0555 folder anyway: then use a place the kernel refuses to everyone
        (ro / "probe").mkdir()
        (ro / "probe").rmdir()
        ro_out = Path("/sys/mjx-grasp-test/run")
    except OSError:
        pass
    return {"existing file": (a_file, "exists and is not a directory"),
            "below a file": (a_file / "run", "is a file, not a directory"),
            "read-only": (ro_out, "cannot write there")}


@pytest.mark.parametrize("case", ["existing file", "below a file", "read-only"])
def test_unusable_out_is_one_line_before_any_compile(case, tmp_path, capsys, no_training):
    out, reason = _unusable_outs(tmp_path)[case]
    with pytest.raises(SystemExit) as e:
        cli.main(TINY + ["--out", str(out)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and reason in err[0], err
    assert not no_training      # refused in flag resolution: no env built, nothing compiled


def test_resume_without_checkpoint_is_an_error_unless_start_fresh(tmp_path, capsys, no_training):
    """Issue 20: `--resume DIR` with no checkpoint silently trained from iteration 0 and overwrote summary.json."""
    run = tmp_path / "run"
    run.mkdir()
    args = {"objects": ["donut"], "preset": "tiny", "num_envs": 4, "trpo_preset": "demo", "contacts": True,
            "noise": False, "num_runs": 1, "seed": 0, "fixed_pregrasps": 0, "eval": False, "max_kl": None}
    (run / "args.json").write_text(json.dumps(args))
    (run / "summary.json").write_text('{"earlier": true}')
    with pytest.raises(SystemExit) as e:
        cli.main(["--resume", str(run)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert str(run) in err and "no checkpoint" in err and "--start-fresh" in err
    assert not no_training and json.loads((run / "summary.json").read_text()) == {"earlier": True}
    cli.main(["--resume", str(run), "--start-fresh", "--eval", "--num-envs", "8"])
    ((c, launch),) = no_training
    assert launch.resume and launch.out == str(run) and launch.resume_from is None and c.num_envs == 4
    assert c.eval is True        # a steering flag given anew counts, even at its default value
    assert c.max_kl is None      # a saved None keeps its meaning ("the preset's"), not the CPU default
    assert (c.impl, c.max_pairs) == ("jax", -1)       # fields args.json predates: their old behaviour
    assert c.iterations == config.CPU_DEMO.iterations  # neither saved nor given: the preset's


def test_old_args_json_resumes_with_added_flags_and_same_content(tmp_path, no_training):
    """An args.json of an earlier version (no fixed_pregrasps, mesh, impl, ...) resumes with those fields at
    their old behaviour; a config written back gives the same args.json content as it had, plus them."""
    run = tmp_path / "run"
    run.mkdir()
    old = {"objects": ["donut"], "contacts": False, "noise": True, "num_envs": 4, "iterations": 3, "preset": "tiny",
           "trpo_preset": "demo", "max_kl": 0.02, "num_runs": 1, "seed": 3, "checkpoint_every": 1,
           "iterations_per_call": 1, "time_limit": None, "eval": False, "eval_max": 2, "paired": ["C"]}
    (run / "args.json").write_text(json.dumps(old))
    cli.main(["--resume", str(run), "--start-fresh", "--seed", "9"])   # --seed is not steering: the saved one
    ((c, _),) = no_training
    written = c.to_json()
    assert {k: written[k] for k in old if k != "paired"} == {k: v for k, v in old.items() if k != "paired"}
    assert {k: written[k] for k in config.ADDED_FLAGS} == config.ADDED_FLAGS
    assert list(written) == list(config.RUN_FIELDS)


def _corrupt_copy(tmp_path, monkeypatch, how):
    from mjx_grasp import pregrasps

    shipped = pregrasps.path_of("donut")
    assets = tmp_path / "assets" / "pregrasps"
    assets.mkdir(parents=True)
    data = bytearray(shipped.read_bytes())
    if how == "truncated":
        data = data[: len(data) // 2]
    else:   # one flipped byte in the middle of the arrays: only the content hash (or zip CRC) can tell
        data[len(data) // 2] ^= 0xFF
    (assets / "donut.npz").write_bytes(bytes(data))
    monkeypatch.setattr(pregrasps, "DEFAULT_ASSET_DIR", assets)


@pytest.mark.parametrize("how", ["truncated", "flipped"])
def test_corrupted_pregrasp_file_is_one_line_with_a_restore_hint(how, tmp_path, monkeypatch, capsys, no_training):
    from mjx_grasp import pregrasps

    _corrupt_copy(tmp_path, monkeypatch, how)
    with pytest.raises(SystemExit) as e:
        cli.main(TINY + ["--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "donut.npz" in err[0]
    # how to get the scored file back, not just "regenerate" (which would drop the physics scores)
    assert "git checkout -- assets/pregrasps/donut.npz" in err[0]
    assert "--compute-scores" in err[0] and "python -m mjx_grasp.pregrasps --objects donut" in err[0]
    assert not no_training
    with pytest.raises(ValueError) as info:     # the Python API says the same, in one line
        pregrasps.load("donut")
    assert "\n" not in str(info.value) and "git checkout" in str(info.value)


def test_import_prints_nothing_without_warp():
    """Issue 20: `import mjx_grasp` printed "Failed to import warp" twice (mujoco.mjx, warp not installed)."""
    hide_warp = "import sys; sys.modules['warp'] = None; "     # as if warp were not installed
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    ours = subprocess.run([sys.executable, "-c", hide_warp + "import mjx_grasp, sys; "
                           "print(repr(mjx_grasp.WARP_IMPORT_MESSAGES), file=sys.stderr)"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert ours.returncode == 0, ours.stderr
    *rest, last = ours.stderr.strip().splitlines()
    assert ours.stdout == "" and not any("Failed to import" in x for x in rest), (ours.stdout, ours.stderr)
    # Both lines did come from mujoco.mjx's import (held back only from its stdout: the messages this test is
    # about, so no control run of a bare `import mujoco.mjx` is needed).
    held = ast.literal_eval(last)
    assert sorted(m.split(":")[0] for m in held) == ["Failed to import mujoco_warp", "Failed to import warp"], held


def test_make_env_says_how_to_use_an_object_model():
    """Issue 20: `make_env(("mug",))` after `objects.from_mesh(...)` said only "unknown object"."""
    import dataclasses

    from mjx_grasp import make_env, objects

    with pytest.raises(ValueError, match="ObjectModel"):
        make_env(("mug",))
    mug = dataclasses.replace(objects.load("donut"), name="mug")
    with pytest.raises(ValueError, match="pregrasps=") as e:   # a model has no stored pre-grasps
        make_env(mug)
    assert "'mug'" in str(e.value) and "pregrasps.generate" in str(e.value)
