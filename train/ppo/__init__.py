"""brax's PPO (``brax.training.agents.ppo.train``, unchanged) on the grasp env through ``mjx_grasp.brax_env``.

``PPOConfig`` holds PPO's hyper-parameters (``PRESETS``: "playground", MuJoCo Playground's PandaPickCube config,
the starting point for manipulation; "cpu" and "tiny", CPU sizes); ``train`` runs brax's PPO on the adapter for
a number of env steps or a wall-clock budget, calling back after every epoch; ``evaluate`` tests a policy once
on every given pre-grasp (deterministic, as train.evaluation does for TRPO); ``save`` / ``load`` keep a policy in
train.checkpoint's atomic files. docs/ppo.md says what differs from TRPO runs.

    python -m train.ppo --objects drill                 # CPU: a small demo; GPU: paper-sized (train/ppo_cli.py)
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as brax_ppo

from mjx_grasp import brax_env
from train import checkpoint as ckpt
from train import evaluation

Params = Any   # brax's (normaliser state, policy params, value params)


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Arguments of brax's ``ppo.train`` that this project sets. Defaults: MuJoCo Playground's PandaPickCube
    (``manipulation_params.brax_ppo_config``) but for ``discounting`` (Playground 0.97; here 0.99, train.trpo's
    gamma: the success reward comes once, at the end of a 1000-step episode) and ``privileged_critic``
    (Playground's PandaPickCube: off; here on, as train.trpo's ``learner`` preset: the value net sees the
    noise-free 44-D observation and the fraction of the episode left). Everything else is brax's default."""

    num_envs: int = 2048
    batch_size: int = 512
    num_minibatches: int = 32
    unroll_length: int = 10
    num_updates_per_batch: int = 8
    discounting: float = 0.99
    learning_rate: float = 1e-3
    entropy_cost: float = 2e-2
    reward_scaling: float = 1.0
    normalize_observations: bool = True
    clipping_epsilon: float = 0.3
    gae_lambda: float = 0.95
    max_grad_norm: float | None = None
    policy_hidden: tuple[int, ...] = (32, 32, 32, 32)
    value_hidden: tuple[int, ...] = (256, 256, 256, 256, 256)
    privileged_critic: bool = True
    num_resets_per_eval: int = 0
    num_eval_envs: int = 128      # brax's own evaluations (episodes from pre-grasps sampled from the test split)

    def __post_init__(self) -> None:
        for name in ("num_envs", "batch_size", "num_minibatches", "unroll_length", "num_updates_per_batch",
                     "num_eval_envs"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(f"batch_size x num_minibatches ({self.batch_size} x {self.num_minibatches}) must be a "
                             f"multiple of num_envs ({self.num_envs}) (brax's PPO)")
        if not 0.0 < self.discounting <= 1.0:
            raise ValueError(f"discounting must be in (0, 1], got {self.discounting}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if self.entropy_cost < 0 or self.num_resets_per_eval < 0:
            raise ValueError("entropy_cost and num_resets_per_eval must be >= 0")
        if not self.policy_hidden or not self.value_hidden or min(self.policy_hidden + self.value_hidden) < 1:
            raise ValueError("network layer sizes must be >= 1")

    @property
    def env_steps_per_training_step(self) -> int:
        return self.batch_size * self.num_minibatches * self.unroll_length


PRESETS: dict[str, PPOConfig] = {
    "playground": PPOConfig(),
    # CPU demo: a small batch, one SGD pass a batch, small networks (compile time dominates on CPU).
    "cpu": PPOConfig(num_envs=16, batch_size=16, num_minibatches=4, unroll_length=10, num_updates_per_batch=2,
                     policy_hidden=(32, 32), value_hidden=(64, 64), num_eval_envs=16),
    # Tests: a few steps.
    "tiny": PPOConfig(num_envs=4, batch_size=4, num_minibatches=2, unroll_length=4, num_updates_per_batch=1,
                      policy_hidden=(8,), value_hidden=(8,), num_eval_envs=4),
}


def network_factory(config: PPOConfig) -> Callable:
    """brax's ``make_ppo_networks`` with this config's layer sizes and critic input."""
    return functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=config.policy_hidden,
                             value_hidden_layer_sizes=config.value_hidden, policy_obs_key="state",
                             value_obs_key="privileged_state" if config.privileged_critic else "state")


class _OutOfTime(Exception):
    pass


class _NoEvaluations(Env):
    """The eval env handed to brax's ``ppo.train`` when ``run_evals`` is off. brax builds its evaluator anyway
    and compiles that env's batched reset at once (about a minute of MJX tracing and compiling on a 2-core CPU)
    but never steps it; this stand-in's reset is a few zeros of the same observation shapes. Never stepped."""

    def __init__(self, env: Env):
        self._observation_size, self._action_size = env.observation_size, env.action_size

    @property
    def observation_size(self):
        return self._observation_size

    @property
    def action_size(self) -> int:
        return self._action_size

    @property
    def backend(self) -> str:
        return "none"

    def reset(self, rng: jax.Array) -> State:
        size = self._observation_size
        obs = ({k: jnp.zeros(v) for k, v in size.items()} if isinstance(size, dict) else jnp.zeros(size))
        return State(pipeline_state=None, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()), metrics={}, info={})

    def step(self, state: State, action: jax.Array) -> State:
        raise RuntimeError("brax's evaluations are off (run_evals=False): the eval env is never stepped")


