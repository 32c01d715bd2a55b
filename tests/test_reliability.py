"""Issue 20, "Nothing lost, nothing silent", end to end on the tiny preset: a run's outputs and their file modes,
exact resume after a kill -9, the fall-back past damaged checkpoints (bit-identical to an uninterrupted run),
failed resumes that change nothing, and a user's mesh file trained through `python -m train.trpo --mesh`.

Every training here but the mesh's shares one compiled program (the same env, config and sizes; the persistent
compilation cache of conftest.py serves the later calls). It is the GPU mode at tiny size with baselines' learner
(sampling the train split, evaluated on the first 16 test pre-grasps): the same training program as
test_driver.py's and benchmarks/train_speed.py's fused iteration (one cache key, checked), so that whichever of
the three files compiles it first serves the others from the cache their pytest-xdist workers share. The mesh
trains in the CPU demo's mode (a few fixed pre-grasps, evaluated on those)."""

import csv
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from train import checkpoint as ckpt
from train import cli
from train.run import fixed_ids

# Sampling the train split, evaluated on the first 16 test pre-grasps, with baselines' learner (the mesh test below
# covers the other mode: 2 fixed pre-grasps, evaluated on those).
TINY = ["--objects", "donut", "--preset", "tiny", "--num-envs", "4", "--no-progress", "--checkpoint-every", "1",
        "--fixed-pregrasps", "0", "--trpo-preset", "baselines", "--max-kl", "0.001", "--eval-max", "16"]
RESULTS = ("args.json", "metrics.csv", "eval.json", "eval.md", "summary.json")
_REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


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
def full(tmp_path_factory):
    """An uninterrupted 3-iteration run with a checkpoint after every iteration."""
    out = tmp_path_factory.mktemp("full")
    summary = cli.main(TINY + ["--iterations", "3", "--out", str(out)])
    return out, summary


def _metric_columns(path: Path) -> list[dict]:
    """metrics.csv rows without the wall-clock columns, as the strings written (exact comparison)."""
    return [{k: v for k, v in r.items() if k not in ("wall_s", "step_s")} for r in csv.DictReader(open(path))]


def _assert_same_run(a: Path, b: Path, summary_a: dict, summary_b: dict) -> None:
    """b ended exactly where the uninterrupted a did: metrics, final checkpoint, evaluation, summary fields."""
    assert _metric_columns(b / "metrics.csv") == _metric_columns(a / "metrics.csv")
    step_a, _, tree_a, hist_a = ckpt.read(ckpt.latest(a / "checkpoints"))
    step_b, _, tree_b, hist_b = ckpt.read(ckpt.latest(b / "checkpoints"))
    assert step_a == step_b
    import jax

    leaves_a, leaves_b = jax.tree_util.tree_leaves(tree_a), jax.tree_util.tree_leaves(tree_b)
    assert len(leaves_a) == len(leaves_b)
    for x, y in zip(leaves_a, leaves_b):
        np.testing.assert_array_equal(x, y)
    assert hist_a.keys() == hist_b.keys()
    for k in hist_a:
        np.testing.assert_array_equal(hist_a[k], hist_b[k], err_msg=k)
    assert json.loads((b / "eval.json").read_text()) == json.loads((a / "eval.json").read_text())
    missing = set(summary_a) - set(summary_b)
    assert not missing, f"the resumed run's summary lacks {missing}"
    for k in ("test", "test_untrained", "iterations_done", "first_train_success", "final_train_success"):
        assert summary_b[k] == summary_a[k], k
    assert json.loads((b / "summary.json").read_text()).keys() >= summary_a.keys()


