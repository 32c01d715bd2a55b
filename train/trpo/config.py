"""TRPO's hyper-parameters (`TRPOConfig`), its named presets, and the upgrade of checkpoints that predate a field.
The defaults and presets are explained in docs/learner.md."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class TRPOConfig:
    """TRPO hyper-parameters; the defaults are baselines' `trpo_mpi.learn()` (docs/paper.md, "TRPO").

    Where our setting forces a choice (the value fit's minibatches on batches of millions of samples, the
    line search's acceptance test) docs/training.md, "TRPO choices", says what and why; the options added for
    issue 18 (observation and value-target normalisation, asymmetric critic, mean last action) are in
    docs/learner.md. `vf_epochs` x `vf_num_minibatches` Adam steps fit the value function an iteration.
    """

    max_kl: float = 0.001
    cg_iters: int = 10
    cg_damping: float = 1e-2
    cg_residual_tol: float = 1e-10
    gamma: float = 0.99
    lam: float = 1.0
    ent_coef: float = 0.0
    line_search_steps: int = 10
    kl_tolerance: float = 1.5
    fvp_subsample: int = 5
    normalize_advantages: bool = True
    vf_lr: float = 3e-4
    vf_epochs: int = 3
    vf_num_minibatches: int = 16
    vf_minibatch_size: int | None = None
    policy_hidden: tuple[int, ...] = (64, 64, 64)
    value_hidden: tuple[int, ...] = (64, 64, 64)
    init_log_std: float = 0.0
    obs_clip: float = 5.0
    obs_var_floor: float = 1e-2
    line_search_shrink: float = 0.5
    normalize_observations: bool = True
    normalize_value_targets: bool = False
    value_target_rate: float = 0.1
    asymmetric_critic: bool = False
    mean_last_action: bool = False

    def __post_init__(self) -> None:
        def bad(name: str, want: str) -> ValueError:
            return ValueError(f"TRPOConfig.{name} must be {want}, got {getattr(self, name)!r}")

        for name in ("normalize_observations", "normalize_value_targets", "asymmetric_critic", "mean_last_action",
                     "normalize_advantages"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "a bool")
        real = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)  # noqa: E731
        if not (real(self.line_search_shrink) and 0.0 < self.line_search_shrink < 1.0):
            raise bad("line_search_shrink", "in (0, 1)")
        if not (real(self.value_target_rate) and 0.0 < self.value_target_rate <= 1.0):
            raise bad("value_target_rate", "in (0, 1]")
        if not real(self.init_log_std):
            raise bad("init_log_std", "a finite number")
        if not (real(self.max_kl) and self.max_kl > 0):
            raise bad("max_kl", "> 0")
        if not (real(self.vf_lr) and self.vf_lr > 0):
            raise bad("vf_lr", "> 0")
        if not (real(self.gamma) and 0.0 < self.gamma <= 1.0):
            raise bad("gamma", "in (0, 1]")
        if not (real(self.lam) and 0.0 <= self.lam <= 1.0):
            raise bad("lam", "in [0, 1]")
        for name in ("vf_epochs", "vf_num_minibatches", "line_search_steps", "cg_iters", "fvp_subsample"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise bad(name, "an int >= 1")
        if self.vf_minibatch_size is not None and not (isinstance(self.vf_minibatch_size, int)
                                                       and self.vf_minibatch_size >= 1):
            raise bad("vf_minibatch_size", "None or an int >= 1")


# OpenAI baselines' `trpo_mpi.learn()` defaults, spelled out so that they stay so whatever TRPOConfig's defaults
# become (tests/test_learner.py checks them). The network sizes are the paper's (docs/paper.md, "TRPO"), not
# baselines' mlp.
BASELINES = TRPOConfig(
    max_kl=0.001, cg_iters=10, cg_damping=1e-2, gamma=0.99, lam=1.0, ent_coef=0.0, line_search_steps=10,
    line_search_shrink=0.5, kl_tolerance=1.5, fvp_subsample=5, normalize_advantages=True, vf_lr=3e-4, vf_epochs=3,
    init_log_std=0.0, normalize_observations=True, obs_clip=5.0, obs_var_floor=1e-2,
    normalize_value_targets=False, asymmetric_critic=False, mean_last_action=False,
)

PRESETS: dict[str, TRPOConfig] = {
    "baselines": BASELINES,
    # The toy env's 12.8K-sample batches give low-variance gradients; a 10x larger trust region lets a CPU
    # demo learn in a few dozen iterations instead of hundreds. Everything else is baselines'.
    "toy": TRPOConfig(max_kl=0.01),
    # The CPU demo of the grasp task (train.config.CPU_DEMO, which raises max_kl further): 20x baselines' trust
    # region, so that the policy moves measurably in minutes. Not for paper-scale runs.
    "demo": TRPOConfig(max_kl=0.02),
    # The issue-18 learner (docs/learner.md): a value fit that follows its targets (PopArt-style target
    # normalisation, 10 epochs at Adam 1e-3 as baselines' MuJoCo vf_stepsize), an asymmetric critic (noise-free
    # observation with the link forces, time left), baselines' MuJoCo max_kl 0.01 (what the GPU Table II runs
    # used). Each choice was measured on the toy task only (docs/learner.md); benchmarks/learner_variants.py
    # compares them on the grasp task.
    "learner": TRPOConfig(max_kl=0.01, normalize_value_targets=True, vf_epochs=10, vf_lr=1e-3,
                          asymmetric_critic=True),
}


# TRPOConfig fields added after checkpoints were first written (issue 18, 2026-12-15). Their defaults are what
# every run before them did, so a checkpoint whose saved config lacks them was written by a run with the defaults.
ADDED_CONFIG_FIELDS = ("line_search_shrink", "normalize_observations", "normalize_value_targets",
                       "value_target_rate", "asymmetric_critic", "mean_last_action")


def upgrade_meta(saved_meta: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's meta with the config fields it predates (ADDED_CONFIG_FIELDS) at their defaults."""
    config = saved_meta.get("config")
    if not isinstance(config, dict):
        return saved_meta
    defaults = {f.name: f.default for f in dataclasses.fields(TRPOConfig)}
    missing = {name: defaults[name] for name in ADDED_CONFIG_FIELDS if name not in config}
    return saved_meta if not missing else {**saved_meta, "config": {**config, **missing}}
