"""The warp physics backend (MJX's warp implementation, MuJoCo Warp) on warp's CPU device.

Pinned here: its link forces against C MuJoCo's ``mj_contactForce`` on every object, the env's observation
layout, force signs and drop-test verdicts against the JAX backend, buffer overflow flagged, and the errors of a
bad or unavailable ``impl``. Warp compiles its kernels on first use (minutes on a cold cache; then cached).
"""

import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp import backend, env as env_lib, objects, pregrasps

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import contact_agreement  # noqa: E402  (the benchmark's C MuJoCo states and backend forces)

if not backend.warp_available():
    if os.environ.get("CI"):
        pytest.fail("warp-lang is not installed: CI installs the 'warp' extra (.ci/run)", pytrace=False)
    pytest.skip("warp-lang is not installed (pip install -e '.[warp]')", allow_module_level=True)

N_STATES = 4


def _closed_states(name: str):
    """C MuJoCo: the first test pre-grasps closed at full flexion torque for 0.3 s (mid-closing and settled)."""
    m, idx, states, forces = contact_agreement.closed_states(name, N_STATES, [0.3])
    return m, idx, states, forces


@pytest.mark.parametrize("name", objects.OBJECTS)
def test_link_forces_match_c_mujoco(name):
    m, idx, states, forces_c = _closed_states(name)
    f, inexact = contact_agreement.backend_forces(m, idx, "warp", states, name)
    assert not np.any(inexact)
    scale = np.linalg.norm(forces_c.reshape(N_STATES, -1), axis=1)
    assert np.sum(scale > 5.0) >= 2, "the closing should grip in at least two of the states"
    err = np.linalg.norm((f - forces_c).reshape(N_STATES, -1), axis=1) / np.maximum(scale, 1.0)
    # Measured (2026-12-15, CPU, these 4 states at 0.3 s): 0-0.01 % of the total force on the drill, donut and
    # tape; the bottle 0-1.3 %, the hammer 0-5.6 %. MJX-JAX's median on such states is 15.6 % on the tape, 5.4 % on the
    # bottle (benchmarks/contact_agreement.py, docs/physics.md): other contacts for mesh pieces. The hammer's set with
    # calibrated region weights (2026-12-17) puts one known outlier among its four: test pre-grasp 9, a head grasp,
    # 34 % (finger 3's medial link 59.6 N in C, 38.8 N in warp; the others 0-0.01 %), as in the rebuilt objects'
    # record (results/fidelity/contact_agreement.md: hammer states up to 34 %). Solved to convergence by both
    # engines it agrees to 0.0 % (results/fidelity/warp_outliers.json): the 2/4 solve's stopping point, not contacts.
    outliers = 1 if name == "hammer" else 0
    assert np.median(err) <= 0.01 and np.sum(err > 0.10) <= outliers, err


@pytest.fixture(scope="module")
def rollouts():
    """The donut's hand-made pre-grasps, 30 control steps of full-torque closing, then the 2 x 0.5 s drop test,
    per impl. (Shorter closings leave grasps unsettled at the drop test: with 8 steps and a 0.2 s test two of the
    ten displacements sit within 2 mm of the 2.5 cm radius and the backends' round-off decides them.)"""
    obj = objects.load("donut")
    grasps = pregrasps.handmade(obj)
    out = {}
    for impl in backend.IMPLS:
        cfg = env_lib.make_config("tiny", num_envs=len(grasps), episode_steps=30, drop_duration=0.5, impl=impl)
        env = env_lib.GraspEnv([obj], [grasps], cfg)
        action = jnp.tile(jnp.array([1.0, 1.0, 1.0, 0.0]), (env.num_envs, 1))

        @jax.jit
        def run(rng, env=env, action=action):
            s = env.reset_to(rng, jnp.arange(env.num_envs))

            def body(s, _):
                s = env.step(s, action)
                return s, (s.obs, s.metrics["broadphase_overflow"])
            return jax.lax.scan(body, s, None, length=env.episode_length)
        out[impl] = (env, *run(jax.random.PRNGKey(0)))
    return out


