"""The two CT columns of a table, each cached with what it depends on under ``<out>/ct/`` (a later run in that
folder with the same settings reuses it, compiling nothing):

- "CT", the paper's: one constant action for every object, `PAPER_CT_ACTION` (``ct/<object>-paper.json``);
- "CT (tuned)", ours: the best action of `mjx_grasp.baselines.constant_torque`'s grid per object, chosen on its
  train split (``ct/<object>.json``).

Both run the table's pre-grasps through one `baselines.ConstantTorqueRollout` an object (the action is traced).
docs/training.md, "Experiments", says why the paper's action is this one.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from mjx_grasp import io as fio
# The paper's one CT action (why this one: mjx_grasp.paper), the same closing as the physics score's.
from mjx_grasp.paper import PAPER_CT_ACTION
from train.config import ExperimentConfig
from train.experiments.cells import Cell, physics_record

MODES = {"paper": "CT", "tuned": "CT (tuned)"}   # mode -> column


class ConstantTorqueCache:
    """CT results per object and mode, in memory and in ``<dir>/ct/`` (`result`, `cell`).

    Files are read from ``write_dir`` or else ``read_dir`` (a run regenerated from another folder's checkpoints
    reads that folder's CT) and written to ``write_dir``.
    """

    def __init__(self, config: ExperimentConfig, pset: Callable[[str], Any], read_dir: Path | None = None,
                 write_dir: Path | None = None):
        self.config = config
        self.write_dir = Path(config.out) if write_dir is None else Path(write_dir)
        self.read_dir = self.write_dir if read_dir is None else Path(read_dir)
        self.pset = pset
        self.results: dict[tuple[str, str], dict] = {}   # (object, mode) -> {"info", "key", "outcomes"}
        self.rollouts: dict[str, Any] = {}                # object -> its ConstantTorqueRollout

    def _key(self, name: str, mode: str) -> dict:
        """What a CT result depends on: a cached one is reused only when all of it matches."""
        import jax
        import mujoco

        from mjx_grasp import baselines
        from mjx_grasp import env as env_lib
        from mjx_grasp import objects as objects_lib
        from mjx_grasp import pregrasps
        from mjx_grasp import scene as scene_lib

        c = self.config
        cfg = env_lib.make_config(c.preset, impl=c.impl)
        xml = scene_lib.scene_xml(objects_lib.load(name), cfg.scene)       # the object's and hand's geometry too
        key = {"object": name, "preset": c.preset, "env_config": repr(cfg),
               "scene_xml_sha256": hashlib.sha256(xml.encode()).hexdigest(),
               "pregrasps_sha256": pregrasps.content_hash(self.pset(name))}
        if mode == "tuned":     # the keys of the caches written before the paper's CT existed
            key |= {"grid": [list(g) for g in baselines.ct_grid()], "ct_max_train": c.ct_max_train}
        else:
            key |= {"action": list(PAPER_CT_ACTION)}
        return key | {"platform": jax.devices()[0].platform, "mujoco": mujoco.__version__}

    def _name(self, name: str, mode: str) -> str:
        return f"{name}.json" if mode == "tuned" else f"{name}-{mode}.json"

    def _save(self, name: str, mode: str) -> None:
        ct = self.results[(name, mode)]
        fio.write_text(self.write_dir / "ct" / self._name(name, mode),
                       json.dumps({"key": ct["key"], "info": ct["info"], "outcomes": ct["outcomes"],
                                   "physics": ct.get("physics", {})}, indent=1))

    def _cached(self, name: str, mode: str, key: dict) -> dict | None:
        label = f"  {MODES[mode]} {name}"
        for d in dict.fromkeys((self.write_dir, self.read_dir)):
            path = d / "ct" / self._name(name, mode)
            if not path.exists():
                continue
            try:
                cached = json.loads(path.read_text())
            except json.JSONDecodeError as e:
                print(f"{label}: unreadable cache {path} ({e}): recomputing", flush=True)
                continue
            if cached.get("key") == key:
                return {"info": cached["info"], "key": key, "outcomes": cached.get("outcomes", {}),
                        "physics": cached.get("physics", {}), "path": path}
            diff = sorted(k for k in key if cached.get("key", {}).get(k) != key[k])
            print(f"{label}: {path} was computed with other {', '.join(diff)}: recomputing", flush=True)
        return None

    def result(self, name: str, mode: str = "tuned") -> dict:
        """The CT action of ``name``: the paper's, or the grid search's on the train split (tuned).

        Cached in ``<dir>/ct/`` (written atomically as soon as the action is known, and again with each table's
        outcome): a later run in the same folder (a resumed time-limited one, or a process of
        ``gpu_session.sh table2all`` continued in another device session) reuses the action and the outcomes
        when `_key` matches, and compiles no CT program; a stale file (other settings, pre-grasps, scene
        geometry, physics config or platform) is recomputed and replaced, with a message.
        """
        if (name, mode) in self.results:
            return self.results[(name, mode)]
        key = self._key(name, mode)
        cached = self._cached(name, mode, key)
        if cached is not None:
            info = cached["info"]
            print(f"  {MODES[mode]} {name}: action {tuple(round(x, 2) for x in info['action'])} from "
                  f"{cached.pop('path')}", flush=True)
            self.results[(name, mode)] = cached
            return cached
        if mode == "paper":
            info = {"action": list(PAPER_CT_ACTION), "chosen": "the paper's: one action for every object"}
        else:
            info = self._grid(name)
        self.results[(name, mode)] = {"info": info, "key": key, "outcomes": {}}
        self._save(name, mode)
        return self.results[(name, mode)]

    def _grid(self, name: str) -> dict:
        from mjx_grasp import baselines

        c = self.config
        n_train = self._n_train(name)
        t0 = time.perf_counter()
        # split="train": the grid's own evaluation is on the (first K) train pre-grasps; the tables run the
        # chosen action on their own pre-grasps with the same rollout (one compiled program).
        res = baselines.constant_torque(name, self.pset(name), split="train", grid=baselines.ct_grid(),
                                        max_pregrasps=c.ct_max_train, rollout=self.rollout(name))
        info = {"action": list(res.action), "train_k": res.k, "train_n": res.n, "grid": res.grid,
                "grid_train_pregrasps": n_train, "seconds_grid": round(time.perf_counter() - t0, 2)}
        print(f"  CT (tuned) {name}: action {tuple(round(x, 2) for x in res.action)} chosen on {n_train} train "
              f"pre-grasps ({res.k}/{res.n} held), {info['seconds_grid']} s", flush=True)
        return info

    def _n_train(self, name: str) -> int:
        n = len(self.pset(name).split("train"))
        return n if self.config.ct_max_train is None else min(self.config.ct_max_train, n)

    def rollout(self, name: str, n: int | None = None):
        """The object's one CT rollout, sized for the grid (when the tuned column runs) or else ``n`` scenes."""
        if name not in self.rollouts:
            from mjx_grasp import baselines

            c = self.config
            if c.ct_tuned or n is None:
                n = len(baselines.ct_grid()) * self._n_train(name)
            per_chunk = -(-n // -(-n // c.ct_batch))          # as few chunks as the cap allows, evenly filled
            mult = baselines.BATCH_MULTIPLE
            batch = max(mult, -(-per_chunk // mult) * mult)
            self.rollouts[name] = baselines.ConstantTorqueRollout(name, self.pset(name), batch, c.preset,
                                                                  impl=c.impl)
        return self.rollouts[name]

    def cell(self, name: str, ids: np.ndarray, paper: float | None, mode: str = "tuned") -> Cell:
        """The column `MODES[mode]` of ``name`` on pre-grasps ``ids`` (outcome cached with the action)."""
        ct = self.result(name, mode)
        ids = np.asarray(ids)
        ids_key = ",".join(str(int(i)) for i in ids)
        physics = ct.setdefault("physics", {})     # ids -> {"unstable", "inexact"}: absent in older caches
        if ids_key not in ct["outcomes"] or ids_key not in physics:
            out = self.rollout(name, len(ids))(ids, ct["info"]["action"])
            ct["outcomes"][ids_key] = [bool(x) for x in np.asarray(out["success"], bool)]
            physics[ids_key] = {k: [bool(x) for x in np.asarray(out[k], bool)] for k in ("unstable", "inexact")}
            self._save(name, mode)
        ok = np.asarray(ct["outcomes"][ids_key], bool)
        record, failed = physics_record([np.asarray(physics[ids_key]["unstable"])],
                                        [np.asarray(physics[ids_key]["inexact"])])
        action = tuple(round(x, 2) for x in ct["info"]["action"])
        note = (f"the paper's CT: constant action {action} for every object" if mode == "paper"
                else f"constant action {action} chosen on the train split")
        note += f"; {failed}" if failed else ""
        detail = {"held_ids": [int(i) for i in ids[ok]], "ct": {k: v for k, v in ct["info"].items() if k != "grid"},
                  **record}
        if mode == "tuned":
            detail["ct_grid"] = ct["info"]["grid"]
        return Cell(MODES[mode], k=int(ok.sum()), n=len(ids), per_seed=[(int(ok.sum()), len(ids))], paper=paper,
                    note=note, outcomes=ok[None], detail=detail)