@dataclasses.dataclass
class Result:
    """What ``train`` returns: brax's ``make_policy``, the final and the untrained params, one row of brax's
    metrics a callback (``env_steps``, ``train_s``: training seconds so far, compile included, the callbacks'
    own time excluded), and whether the time budget stopped it."""

    make_policy: Callable
    params: Params
    initial_params: Params
    rows: list[dict]
    stopped_by_time: bool
    env_steps: int
    train_s: float


def train(env: brax_env.BraxGraspEnv, config: PPOConfig, *, num_timesteps: int, num_evals: int, seed: int = 0,
          eval_env: brax_env.BraxGraspEnv | None = None, run_evals: bool = True,
          time_limit_s: float | None = None,
          on_epoch: Callable[[int, Callable, Params, float], None] | None = None,
          on_metrics: Callable[[dict], None] | None = None) -> Result:
    """brax's ``ppo.train`` on the adapter (its VmapWrapper / EpisodeWrapper / AutoResetWrapper path), episode
    length the env's. ``num_evals``: brax's callbacks (epochs + 1); after each epoch ``on_epoch(env_steps,
    make_policy, params, train_s)`` and, with brax's metrics, ``on_metrics(row)``. ``time_limit_s``: stop after
    the first epoch that ends past it (training seconds, compile included, callbacks excluded)."""
    if env.privileged != config.privileged_critic or (eval_env is not None and eval_env.privileged != env.privileged):
        raise ValueError("the env's privileged observation must match config.privileged_critic")
    rows: list[dict] = []
    state = {"params": None, "initial": None, "steps": 0, "make_policy": None}
    clock = {"start": time.perf_counter(), "outside": 0.0}   # time inside the callbacks is not training time

    def train_s() -> float:
        return time.perf_counter() - clock["start"] - clock["outside"]

    def policy_params_fn(step: int, make_policy: Callable, params: Params) -> None:
        t0 = time.perf_counter()
        state.update(params=params, steps=int(step), make_policy=make_policy)
        if state["initial"] is None:
            state["initial"] = params
        if on_epoch is not None:
            on_epoch(int(step), make_policy, params, train_s())
        clock["outside"] += time.perf_counter() - t0

    def progress_fn(step: int, metrics: dict) -> None:
        t0 = time.perf_counter()
        row = {"env_steps": int(step), "train_s": train_s(),
               **{k: float(np.mean(v)) for k, v in sorted(metrics.items())}}
        rows.append(row)
        if on_metrics is not None:
            on_metrics(row)
        clock["outside"] += time.perf_counter() - t0
        if step > 0 and time_limit_s is not None and train_s() > time_limit_s:
            raise _OutOfTime

    kwargs = dict(
        num_timesteps=num_timesteps, num_evals=num_evals, num_envs=config.num_envs, episode_length=env.episode_length,
        action_repeat=1, batch_size=config.batch_size, num_minibatches=config.num_minibatches,
        unroll_length=config.unroll_length, num_updates_per_batch=config.num_updates_per_batch,
        discounting=config.discounting, learning_rate=config.learning_rate, entropy_cost=config.entropy_cost,
        reward_scaling=config.reward_scaling, normalize_observations=config.normalize_observations,
        clipping_epsilon=config.clipping_epsilon, gae_lambda=config.gae_lambda, max_grad_norm=config.max_grad_norm,
        num_resets_per_eval=config.num_resets_per_eval, network_factory=network_factory(config), seed=seed,
        eval_env=eval_env if run_evals else _NoEvaluations(env), num_eval_envs=config.num_eval_envs,
        deterministic_eval=True, run_evals=run_evals,
        progress_fn=progress_fn, policy_params_fn=policy_params_fn)
    stopped = False
    try:
        make_policy, params, _ = brax_ppo.train(env, **kwargs)
        state.update(params=params, make_policy=make_policy)
    except _OutOfTime:
        stopped = True
    return Result(state["make_policy"], state["params"], state["initial"], rows, stopped, state["steps"], train_s())