def test_env_warp_matches_jax_layout_signs_and_verdicts(rollouts):
    env_j, final_j, (obs_j, _) = rollouts["jax"]
    env_w, final_w, (obs_w, over_w) = rollouts["warp"]
    assert obs_w.shape == obs_j.shape and env_w.observation_size == env_j.observation_size
    # The same layout and nearly the same joint angles: over the first 5 steps in every scene, over the whole
    # closing in the held ones (a grasp that slips off is chaotic: two backends' round-off part it by ~0.05 rad).
    held = np.asarray(final_j.metrics["success"]) > 0
    np.testing.assert_allclose(np.asarray(obs_w)[:5, :, :4], np.asarray(obs_j)[:5, :, :4], atol=0.02)
    np.testing.assert_allclose(np.asarray(obs_w)[:, held, :4], np.asarray(obs_j)[:, held, :4], atol=0.02)
    fj = np.asarray(obs_j)[..., env_lib.STATE_SIZE:].reshape(*obs_j.shape[:2], 9, 3)
    fw = np.asarray(obs_w)[..., env_lib.STATE_SIZE:].reshape(*obs_w.shape[:2], 9, 3)
    both = (np.linalg.norm(fj, axis=-1) > 1.0) & (np.linalg.norm(fw, axis=-1) > 1.0)
    assert both.sum() >= 10, "the closings should load several links"
    cos = np.sum(fj * fw, -1)[both] / (np.linalg.norm(fj, axis=-1) * np.linalg.norm(fw, axis=-1))[both]
    assert np.median(cos) > 0.95 and np.mean(cos > 0.7) > 0.9
    success = np.asarray(final_j.metrics["success"])
    assert 0 < success.sum() < len(success), "the batch should hold some grasps and drop others"
    np.testing.assert_array_equal(np.asarray(final_w.metrics["success"]), success)
    assert np.all(np.asarray(over_w) == 0)   # every control step exact (no buffer overflowed)
    assert np.all(np.asarray(final_w.metrics["unstable"]) == 0)


def test_too_small_contact_buffer_is_flagged():
    """A one-contact buffer on closed grasps overflows and says so. (Buffers of the default size never flag on the
    closings that touch: test_env_warp_matches_jax_layout_signs_and_verdicts, through the same ``steps``.)"""
    m, idx, states, _ = _closed_states("drill")
    be = backend.make(m, N_STATES, "warp", backend.WarpSizes(contacts=1))
    ctrl = jnp.tile(jnp.array([1.0, 1.0, 1.0, 0.0]), (N_STATES, 1))
    # forward and two steps as one program (one compile)
    inexact = jax.jit(lambda q: be.steps(jax.vmap(lambda q: be.forward(be.template.replace(qpos=q)))(q)
                                         .replace(ctrl=ctrl), 2)[1])(jnp.asarray(states[:, :m.nq], jnp.float32))
    assert np.any(np.asarray(inexact))


def test_constraint_rows_are_sized_per_object():
    """The tape's closings need more rows than the default (docs/physics.md): its env gets them, others not."""
    for name in ("tape", "drill"):
        env = env_lib.make_env((name,), preset="tiny", num_envs=2, impl="warp")
        assert env.scenes[0].backend.njmax == backend.WarpSizes().for_object(name).rows
    assert env_lib.make_env(("tape",), preset="tiny", num_envs=2, impl="warp",
                            warp=backend.WarpSizes(rows=40)).scenes[0].backend.njmax == 40


def test_bad_impl_is_a_clear_error(monkeypatch):
    with pytest.raises(ValueError, match="unknown physics implementation"):
        env_lib.make_config("tiny", impl="cuda")
    with pytest.raises(ValueError, match="warp sizes"):
        env_lib.make_config("tiny", impl="warp", warp=backend.WarpSizes(rows=-1))
    monkeypatch.setattr(backend, "warp_available", lambda: False)
    with pytest.raises(ValueError, match="warp-lang"):
        env_lib.make_config("tiny", impl="warp")


def test_training_cli_runs_on_warp(tmp_path):
    """`python -m train.trpo ... --impl warp` end to end on the tiny preset: trains, checkpoints, evaluates."""
    import json

    from train import cli

    out = tmp_path / "run"
    cli.main(["--objects", "donut", "--preset", "tiny", "--num-envs", "4", "--iterations", "1", "--no-progress",
              "--fixed-pregrasps", "0", "--eval-max", "4", "--impl", "warp", "--out", str(out)])
    assert json.loads((out / "args.json").read_text())["impl"] == "warp"
    summary = json.loads((out / "summary.json").read_text())
    assert summary and (out / "checkpoints").is_dir() and any((out / "checkpoints").iterdir())
