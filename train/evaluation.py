"""Evaluating trained policies on pre-grasp splits: success % with 95 % Wilson intervals (paper Sec. V-A).

"The resulting policy is evaluated once on every sample of the test set": one deterministic episode (mean
action) from every pre-grasp of the split, the batch padded to a multiple of ``pad`` scenes by repeating the
split's pre-grasps (padding scenes are simulated but not counted).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import numpy as np

from mjx_grasp import baselines, env as env_lib, objects as objects_lib, pregrasps as pregrasps_lib
from train import trpo


@dataclasses.dataclass(frozen=True)
class SplitResult:
    object: str
    split: str
    n: int                      # pre-grasps evaluated
    successes: int
    success_ids: tuple[int, ...]
    contacts: float | None = None  # mean sensing links (of 9) touching the object after the last control step
    unstable: int | None = None    # episodes whose physics blew up (rolled back, counted as not held)
    inexact: int | None = None     # episodes with a physics step the cull or a warp buffer left approximate

    @property
    def rate(self) -> float:
        return self.successes / self.n

    @property
    def ci(self) -> tuple[float, float]:
        return baselines.wilson_interval(self.successes, self.n)

    def as_dict(self) -> dict:
        lo, hi = self.ci
        out = {"object": self.object, "split": self.split, "n": self.n, "successes": self.successes,
               "success_rate": self.rate, "ci95_low": lo, "ci95_high": hi}
        for name in ("contacts", "unstable", "inexact"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out


def split_env(objects: Sequence[str | objects_lib.ObjectModel], split: str, contacts: bool, pose_noise: bool,
              preset: str, pad: int = 16, max_per_object: int | None = None,
              pregrasp_sets: Sequence[pregrasps_lib.PregraspSet] | None = None,
              ids: Sequence[np.ndarray] | None = None,
              **overrides) -> tuple[env_lib.GraspEnv, list[np.ndarray]]:
    """An env whose scenes start at every pre-grasp of ``split`` of each object (one sub-batch per object).

    ``objects``: names or ``objects.ObjectModel``s (a user's mesh, with its ``pregrasp_sets``).
    ``max_per_object`` keeps only the first N of each object's split (CPU demos; reported as such).
    ``pregrasp_sets``: one set per object (default: the stored ones of named objects). ``ids``: one index array
    per object, evaluated instead of the split (``split`` then only labels the results).
    """
    sets = list(pregrasp_sets) if pregrasp_sets is not None else [pregrasps_lib.load(n) for n in objects]
    ids = [s.split(split)[:max_per_object] for s in sets] if ids is None else [np.asarray(i) for i in ids]
    if any(len(i) == 0 for i in ids):
        raise ValueError(f"an object has no pre-grasps in split {split!r}")
    m = -(-max(len(i) for i in ids) // pad) * pad
    padded = [np.resize(i, m) for i in ids]  # repeats the split's ids to fill the batch
    env = env_lib.make_env(tuple(objects), contacts=contacts, pose_noise=pose_noise, preset=preset,
                           pregrasps=sets, pregrasp_ids=padded, num_envs=m * len(objects), **overrides)
    return env, ids


def evaluate_on_split(state: trpo.TrainState, run: int, objects: Sequence[str], split: str = "test", *,
                      contacts: bool, pose_noise: bool, preset: str, seed: int = 0,
                      max_per_object: int | None = None, **overrides) -> list[SplitResult]:
    """Success of run ``run``'s policy on every pre-grasp of ``split`` (or its first ``max_per_object``)."""
    env, ids = split_env(objects, split, contacts, pose_noise, preset, max_per_object=max_per_object, **overrides)
    return evaluate_on_env(env, ids, state, run, objects, split, seed=seed)


def evaluate_on_env(env: env_lib.GraspEnv, ids: Sequence[np.ndarray], state: trpo.TrainState, run: int,
                    objects: Sequence[str], split: str, seed: int = 0) -> list[SplitResult]:
    """As ``evaluate_on_split`` on an env made by ``split_env`` (reuse it across runs: one compile)."""
    one = trpo.select_run(state, run)
    out = trpo.evaluate(env, one, key=jax.random.PRNGKey(seed), deterministic=True)
    success = np.asarray(out["success"]).reshape(len(objects), -1)
    per_object = {k: np.asarray(out[k]).reshape(len(objects), -1) for k in ("n_contact", "unstable", "inexact")
                  if k in out}
    results = []
    for o, name in enumerate(objects):
        n = len(ids[o])
        ok = success[o, :n] > 0.5
        touch = float(np.mean(per_object["n_contact"][o, :n])) if "n_contact" in per_object else None
        count = {k: int(np.sum(per_object[k][o, :n] > 0.5)) if k in per_object else None
                 for k in ("unstable", "inexact")}
        results.append(SplitResult(name, split, n, int(ok.sum()), tuple(int(i) for i in ids[o][ok]), touch,
                                   **count))
    return results


def markdown(results: Sequence[SplitResult]) -> str:
    lines = ["| object | split | pre-grasps | success % | 95 % CI |", "| --- | --- | ---: | ---: | --- |"]
    notes = []
    for r in results:
        lo, hi = r.ci
        lines.append(f"| {r.object} | {r.split} | {r.n} | {100 * r.rate:.1f} | {100 * lo:.1f}-{100 * hi:.1f} |")
        if r.unstable:
            notes.append(f"- {r.object}: {r.unstable} of {r.n} episodes blew up (counted as not held)")
        if r.inexact:
            notes.append(f"- {r.object}: {r.inexact} of {r.n} episodes had an inexact physics step (approximate)")
    return "\n".join(lines + ([""] + notes if notes else []))


def check_objects(names: Sequence[str]) -> tuple[str, ...]:
    """Expand 'all' and refuse unknown names with the list of known ones."""
    names = list(names)
    if names == ["all"]:
        return objects_lib.OBJECTS
    for n in names:
        if n not in objects_lib.OBJECTS:
            raise ValueError(f"unknown object {n!r}: expected one of {', '.join(objects_lib.OBJECTS)} or 'all'")
    return tuple(names)