def make_policy_fn(env: brax_env.BraxGraspEnv, config: PPOConfig) -> tuple[Callable, Params]:
    """(brax's ``make_policy``, freshly initialised params) for ``env`` and ``config`` without training: the
    template a checkpoint loads into (``load``)."""
    obs_size = env.observation_size
    net = network_factory(config)(obs_size, env.action_size,
                                  preprocess_observations_fn=running_statistics.normalize
                                  if config.normalize_observations else (lambda x, y: x))
    key_policy, key_value = jax.random.split(jax.random.PRNGKey(0))
    shapes = ({k: specs.Array(v, jnp.dtype("float32")) for k, v in obs_size.items()} if isinstance(obs_size, dict)
              else specs.Array((obs_size,), jnp.dtype("float32")))
    params = (running_statistics.init_state(shapes), net.policy_network.init(key_policy),
              net.value_network.init(key_value))
    # Python scalars in the template (the normaliser's std_eps) become float32 arrays, as training returns them.
    return ppo_networks.make_inference_fn(net), jax.tree.map(jnp.asarray, params)


def save(directory: str | Path, step: int, params: Params, meta: dict, keep: int | None = 3) -> Path:
    """Atomically write ``params`` as checkpoint ``step`` (train.checkpoint)."""
    return ckpt.save(directory, step, params, meta=meta, keep=keep)


def load(path: str | Path, env: brax_env.BraxGraspEnv, config: PPOConfig) -> tuple[Callable, Params, int, dict]:
    """(make_policy, params, step, meta) of a checkpoint written by ``save`` for this env and config
    (CheckpointError if it does not fit them)."""
    make_policy, template = make_policy_fn(env, config)
    params, step, meta, _ = ckpt.load(path, template)
    return make_policy, params, step, meta


def evaluate(evaluator: Callable, params: Params, name: str, ids: np.ndarray, split: str,
             seed: int = 0) -> evaluation.SplitResult:
    """Success of the deterministic policy ``params`` once from each pre-grasp ``ids`` of object ``name``;
    ``evaluator``: ``brax_env.make_evaluator(env, make_policy, ids)``."""
    out = evaluator(params, jax.random.PRNGKey(seed))
    ok = np.asarray(out["success"]) > 0.5
    return evaluation.SplitResult(name, split, len(ids), int(ok.sum()), tuple(int(i) for i in np.asarray(ids)[ok]),
                                  float(np.mean(out["n_contact"])),
                                  **{k: int(np.sum(np.asarray(out[k]) > 0.5)) for k in ("unstable", "inexact")})


def eval_ids(env: brax_env.BraxGraspEnv, split: str = "test", max_n: int | None = None) -> np.ndarray:
    """The pre-grasps of ``split`` to evaluate on (the first ``max_n`` only, if given)."""
    ids = np.asarray(env.grasps.split(split))[:max_n]
    if ids.size == 0:
        raise ValueError(f"{env.object}: no pre-grasps in split {split!r}")
    return ids
