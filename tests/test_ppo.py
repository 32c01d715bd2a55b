"""brax's PPO on the grasp env (mjx_grasp/brax_env.py, train/ppo/, train/ppo_cli.py), CPU, tiny preset.

- The adapter under brax's own training wrappers (VmapWrapper / EpisodeWrapper / AutoResetWrapper) gives the
  native batched env's observations, rewards and drop-test outcomes for the same pre-grasps, over two episodes
  (the auto-reset one starts at step 0 again: the drop test runs at the end of each episode only), and reports
  no truncation; under brax's EvalWrapper too (its evaluator's env), whose episode sums are the env's success
  and return of the first episode (what ``--brax-evals`` reports as ``eval/episode_success``).
- ``python -m train.ppo`` end to end on a tiny config (the CPU default, no brax evaluation: the wrappers above
  pin what it would report, and a faked ``ppo.train`` that ``--brax-evals`` reaches it): brax's ``ppo.train``
  runs and the outputs (args, metrics, checkpoint that loads, eval on test pre-grasps) are written. With
  brax's evaluations off, brax builds its evaluator on a stand-in eval env (no MJX reset compiled for it).
- Bad flags exit 2 with one line, before anything compiles.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_wrappers

from mjx_grasp import brax_env, make_env
from train import ppo, ppo_cli

OBJECT = "donut"
B = 4


@pytest.fixture(scope="module")
def envs():
    return make_env(OBJECT, preset="tiny", num_envs=B), brax_env.make_brax_env(OBJECT, preset="tiny")


def test_adapter_under_brax_wrappers_matches_native_env(envs):
    native, adapter = envs
    T = adapter.episode_length
    # What brax's ppo.train builds: the training wrappers, and its evaluator's EvalWrapper around them (one
    # program for both: the EvalWrapper only adds its episode sums to the state's info).
    wrapped = brax_wrappers.EvalWrapper(brax_wrappers.wrap(adapter, episode_length=T))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (2 * T, B, 4), minval=-1.0, maxval=1.0)

    def roll_adapter(keys, acts):
        s0 = wrapped.reset(keys)

        def f(s, a):
            s = wrapped.step(s, a)
            return s, (s.obs, s.reward, s.done, s.info["truncation"], s.metrics["success"],
                       s.metrics["drop_displacement"], s.pipeline_state.episode["t"])
        last, out = jax.lax.scan(f, s0, acts)
        return s0, last.info["eval_metrics"], out

    s0, evals, (obs, rew, done, trunc, succ, disp, t) = jax.jit(roll_adapter)(
        jax.random.split(jax.random.PRNGKey(0), B), actions)
    ids = np.asarray(s0.info["pregrasp"])   # the pre-grasps brax's reset drew, one per slot

    def roll_native(acts):
        def f(s, a):
            s = native.step(s, a)
            return s, (s.obs, s.reward, s.done, s.metrics["success"], s.metrics["drop_displacement"])
        s = native.reset_to(jax.random.PRNGKey(0), jnp.asarray(ids))
        return s.obs, jax.lax.scan(f, s, acts)[1]

    run_native = jax.jit(roll_native)
    obs0, first = run_native(actions[:T])
    _, second = run_native(actions[T:])    # brax's auto-reset restarts each slot from its own first state
    n_obs, n_rew, n_done, n_succ, n_disp = (np.concatenate([a, b]) for a, b in zip(first, second))

    np.testing.assert_allclose(np.asarray(s0.obs), np.asarray(obs0), atol=1e-6)
    # after the last step the adapter's obs is the auto-reset's first obs; compare the steps before it
    np.testing.assert_allclose(np.asarray(obs)[:T - 1], n_obs[:T - 1], atol=1e-4)
    np.testing.assert_allclose(np.asarray(obs)[T - 1], np.asarray(obs0), atol=1e-6)
    np.testing.assert_allclose(np.asarray(obs)[T:2 * T - 1], n_obs[T:2 * T - 1], atol=1e-4)
    np.testing.assert_allclose(np.asarray(rew), n_rew, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(succ), n_succ)
    # a scene that flew off (tens of cm) drifts apart in the last float bits between the vmapped and the batched
    # program, more under XLA:CPU's fast-compile preset (8.5e-5 m at 0.21 m measured): relative 1e-3 there; the
    # held ones, within the drop radius, to 1e-5 m (the success flags above are compared exactly)
    far = n_disp > native.cfg.drop_radius
    np.testing.assert_allclose(np.asarray(disp)[far], n_disp[far], rtol=1e-3)
    np.testing.assert_allclose(np.asarray(disp)[~far], n_disp[~far], rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(done), n_done)
    assert np.asarray(done)[[T - 1, 2 * T - 1]].all() and np.asarray(done).sum() == 2 * B
    # the drop test ran at the end of each episode and only there
    assert (np.asarray(disp)[[T - 1, 2 * T - 1]] > 0).all()
    assert not np.asarray(disp)[np.r_[0:T - 1, T:2 * T - 1]].any()
    assert not np.asarray(trunc).any()            # the drop test is a termination
    # the counter lives in pipeline_state: the auto-reset after step T puts it back to 0
    np.testing.assert_array_equal(np.asarray(t)[:, 0], np.r_[1:T, 0, 1:T, 0])
    # brax's evaluator reports eval/episode_<metric>: the EvalWrapper's sums over each slot's first episode
    np.testing.assert_array_equal(np.asarray(evals.episode_metrics["success"]), n_succ[:T].sum(0))
    np.testing.assert_array_equal(np.asarray(evals.episode_metrics["success"]), n_succ[T - 1])  # the drop test's
    np.testing.assert_allclose(np.asarray(evals.episode_metrics["reward"]), n_rew[:T].sum(0), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(evals.episode_steps), T)
    assert not np.asarray(evals.active_episodes).any()


def test_adapter_interface(envs):
    _, adapter = envs
    assert adapter.observation_size == 44 and adapter.action_size == 4 and adapter.backend == "mjx"
    priv = brax_env.BraxGraspEnv(adapter.native, privileged=True)
    assert priv.observation_size == {"state": (44,), "privileged_state": (45,)}
    with pytest.raises(ValueError, match="one scene"):
        brax_env.BraxGraspEnv(envs[0])
    with pytest.raises(ValueError, match="brax's num_envs"):
        brax_env.make_brax_env(OBJECT, preset="tiny", num_envs=8)


def test_replicated_state_has_the_sharding_of_brax_pmap_outputs():
    """The shim's ``jax.device_put_replicated`` gives the sharding that brax's pmapped epoch returns, so
    the epoch's second call hits jit's cache. With axis "d" it missed, and brax's PPO compiled its epoch
    twice: a 4-epoch tiny run took 188 s on this CPU, against 90 s with the fix (2026-12-18)."""
    from brax.training.agents.apg import train as apg_train
    from brax.training.agents.ppo import train as ppo_train
    from brax.training.agents.sac import train as sac_train
    from jax._src import monitoring

    assert {ppo_train._PMAP_AXIS_NAME, sac_train._PMAP_AXIS_NAME, apg_train._PMAP_AXIS_NAME} == {
        brax_env.BRAX_PMAP_AXIS}
    compiles = []

    def listen(event, _, **kw):
        if event.endswith("backend_compile_duration"):
            compiles.append(kw.get("fun_name"))
    monitoring.register_event_duration_secs_listener(listen)
    try:
        epoch = jax.pmap(lambda s: jax.tree.map(lambda v: v * 2.0 + 1.0, s), axis_name=brax_env.BRAX_PMAP_AXIS)
        state = brax_env._device_put_replicated({"w": jnp.ones((3, 2)), "n": jnp.float32(0)}, jax.local_devices()[:1])
        out = epoch(state)
        assert out["w"].sharding == state["w"].sharding
        before = len(compiles)
        epoch(epoch(out))                            # the second and third epochs: no compile
        assert len(compiles) == before, compiles[before:]
    finally:
        monitoring.unregister_event_duration_listener(listen)


TINY = ["--objects", OBJECT, "--preset", "tiny", "--ppo-preset", "tiny", "--num-timesteps", "32", "--num-evals",
        "1", "--eval-max", "4", "--jax-cache", ""]


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo") / "run"
    summary = ppo_cli.main(TINY + ["--out", str(out)])
    return out, summary


def test_cli_trains_with_brax_ppo_and_writes_outputs(cli_run):
    out, summary = cli_run
    args = json.loads((out / "args.json").read_text())
    assert args["object"] == OBJECT and args["ppo"]["num_envs"] == 4
    lines = (out / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    # no brax evaluation (the CPU default): brax's training metrics only
    assert "training/sps" in header and len(lines) == 2   # num_evals 1
    assert not any(k.startswith("eval/") for k in header)
    assert summary["env_steps"] >= 32
    (res,) = json.loads((out / "eval.json").read_text())
    assert res["split"] == "test" and res["n"] == 4 and 0 <= res["successes"] <= 4
    assert 0 <= res["unstable"] <= 4 and 0 <= res["inexact"] <= 4
    assert res["ci95_low"] <= res["success_rate"] <= res["ci95_high"]
    assert "95 % CI" in (out / "eval.md").read_text()
    assert (out / "summary.json").exists() and any((out / "tb").iterdir())
    assert json.loads((out / "summary.json").read_text())["provenance"]["versions"]["brax"]
    ckpts = sorted((out / "checkpoints").glob("ckpt_*.msgpack"))
    assert ckpts, "no checkpoint"
    env = brax_env.make_brax_env(OBJECT, preset="tiny", privileged=True)
    make_policy, params, step, meta = ppo.load(ckpts[-1], env, ppo.PRESETS["tiny"])
    assert step == summary["env_steps"] and meta["learner"] == "brax-ppo"
    action, _ = make_policy(params, deterministic=True)(
        {"state": jnp.zeros((1, 44)), "privileged_state": jnp.zeros((1, 45))}, jax.random.PRNGKey(0))
    assert action.shape == (1, 4) and np.isfinite(np.asarray(action)).all()


def test_brax_evals_flag_reaches_brax_ppo(tmp_path, monkeypatch):
    """--brax-evals turns brax's own evaluation on (the CLI run above leaves it off, the CPU default): the flag
    and the test split's env reach ``ppo.train``; what brax's evaluator reports is pinned by the EvalWrapper
    test above."""
    seen = {}

    class Stop(Exception):
        pass

    def fake_train(env, config, **kw):
        seen.update(kw, env=env)
        raise Stop
    monkeypatch.setattr(ppo, "train", fake_train)
    for flag, want in (("--brax-evals", True), ("--no-brax-evals", False)):
        with pytest.raises(Stop):
            ppo_cli.main(TINY + [flag, "--out", str(tmp_path / flag)])
        assert seen["run_evals"] is want and seen["num_evals"] == 1
        assert seen["eval_env"].native.cfg.split == "test" and seen["env"].native.cfg.split == "train"


def test_brax_builds_its_evaluator_on_the_eval_env_only_when_it_evaluates(envs, monkeypatch):
    """brax's ``ppo.train`` builds its evaluator (and compiles the eval env's reset) even with ``run_evals`` off:
    then it gets a stand-in whose reset is a few zeros of the adapter's observation shapes; with evaluations on,
    the eval env itself."""
    seen = {}

    class Stop(Exception):
        pass

    def fake_brax_train(env, **kw):
        seen.update(kw)
        raise Stop
    monkeypatch.setattr(ppo.brax_ppo, "train", fake_brax_train)
    adapter = brax_env.BraxGraspEnv(envs[1].native, privileged=True)
    for run_evals in (True, False):
        with pytest.raises(Stop):
            ppo.train(adapter, ppo.PRESETS["tiny"], num_timesteps=32, num_evals=1, eval_env=adapter,
                      run_evals=run_evals)
        assert seen["run_evals"] is run_evals and (seen["eval_env"] is adapter) is run_evals
    stand_in = seen["eval_env"]
    assert isinstance(stand_in, ppo._NoEvaluations)
    s = jax.jit(brax_wrappers.EvalWrapper(brax_wrappers.wrap(stand_in, episode_length=8)).reset)(
        jax.random.split(jax.random.PRNGKey(0), 3))
    assert {k: v.shape for k, v in s.obs.items()} == {"state": (3, 44), "privileged_state": (3, 45)}
    with pytest.raises(RuntimeError, match="never stepped"):
        stand_in.step(s, jnp.zeros(4))


@pytest.mark.parametrize("argv, message", [
    (["--objects", "spoon"], "unknown object 'spoon'"),
    (["--objects", "donut", "drill"], "one object a run"),
    (["--preset", "huge"], "unknown --preset"),
    (["--ppo-preset", "huge"], "unknown --ppo-preset"),
    (["--num-envs", "3"], "multiple of num_envs"),
    (["--num-timesteps", "0"], "--num-timesteps must be >= 1"),
    (["--learning-rate", "-1"], "learning_rate must be > 0"),
    (["--time-limit", "0"], "--time-limit must be > 0"),
    (["--num-envs", "x"], "invalid int value"),
])
def test_bad_flags_exit_2_with_one_line(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(ppo_cli, "run", lambda cfg: pytest.fail("reached training"))
    with pytest.raises(SystemExit) as e:
        ppo_cli.main(argv + ["--out", "/nonexistent/never-written", "--jax-cache", ""])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