def test_outputs_of_a_run(full):
    out, summary = full
    for name in (*RESULTS, "learning_curve.png"):
        assert (out / name).stat().st_size > 0, name
    assert [s for s, _ in ckpt.list_checkpoints(out / "checkpoints")] == [1, 2, 3]
    assert len(list((out / "tb").iterdir())) == 1
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert {"wall_s", "step_s", "success", "episode_return", "kl", "env/reward/drop/last"} <= set(rows[0])
    (res,) = json.loads((out / "eval.json").read_text())
    assert res["object"] == "donut" and res["n"] == 16 and res["split"] == "test"   # --eval-max 16
    assert 0 <= res["ci95_low"] <= res["success_rate"] <= res["ci95_high"] <= 1 and 0 <= res["contacts"] <= 9
    # every episode's physics failures are counted (the donut's cull, 32 pairs a group: exact on tiny closings)
    assert 0 <= res["unstable"] <= 16 and res["inexact"] == 0
    (before,) = summary["test_untrained"]   # the untrained policy on the same pre-grasps: "before -> after"
    assert before["n"] == res["n"] and before["object"] == res["object"]
    assert summary["iterations_done"] == 3 and summary["eval_on"] == "test pre-grasps (first 16 per object only)"
    assert summary["provenance"]["versions"]["mujoco"] and summary["provenance"]["cpu"]   # where it came from


def test_fixed_pregrasps_are_the_best_scored_ones():
    """--fixed-pregrasps N: the N pre-grasps of highest stored physics score, or the first N train ones of a set
    with fewer scores (a user's mesh: the mesh run below); picked without training."""
    from mjx_grasp import pregrasps
    from train.run import fixed_description

    donut = pregrasps.load("donut")
    chosen = fixed_ids(donut, 2)
    if np.isfinite(donut.score).sum() >= 2:     # the two best physics scores of the set
        np.testing.assert_array_equal(np.sort(donut.score[chosen]),
                                      np.sort(donut.score[np.isfinite(donut.score)])[-2:])
        assert fixed_description(donut, 2) == "2 fixed pre-grasps with the highest stored physics score"
    else:                                       # an unscored set (regenerated, not yet scored): the first train
        np.testing.assert_array_equal(chosen, donut.split("train")[:2])
        assert fixed_description(donut, 2) == "the first 2 train pre-grasps"
    unscored = dataclasses.replace(donut, score=np.full_like(donut.score, np.nan))
    np.testing.assert_array_equal(fixed_ids(unscored, 3), donut.split("train")[:3])
    assert fixed_description(unscored, 3) == "the first 3 train pre-grasps"


def test_results_files_have_normal_modes(full):
    """Issue 20: args.json, metrics.csv, eval.* and summary.json were written 0600 (mkstemp's mode)."""
    out, _ = full
    from mjx_grasp import io

    for name in RESULTS:
        assert (out / name).stat().st_mode & 0o777 == io.FILE_MODE == 0o644, name


