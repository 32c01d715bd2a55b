"""Typed settings of a training command: what one run trains (`RunConfig`, saved as ``args.json``), how one
invocation runs it (`Launch`), and what an experiment of the paper's tables trains (`ExperimentConfig`).

Each is a frozen dataclass built once from the command line (train.cli, train.experiments.cli) from a named
preset (`RUN_PRESETS`, `EXPERIMENT_PRESETS`) and the flags given, then passed down unchanged. docs/training.md
says why the presets are what they are.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

REPO = Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """One training run of ``python -m train.trpo``: the env, the learner, its size and its evaluation.

    Field order and names are those of ``args.json`` (`to_json`); sizes are counts, `time_limit` seconds.
    """

    objects: tuple[str, ...] = ("drill",)
    mesh: str | None = None           # a user's mesh file (the run's object is named after its stem)
    mass: float | None = None         # kg, with `mesh`
    mesh_pregrasps: int | None = None  # pre-grasps generated for `mesh`
    contacts: bool = True             # observe the 27-D link forces
    noise: bool = False               # noisy object pose in the observation
    num_envs: int = 4096              # parallel episodes per run
    iterations: int = 100             # TRPO iterations in all
    preset: str = "paper"             # env preset, mjx_grasp.env.PRESETS
    trpo_preset: str = "baselines"    # train.trpo.PRESETS
    max_kl: float | None = None       # None: the TRPO preset's
    fixed_pregrasps: int = 0          # N > 0: train and evaluate on N fixed pre-grasps an object
    num_runs: int = 1                 # independent runs (seeds seed .. seed + K - 1)
    seed: int = 0
    max_pairs: int = -1               # broad-phase cull: -1 each object's validated value, 0 every pair
    impl: str = "jax"                 # MJX implementation: jax or warp
    checkpoint_every: int = 10
    iterations_per_call: int = 1
    time_limit: float | None = None   # wall-clock s of training (compile included)
    eval: bool = True                 # evaluate at the end
    eval_max: int = 0                 # first N test pre-grasps an object only; 0: all

    def trpo_config(self):
        """The learner's config: the TRPO preset with `max_kl` where given."""
        from train import trpo

        config = trpo.PRESETS[self.trpo_preset]
        return config if self.max_kl is None else dataclasses.replace(config, max_kl=self.max_kl)

    def to_json(self) -> dict[str, Any]:
        """The content of ``args.json`` (tuples as lists)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}

    def replace(self, **changes: Any) -> "RunConfig":
        if "objects" in changes and changes["objects"] is not None:
            changes["objects"] = tuple(changes["objects"])
        return dataclasses.replace(self, **changes)


RUN_FIELDS = tuple(f.name for f in dataclasses.fields(RunConfig))

# A CPU run is a demo that finishes in minutes on 2 cores: a few fixed pre-grasps (the best-scored), evaluated on
# those same ones before and after training, at 50x baselines' trust region (docs/training.md, "CPU demo").
CPU_DEMO = RunConfig(preset="short", num_envs=32, iterations=32, eval_max=32, trpo_preset="demo", max_kl=0.05,
                     fixed_pregrasps=8)
# A GPU run is the paper's: its preset, 4096 envs sampling the train split, evaluated on every test pre-grasp.
GPU_PAPER = RunConfig(preset="paper", num_envs=4096, iterations=100, eval_max=0, trpo_preset="baselines",
                      max_kl=None, fixed_pregrasps=0)
RUN_PRESETS = {"cpu-demo": "CPU_DEMO", "gpu-paper": "GPU_PAPER"}   # name -> attribute of this module

# What a resumed run whose args.json predates a field did (the field's old behaviour).
ADDED_FLAGS: dict[str, Any] = {"fixed_pregrasps": 0, "mesh": None, "mass": None, "mesh_pregrasps": None,
                               "max_pairs": -1, "impl": "jax"}
# Fields that steer one invocation only: given anew on --resume, they replace the saved values.
STEERING = ("iterations", "eval", "eval_max", "checkpoint_every", "iterations_per_call", "time_limit")


def run_preset(name: str) -> RunConfig:
    """The named preset (looked up now, so that a test may replace one)."""
    return globals()[RUN_PRESETS[name]]


def resumed(saved: Mapping[str, Any], base: RunConfig, steering: Mapping[str, Any]) -> tuple[RunConfig, set[str]]:
    """The config of a resumed run: `base` (preset and flags), then ADDED_FLAGS where `saved` (an old args.json)
    lacks them, then `saved`, then the `steering` fields given anew. Keys of `saved` that are not fields (an
    experiment's bookkeeping, e.g. "paired") are left out. Returns (config, the fields `saved` had)."""
    known = {k: v for k, v in saved.items() if k in RUN_FIELDS}
    changes = {**{k: v for k, v in ADDED_FLAGS.items() if k not in saved}, **known,
               **{k: v for k, v in steering.items() if k in STEERING}}
    return base.replace(**changes), set(known)


@dataclasses.dataclass(frozen=True)
class Launch:
    """How one invocation runs a `RunConfig` (never saved): where, resumed from what, shown how."""

    out: str
    resume: bool = False
    start_fresh: bool = False
    no_progress: bool = False
    devices: int = 1                              # devices the env batch is split over
    resume_from: Mapping[str, Any] | None = None  # {"checkpoint": name, "iteration": i} of a resumed run
    resume_skipped: tuple[Mapping[str, Any], ...] = ()  # damaged checkpoints set aside on the way


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """What ``python -m train.experiments`` trains and tests for the paper's tables (module doc there).

    Sizes: `num_envs` envs a policy and seed (Tables II/III); Table I `pregrasps` x `envs_per_pregrasp`.
    Field names are the flags' and the keys of ``settings`` in ``table<N>.json``.
    """

    table: tuple[int, ...] = (2,)
    objects: tuple[str, ...] = ("drill",)
    quick: bool = False
    out: str = str(REPO / "results")
    preset: str = "paper"
    iterations: int = 200                      # the budget a training (it stops earlier on a plateau)
    plateau_window: int = 10                   # W: stop when train success rose < plateau_delta over W (0: off)
    plateau_delta: float = 0.01                # success fraction (0.01 = 1 point)
    num_envs: int = 4096
    pregrasps: int = 100
    envs_per_pregrasp: int = 32
    table1_split: str = "test"
    columns: tuple[str, ...] | None = None     # learned columns to run (None: all)
    separate_columns: bool = False             # train -C and C as separate programs
    seeds: int = 3                             # independent trainings a learned cell (runs of one program)
    seed: int = 0
    trpo_preset: str = "baselines"
    max_kl: float | None = None
    impl: str = "jax"
    ct_max_train: int | None = None            # CT grid on the first K train pre-grasps (None: all)
    max_test: int | None = None                # Tables II/III: first K test pre-grasps only (None: all)
    ct_batch: int = 4096
    skip_ct: bool = False                      # both CT columns "not run"
    ct_tuned: bool = True                      # the "CT (tuned)" column (a grid search an object)
    checkpoint_every: int = 10
    train_time_limit: float | None = None      # wall-clock s a training
    iterations_per_call: int = 1
    resume: bool = True
    fast_compile: bool = False                 # XLA's jax_disable_most_optimizations
    from_checkpoints: str | None = None        # regenerate from this folder's trainings: nothing trains

    def trpo_config(self):
        from train import trpo

        config = trpo.PRESETS[self.trpo_preset]
        return config if self.max_kl is None else dataclasses.replace(config, max_kl=self.max_kl)

    def replace(self, **changes: Any) -> "ExperimentConfig":
        for name in ("table", "objects", "columns"):
            if changes.get(name) is not None:
                changes[name] = tuple(changes[name])
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}


EXPERIMENT_FIELDS = tuple(f.name for f in dataclasses.fields(ExperimentConfig))
# The paper's sizes (a GPU).
FULL = ExperimentConfig()
# The same code path at CPU size (tests, smoke runs; docs/training.md, "Quick experiments").
QUICK = FULL.replace(quick=True, out=str(REPO / "results" / "quick"), preset="tiny", objects=("donut",),
                     iterations=2, plateau_window=1, num_envs=8, pregrasps=2, envs_per_pregrasp=4, seeds=1,
                     ct_max_train=4, max_test=16, fast_compile=True)
EXPERIMENT_PRESETS = {"full": FULL, "quick": QUICK}
