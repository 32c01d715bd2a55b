"""Trust Region Policy Optimisation in pure JAX for natively batched envs (OpenAI baselines' `trpo_mpi`;
docs/paper.md, "TRPO"; the options and presets: docs/learner.md).

One iteration is one jitted function: reset -> `acting.generate_unroll` over the T steps -> running observation
statistics -> GAE(lam) advantages -> policy step (surrogate gradient, CG with Fisher-vector products, KL-scaled
step, line search) -> value fit (Adam on minibatches). The env is any `protocol.BatchedEnv` (this package never
imports the grasp env). K independent runs train at once on one batch of B = K * M envs (run k owns envs
k*M .. (k+1)*M - 1); every learner array has a leading K axis. docs/training.md, "Env protocol", has the details
(truncation, asymmetric critic input, runs and seeds, several devices).

Modules: `config` (TRPOConfig, presets), `algorithm` (the jitted iteration and its parts), `loop` (`train`:
logging, checkpoints, exact resume); `python -m train.trpo` is `__main__`."""

from train.trpo.config import ADDED_CONFIG_FIELDS, BASELINES, PRESETS, TRPOConfig, upgrade_meta
from train.trpo.algorithm import (
    Metrics, TrainState, Trajectory, Batch, LineSearchResult, envs_per_run, critic_input_size, check_obs_seen,
    init_state, select_run, policy_of, rollout, gae, prepare_batch, line_search, policy_update, fit_value,
    iteration, run_iterations, act, evaluate,
)
from train.trpo.loop import _meta, _resume, check_resume, train