def test_resume_after_kill_9_equals_uninterrupted(full, tmp_path):
    """A real SIGKILL right after the second checkpoint (the process then still has its evaluation, plot and
    summary ahead), then `--resume` to 3 iterations: the same metrics, final state, evaluation and summary fields
    as the uninterrupted run, bit for bit."""
    ref, ref_summary = full
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "train.trpo", *TINY, "--iterations", "2", "--out", str(out)]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_DISABLE_MOST_OPTIMIZATIONS": "1"}  # as this module compiles
    proc = subprocess.Popen(cmd, cwd=_REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 300
        while not ckpt.path_for(out / "checkpoints", 2).exists() and proc.poll() is None:
            assert time.monotonic() < deadline, "no second checkpoint in 300 s"
            time.sleep(0.005)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        log = proc.communicate(timeout=60)[0].decode()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before it could be killed:\n{log}"
    assert not (out / "summary.json").exists()        # killed before its end
    summary = cli.main(["--resume", str(out), "--iterations", "3"])
    assert summary["resumed_from"] == {"checkpoint": "ckpt_00000002.msgpack", "iteration": 2}
    _assert_same_run(ref, out, ref_summary, summary)


def test_resume_falls_back_past_damaged_checkpoints(full, tmp_path, capsys):
    """Newest checkpoint empty, the next flipped, the next truncated: the run continues from the newest one that
    verifies (1), says which it took and which it skipped, keeps the damaged files, and ends bit-identical to
    the uninterrupted run."""
    ref, ref_summary = full
    out = tmp_path / "damaged"
    shutil.copytree(ref, out)
    d = out / "checkpoints"
    sizes = {}
    ckpt.path_for(d, 4).write_bytes(b"")                                  # empty
    data = bytearray(ckpt.path_for(d, 3).read_bytes())
    data[len(data) // 2] ^= 0xFF                                           # one flipped byte in the payload
    ckpt.path_for(d, 3).write_bytes(bytes(data))
    data = ckpt.path_for(d, 2).read_bytes()
    ckpt.path_for(d, 2).write_bytes(data[: len(data) // 2])                # truncated
    for step in (2, 3, 4):
        sizes[step] = ckpt.path_for(d, step).stat().st_size
    capsys.readouterr()
    summary = cli.main(["--resume", str(out), "--iterations", "3"])
    printed = capsys.readouterr()
    assert "resuming from" in printed.out and "ckpt_00000001.msgpack" in printed.out
    for step, why in ((4, "incomplete"), (3, "checksum mismatch"), (2, "incomplete")):
        line = next(x for x in printed.err.splitlines() if f"ckpt_{step:08d}.msgpack" in x)
        assert "skipped" in line and why in line, line
        kept = d / f"ckpt_{step:08d}.msgpack.corrupt"                     # nothing deleted
        assert kept.stat().st_size == sizes[step]
    assert summary["resumed_from"] == {"checkpoint": "ckpt_00000001.msgpack", "iteration": 1}
    assert [s["checkpoint"] for s in summary["skipped_checkpoints"]] == [
        "ckpt_00000004.msgpack", "ckpt_00000003.msgpack", "ckpt_00000002.msgpack"]
    _assert_same_run(ref, out, ref_summary, summary)


def test_a_failed_resume_changes_nothing(full, tmp_path, capsys):
    """No checkpoint that verifies, or one written with other settings or for other episodes (the same sizes, the
    donut's every contact pair instead of its cull: another scene): exit 2 with one line, and metrics.csv, the
    checkpoints and the TensorBoard folder are as they were (the old code deleted metrics.csv before the restore
    and left an empty event file per attempt)."""
    ref, _ = full
    for case in ("all damaged", "other settings", "other episodes"):
        out = tmp_path / case.replace(" ", "_")
        shutil.copytree(ref, out)
        if case == "all damaged":
            for _, path in ckpt.list_checkpoints(out / "checkpoints"):
                data = bytearray(path.read_bytes())
                data[len(data) // 2] ^= 0xFF
                path.write_bytes(bytes(data))
        else:
            args = json.loads((out / "args.json").read_text())
            change = {"max_kl": 0.5} if case == "other settings" else {"max_pairs": 0}
            (out / "args.json").write_text(json.dumps({**args, **change}))
        before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            cli.main(["--resume", str(out), "--iterations", "4"])
        assert e.value.code == 2
        err = [x for x in capsys.readouterr().err.splitlines() if x.startswith("error")]
        assert len(err) == 1 and ("verifies" if case == "all damaged" else "other settings") in err[0], err
        if case == "other episodes":
            assert "env.scene_xml_sha256" in err[0] and "config." not in err[0], err
        after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
        assert after == before, case


def test_a_failed_training_waits_for_the_evaluation_beside_it(full, tmp_path, monkeypatch):
    """The untrained policy's evaluation runs on a thread beside the training: when the training fails, the run
    waits for that thread (a compile cannot be interrupted) and then raises, leaving no thread behind."""
    import threading

    from train import driver

    def broken(*args, **kwargs):
        raise RuntimeError("the training broke")

    monkeypatch.setattr(driver, "train", broken)
    with pytest.raises(RuntimeError, match="the training broke"):
        cli.main(TINY + ["--iterations", "3", "--out", str(tmp_path / "broken")])
    for t in [t for t in threading.enumerate() if t.name.startswith("eval")]:
        t.join(timeout=10)        # its task is done: the worker only has to see the pool shut down
        assert not t.is_alive()
    assert not (tmp_path / "broken" / "summary.json").exists()


def _write_obj(path: Path, *meshes) -> Path:
    import trimesh

    trimesh.util.concatenate(list(meshes)).export(path)
    return path


def test_bad_meshes_are_refused_before_mass_properties(tmp_path, monkeypatch, capsys):
    """A self-intersecting or non-manifold surface: a clear error, before anything computes mass properties."""
    import trimesh

    from mjx_grasp import objects

    def no_mass_properties(*a, **k):
        raise AssertionError("mass properties computed for a mesh that should have been refused")
    monkeypatch.setattr(trimesh.triangles, "mass_properties", no_mass_properties)
    box = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    overlapping = _write_obj(tmp_path / "overlap.obj", box, box.copy().apply_translation([0.02, 0.02, 0.0]))
    edge = _write_obj(tmp_path / "edge.obj", box, box.copy().apply_translation([0.05, 0.05, 0.0]))
    corner = _write_obj(tmp_path / "corner.obj", box, box.copy().apply_translation([0.05, 0.05, 0.05]))
    with pytest.raises(ValueError, match="self-intersecting"):
        objects.from_mesh(overlapping, mass=0.1)
    with pytest.raises(ValueError, match=r"non-manifold \(1 edges shared by more than two faces"):
        objects.from_mesh(edge, mass=0.1)
    with pytest.raises(ValueError, match=r"non-manifold \(0 edges .* 1 vertices"):
        objects.from_mesh(corner, mass=0.1)
    with pytest.raises(SystemExit) as e:         # the CLI: one line, exit 2
        cli.main(["--mesh", str(overlapping), "--preset", "tiny", "--num-envs", "4", "--fixed-pregrasps", "0",
                  "--out", str(tmp_path / "run")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "self-intersecting" in err[0] and "overlap.obj" in err[0]


def test_mesh_file_to_trained_policy(tmp_path):
    """The documented path from a user's mesh file to a trained policy in the CPU demo's mode (2 fixed pre-grasps,
    2 envs each, evaluated on those same 2 before and after), and the same objects in the Python API."""
    import trimesh

    from mjx_grasp import make_env, objects, pregrasps

    mesh = _write_obj(tmp_path / "can.obj", trimesh.creation.cylinder(radius=0.03, height=0.1, sections=16))
    out = tmp_path / "run"
    summary = cli.main(["--mesh", str(mesh), "--mass", "0.2", "--mesh-pregrasps", "8", "--preset", "tiny",
                        "--num-envs", "4", "--iterations", "1", "--fixed-pregrasps", "2", "--no-progress",
                        "--out", str(out)])
    assert summary["objects"] == ["can"] and summary["iterations_done"] == 1
    assert summary["mesh"] == {"file": str(mesh), "mass": 0.2, "pregrasps": 8, "train": 6, "test": 2}
    (res,), (before,) = summary["fixed"], summary["fixed_untrained"]
    assert res["object"] == "can" and res["n"] == 2 and res["split"] == "fixed"   # the 2 it trained on
    assert (before["object"], before["n"], before["split"]) == ("can", 2, "fixed")
    # a mesh's set has no physics scores: its first 2 train pre-grasps
    assert "the first 2 train pre-grasps" in summary["eval_on"]
    assert ckpt.latest(out / "checkpoints") is not None
    model = objects.load_mesh_model(out / "object")
    pset = pregrasps.load("can", out / "pregrasps")
    assert model.mass == 0.2 and len(pset) == 8 and pset.object == "can"
    env = make_env(model, pregrasps=[pset], preset="tiny", num_envs=4)   # the Python API takes the model
    assert env.objects == ("can",) and env.num_envs == 4
