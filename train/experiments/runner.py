"""The experiments' runner: trains (through train.driver, trainings shared across tables), caches the CT
baseline, and evaluates every cell the requested tables need."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mjx_grasp import io as fio
from train import provenance
from train.config import REPO, ExperimentConfig
from train.experiments.cells import Cell, learned_cell, p_cell, verdicts
from train.experiments.ct import ConstantTorqueCache
from train.experiments.paper import LEARNED, TEST_NOISE, TITLES, columns, pair_layout, paper_value, partner
from train.experiments.report import write_table

# What a table records of every test episode (the env's final metrics): held, blew up, inexact physics step.
EPISODE_OUTCOMES = ("success", "unstable", "inexact")


def _device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')} x{len(jax.devices())}"


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=5).stdout.strip() or None
    except Exception:
        return None


# (object, contacts, noise, preset, impl, max_test, pre-grasps hash) -> (test env, its ids): see Runner._eval_env.
_EVAL_ENVS: dict[tuple, tuple] = {}


class RunError(RuntimeError):
    """A run that cannot go on as asked (its command line exits with code 2 and this message)."""


def _variant_name(contacts: bool, noise: bool) -> str:
    return ("C" if contacts else "noC") + ("-N" if noise else "")


def plateaued(curves: dict[str, Sequence[float]], window: int, delta: float) -> bool:
    """Whether train success has stopped rising: for every column of a training, the mean of its last ``window``
    iterations exceeds the mean of the ``window`` before by less than ``delta`` (success as a fraction).
    False before 2 x window iterations, or with window 0 (a fixed budget)."""
    if window < 1 or not curves:
        return False
    for curve in curves.values():
        c = np.asarray(curve, float)
        if len(c) < 2 * window or not np.all(np.isfinite(c[-2 * window:])):
            return False
        if c[-window:].mean() - c[-2 * window:-window].mean() >= delta:
            return False
    return True


def _curves(history: dict[str, np.ndarray] | None, runs_of: dict[str, np.ndarray]) -> dict[str, list[float]] | None:
    """Mean train success (the stochastic policy on the iteration's own episodes) per iteration, per column."""
    if not history or "success" not in history or len(history["success"]) == 0:
        return None
    succ = np.asarray(history["success"], float)
    return {col: [round(float(x), 4) for x in succ[:, r].mean(axis=1)] for col, r in runs_of.items()}


class Runner:
    """Trains, evaluates and caches everything the requested tables need (trainings shared across tables)."""

    def __init__(self, config: ExperimentConfig):
        self.config = config
        self.out = Path(config.out)                 # where the tables are written
        # Where the trainings and CT caches live: the out folder, or the one a table is regenerated from.
        self.src = Path(config.from_checkpoints) if config.from_checkpoints else self.out
        self.trpo_config = config.trpo_config()
        self.trainings: dict[tuple, dict] = {}      # key -> {"state", "record", "env"}
        self.ct = ConstantTorqueCache(config, self.pset, read_dir=self.src, write_dir=self.out)
        self.psets: dict[str, Any] = {}

    # -- shared pieces --------------------------------------------------------------------------------------
    def pset(self, name: str):
        from mjx_grasp import pregrasps

        if name not in self.psets:
            self.psets[name] = pregrasps.load(name)
        return self.psets[name]

    def _train(self, key: tuple, env, num_runs: int, run_dir: Path, args_json: dict, label: str,
               obs_seen: np.ndarray | None = None, groups: dict[str, np.ndarray] | None = None) -> dict:
        """Train (or resume / reuse) ``num_runs`` runs on ``env``; cached under ``key``. obs_seen: see trpo.train.

        groups: column -> its run indices (a pair's -C and C runs), for the logged and recorded train success.
        Training runs in segments of `ExperimentConfig.plateau_window` iterations until every column's train
        success plateaus (`plateaued`), the budget of `iterations` is done, or the time limit is reached; every
        segment ends with a checkpoint, so a cut training continues where it stopped. With `from_checkpoints`
        nothing trains: the newest checkpoint is restored (`_restore`).
        """
        if key in self.trainings:
            return self.trainings[key]
        from train import checkpoint as ckpt
        from train import driver

        c = self.config
        runs_of = groups or {"all": np.arange(num_runs)}
        if c.from_checkpoints:
            return self._restore(key, env, num_runs, run_dir, args_json, label, obs_seen, runs_of)
        ckpt_dir = run_dir / "checkpoints"
        if not c.resume and ckpt.latest(ckpt_dir) is not None:
            raise SystemExit(f"error: {ckpt_dir} holds checkpoints; pass --resume (the default) to continue "
                             f"them, or another --out")

        def log_fn(i: int, m: dict[str, np.ndarray], dt: float) -> None:
            # Every iteration on a time budget (few of them, each worth seeing), else ten lines a training.
            if (c.train_time_limit is not None or i == 0 or (i + 1) % max(1, c.iterations // 10) == 0
                    or i + 1 == c.iterations):
                succ = np.asarray(m.get("success", np.full(num_runs, np.nan)))
                s = ", ".join(f"{col} {float(np.mean(succ[r])):.3f}" for col, r in runs_of.items()) if groups \
                    else f"{float(np.mean(succ)):.3f}"
                print(f"    {label}: iteration {i + 1}/{c.iterations}, train success {s}, "
                      f"return {float(np.mean(m['episode_return'])):.2f}, {dt:.1f} s", flush=True)

        t0 = time.perf_counter()
        times: list[float] = []
        history: dict[str, np.ndarray] | None = None
        latest = ckpt.latest(ckpt_dir) if c.resume else None
        if latest is not None:                                   # a resumed training: its curve so far
            done, _, _, history = ckpt.read(latest)
        else:
            done = 0
        stop = self._stop(done, _curves(history, runs_of))
        while True:
            # The next segment: to the next multiple of the window (at least two windows), or the budget; none
            # when stopped already (the state is restored and nothing runs).
            w = c.plateau_window
            target = done if stop else (min(c.iterations, max(2 * w, (done // w + 1) * w)) if w else c.iterations)
            limit = None if c.train_time_limit is None else c.train_time_limit - (time.perf_counter() - t0)
            training = driver.Training(self.trpo_config, target, num_runs=num_runs, seed=c.seed,
                                       checkpoint_every=c.checkpoint_every, iterations_per_call=c.iterations_per_call,
                                       time_limit_s=None if limit is None else max(1e-3, limit),
                                       keep_checkpoints=2)
            trained = driver.train(env, training, run_dir, args_json, replace_args=True, resume=c.resume or done > 0,
                                   log=[log_fn], obs_seen=obs_seen)
            times += trained.iteration_s
            history, done = trained.history, int(trained.state.iteration)
            if stop:
                break
            out_of_time = done < target or (c.train_time_limit is not None
                                            and time.perf_counter() - t0 >= c.train_time_limit)
            stop = self._stop(done, _curves(history, runs_of)) or ("time limit" if out_of_time else None)
            if stop:
                break
        wall = time.perf_counter() - t0
        state = trained.state
        earlier = 0.0
        if latest is not None and (run_dir / "summary.json").exists():   # resumed: the calls before this one
            earlier = float(json.loads((run_dir / "summary.json").read_text()).get("wall_s_all_calls", 0.0))
            if not times:                                       # reused as it was: this call added nothing
                earlier -= wall
        curves = _curves(history, runs_of)
        record = {
            "label": label, "run_dir": str(run_dir), "num_runs": num_runs, "num_envs": env.num_envs,
            "iterations": c.iterations, "iterations_done": int(state.iteration),
            "iterations_this_call": len(times), "stopped": stop,
            "plateau_window": c.plateau_window, "plateau_delta": c.plateau_delta,
            "wall_s": round(wall, 2), "wall_s_all_calls": round(earlier + wall, 2),
            "first_iteration_s": round(times[0], 2) if times else None,
            "mean_iteration_s_after_first": round(float(np.mean(times[1:])), 3) if len(times) > 1 else None,
            "device": _device(),
            "final_train_success": (float(np.mean(history["success"][-1]))
                                    if history and "success" in history else None),
            "train_success": curves,
        }
        fio.write_text(run_dir / "summary.json", json.dumps(record, indent=1))
        print(f"    {label}: {record['iterations_this_call']} iteration(s) in {wall:.1f} s "
              f"(first, with compile: {record['first_iteration_s']} s), {record['iterations_done']} in all, "
              f"stopped: {stop}", flush=True)
        self.trainings[key] = {"state": state, "record": record, "env": env}
        return self.trainings[key]

    def _stop(self, done: int, curves: dict[str, list[float]] | None) -> str | None:
        """Why a training at iteration ``done`` with train-success ``curves`` stops now, or None."""
        c = self.config
        if done >= c.iterations:
            return "budget"
        # Only at whole windows: a training cut by a time limit and continued stops where an uncut one would.
        w = c.plateau_window
        if curves and w and done % w == 0 and plateaued(curves, w, c.plateau_delta):
            return "plateau"
        return None

    def _restore(self, key: tuple, env, num_runs: int, run_dir: Path, args_json: dict, label: str,
                 obs_seen: np.ndarray | None, runs_of: dict[str, np.ndarray]) -> dict:
        """A training's newest checkpoint, loaded without training (`from_checkpoints`), with the record its
        ``summary.json`` has (rebuilt from the checkpoint, timings unknown, where that is older or missing)."""
        from train import checkpoint as ckpt
        from train import driver

        c = self.config
        path = ckpt.latest(run_dir / "checkpoints")
        if path is None:
            raise RunError(f"no checkpoint in {run_dir / 'checkpoints'} (--from-checkpoints trains nothing)")
        step = ckpt.read(path)[0]
        training = driver.Training(self.trpo_config, step, num_runs=num_runs, seed=c.seed,
                                   checkpoint_every=c.checkpoint_every, keep_checkpoints=None)
        trained = driver.train(env, training, run_dir, args_json, replace_args=False, resume=True, obs_seen=obs_seen)
        summary = run_dir / "summary.json"
        record = json.loads(summary.read_text()) if summary.exists() else {}
        if record.get("iterations_done") != step:
            print(f"    {label}: {summary} is missing or older than {path.name}: record rebuilt from the "
                  f"checkpoint", flush=True)
            record = {"label": label, "run_dir": str(run_dir), "num_runs": num_runs, "num_envs": env.num_envs,
                      "iterations": c.iterations, "iterations_done": step, "iterations_this_call": 0,
                      "stopped": None, "wall_s": None, "wall_s_all_calls": None, "first_iteration_s": None,
                      "mean_iteration_s_after_first": None, "device": "?",
                      "final_train_success": (float(np.mean(trained.history["success"][-1]))
                                              if "success" in trained.history else None),
                      "train_success": _curves(trained.history, runs_of)}
        print(f"    {label}: restored iteration {step} from {path}", flush=True)
        self.trainings[key] = {"state": trained.state, "record": record, "env": env}
        return self.trainings[key]

    def _args_json(self, obj: str, contacts: bool, noise: bool, num_envs: int, num_runs: int, **extra) -> dict:
        c = self.config
        return {"objects": [obj], "contacts": contacts, "noise": noise, "preset": c.preset, "num_envs": num_envs,
                "num_runs": num_runs, "seed": c.seed, "trpo_preset": c.trpo_preset, "max_kl": c.max_kl,
                "iterations": c.iterations, "plateau_window": c.plateau_window, "plateau_delta": c.plateau_delta,
                "checkpoint_every": c.checkpoint_every,
                "iterations_per_call": c.iterations_per_call, "written_by": "train.experiments", **extra}

    def ct_cell(self, name: str, ids: np.ndarray, paper: float | None, mode: str = "paper") -> Cell:
        """A CT column of ``name`` on pre-grasps ``ids``: the paper's, or ours tuned (`ct.ConstantTorqueCache`)."""
        return self.ct.cell(name, ids, paper, mode)

    def p_cell(self, name: str, ids: np.ndarray, paper: float | None) -> Cell:
        return p_cell(self.pset(name), ids, paper)

    # -- Table I ----------------------------------------------------------------------------------------------
    def table1_ids(self, name: str) -> np.ndarray:
        from mjx_grasp import objects as objects_lib

        pool = self.pset(name).split(self.config.table1_split)
        if self.config.pregrasps > len(pool):
            raise SystemExit(f"error: --pregrasps {self.config.pregrasps} > {len(pool)} pre-grasps in the "
                             f"{self.config.table1_split} split of {name}")
        rng = np.random.default_rng([self.config.seed, objects_lib.OBJECTS.index(name), 1])
        return np.sort(rng.choice(pool, self.config.pregrasps, replace=False))

    def requested(self, tables: Sequence[int], contacts: bool, noise: bool) -> bool:
        """Whether a learned column of ``tables`` (among those run) trains the policy (contacts, noise)."""
        c = self.config
        return any(LEARNED[t][col] == (contacts, noise) and (c.columns is None or col in c.columns)
                   for t in tables if t in c.table for col in LEARNED[t])

    def paired(self, table: int, column: str) -> bool:
        """Whether ``column`` trains in one program with its contacts partner: both policies are asked for (Table
        I: by Table I; II and III: by either, since III's -N columns are II's policies) and not turned off."""
        if self.config.separate_columns:
            return False
        contacts, noise = LEARNED[table][column]
        tables = (1,) if table == 1 else (2, 3)
        return self.requested(tables, contacts, noise) and self.requested(tables, not contacts, noise)

    def table1_learned(self, name: str, column: str, contacts: bool, ids: np.ndarray) -> Cell:
        import jax

        from train import driver, trpo

        c = self.config
        s, m, p = c.seeds, c.envs_per_pregrasp, len(ids)
        runs = p * s
        pair = self.paired(1, column)
        ids_key = tuple(int(i) for i in ids)
        # Run k = pregrasp (k // S), seed (k % S); run k owns envs k*M .. (k+1)*M - 1. Paired: the -C block of
        # P x S runs, then the C block.
        key = ("single-pair", name, ids_key) if pair else ("single", name, contacts, ids_key)
        if key not in self.trainings:
            blocks = 2 if pair else 1
            env_ids = np.tile(np.repeat(ids, s * m), blocks)
            env = driver.training_env((name,), contacts=contacts or pair, noise=False, preset=c.preset,
                                      num_envs=blocks * runs * m, pregrasp_sets=[self.pset(name)],
                                      pregrasp_ids=[env_ids], impl=c.impl)
            variant = "pair" if pair else _variant_name(contacts, False)
            run_dir = (self.src / "runs" / "single"
                       / f"{name}-{variant}-{c.preset}-{c.table1_split}-P{p}xM{m}-S{s}-seed{c.seed}")
            seen, groups, run_columns = pair_layout(runs) if pair else (None, None, None)
            extra = {"paired": run_columns} if pair else {}
            args = self._args_json(name, contacts or pair, False, m, blocks * runs, table=1,
                                   run_pregrasp=[int(i) for i in np.tile(np.repeat(ids, s), blocks)],
                                   pregrasp_index="absolute", **extra)
            label = f"T1 {name} " + ("-C+C" if pair else column)
            self._train(key, env, blocks * runs, run_dir, args, label, obs_seen=seen, groups=groups)
        tr = self.trainings[key]
        t0 = time.perf_counter()
        if "eval" not in tr:   # one evaluation of the whole program: both columns of a pair
            out = trpo.evaluate(tr["env"], tr["state"], key=jax.random.PRNGKey(c.seed), deterministic=True)
            tr["eval"] = {k: np.asarray(out[k]) > 0.5 for k in EPISODE_OUTCOMES}   # [K, M] each
        ev = tr["eval"]
        if pair:
            ev = {k: v[runs:] if contacts else v[:runs] for k, v in ev.items()}
        success = ev["success"]
        agreement = float(np.mean(success == success[:, :1]))
        # [P, S] each: each policy tested once (its first replica)
        first = {k: v[:, 0].reshape(p, s) for k, v in ev.items()}
        per_seed = {k: [v[:, j] for j in range(s)] for k, v in first.items()}
        # shared_seeds=False: seed j of one pre-grasp's policies is not seed j of another's (nested seeds).
        cell = learned_cell(column, per_seed["success"], ids, paper_value(1, name, column), shared_seeds=False,
                            unstable=per_seed["unstable"], inexact=per_seed["inexact"], replica_agreement=agreement,
                            seconds_eval=round(time.perf_counter() - t0, 2), training=tr["record"])
        return cell

    # -- Tables II and III ------------------------------------------------------------------------------------
    def multi_training(self, name: str, table: int, column: str, contacts: bool, train_noise: bool) -> tuple[dict, bool]:
        """The training of a Table II / III column (trained, resumed or reused): (its record, paired or not)."""
        from train import driver

        c = self.config
        pair_key = ("multi-pair", name, train_noise)
        # The same decision in Table II and III (paired() looks at both), so III's -N columns reuse II's training.
        pair = self.paired(table, column)
        key = pair_key if pair else ("multi", name, contacts, train_noise)
        if key not in self.trainings:
            runs = 2 * c.seeds if pair else c.seeds
            env = driver.training_env((name,), contacts=contacts or pair, noise=train_noise, preset=c.preset,
                                      num_envs=c.num_envs * runs, pregrasp_sets=[self.pset(name)], impl=c.impl)
            variant = ("pair" + ("-N" if train_noise else "")) if pair else _variant_name(contacts, train_noise)
            run_dir = self.src / "runs" / "multi" / f"{name}-{variant}-{c.preset}-E{c.num_envs}-S{c.seeds}-seed{c.seed}"
            seen, groups, run_columns = pair_layout(c.seeds) if pair else (None, None, None)
            extra = {"paired": run_columns} if pair else {}
            args = self._args_json(name, contacts or pair, train_noise, c.num_envs, runs, table="2/3", **extra)
            neg, posc = (partner(table, column), column) if contacts else (column, partner(table, column))
            label = f"T{table} {name} " + (f"{neg}+{posc}" if pair else column)
            if pair:   # this table's column names (Table III: "-C N", "C N")
                groups = {neg: groups["-C"], posc: groups["C"]}
            self._train(key, env, runs, run_dir, args, label, obs_seen=seen, groups=groups)
        return self.trainings[key], pair

    def multi_learned(self, name: str, table: int, column: str, contacts: bool, train_noise: bool) -> Cell:
        c = self.config
        tr, pair = self.multi_training(name, table, column, contacts, train_noise)
        test_noise = TEST_NOISE[table]
        t0 = time.perf_counter()
        ids = self.test_ids(name)
        per_seed = []
        for s in range(c.seeds):
            # The same evaluation key for every policy (common random numbers for the noisy Table III). A pair's
            # -C runs are tested on the contacts env: their normaliser zeroes the contact inputs.
            run = s + (c.seeds if pair and contacts else 0)
            per_seed.append(self.evaluate_split(tr["state"], run, name, ids, contacts or pair, test_noise,
                                                c.seed + s))
        return learned_cell(column, [o["success"] for o in per_seed], ids, paper_value(table, name, column),
                            unstable=[o["unstable"] for o in per_seed], inexact=[o["inexact"] for o in per_seed],
                            test_noise=test_noise, seconds_eval=round(time.perf_counter() - t0, 2),
                            training=tr["record"])

    def test_ids(self, name: str) -> np.ndarray:
        ids = self.pset(name).split("test")
        return ids if self.config.max_test is None else ids[: self.config.max_test]

    def evaluate_split(self, state, run: int, name: str, ids: np.ndarray, contacts: bool, noise: bool,
                       seed: int) -> dict[str, np.ndarray]:
        """`EPISODE_OUTCOMES` [len(ids)] bool each of run ``run``'s deterministic policy, once from every
        pre-grasp ``ids``.

        The steps of `evaluation.evaluate_on_split` (whose env, `evaluation.split_env`, is used as it is for the
        whole test split): the ids padded by repetition to a multiple of 16 scenes, `trpo.evaluate` of
        ``select_run(state, run)`` with key ``PRNGKey(seed)``, the first len(ids) scenes counted. The env is
        built once per (object, contacts, noise) and reused for every policy and seed, so the evaluation
        compiles once (`evaluate_on_split` builds a new env, i.e. a new jitted program, on every call).
        """
        import jax

        from train import trpo

        env, env_ids = self._eval_env(name, contacts, noise)
        assert np.array_equal(env_ids, ids)
        out = trpo.evaluate(env, trpo.select_run(state, run), key=jax.random.PRNGKey(seed), deterministic=True)
        return {k: np.asarray(out[k])[0, : len(ids)] > 0.5 for k in EPISODE_OUTCOMES}

    def _eval_env(self, name: str, contacts: bool, noise: bool):
        """The test env of (object, contacts, noise) and its pre-grasp ids, kept per process (`_EVAL_ENVS`): a
        second Runner (a table regenerated after its training) reuses its compiled evaluation."""
        from mjx_grasp import make_env
        from train import evaluation

        c = self.config
        key = (name, contacts, noise, c.preset, c.impl, c.max_test, self.pset(name).content_hash())
        if key not in _EVAL_ENVS:
            if c.max_test is None:
                env, ids = evaluation.split_env((name,), "test", contacts, noise, c.preset,
                                                impl=c.impl)
                ids = ids[0]
            else:
                ids = self.test_ids(name)
                padded = np.resize(ids, -(-len(ids) // 16) * 16)
                env = make_env((name,), contacts=contacts, pose_noise=noise, preset=c.preset,
                               pregrasps=[self.pset(name)], pregrasp_ids=[padded], num_envs=len(padded),
                               impl=c.impl)
            while len(_EVAL_ENVS) >= 6:
                _EVAL_ENVS.pop(next(iter(_EVAL_ENVS)))
            _EVAL_ENVS[key] = (env, np.asarray(ids))
        return _EVAL_ENVS[key]

    # -- a whole table ------------------------------------------------------------------------------------------
    def table(self, table: int) -> dict:
        c = self.config
        t0 = time.perf_counter()
        print(f"\n{TITLES[table]}", flush=True)
        rows = {}
        for name in c.objects:
            ids = self.table1_ids(name) if table == 1 else self.test_ids(name)
            # Learned columns first: a time-limited run (--train-time-limit) tests what it trained before it
            # spends time on the CT grid (cached, see ct.ConstantTorqueCache).
            cells = {}
            for column, (contacts, train_noise) in LEARNED[table].items():
                if c.columns is not None and column not in c.columns:
                    cells[column] = Cell(column, paper=paper_value(table, name, column), note="not run (--columns)",
                                         skipped=True)
                    continue
                if table == 1:
                    cells[column] = self.table1_learned(name, column, contacts, ids)
                else:
                    cells[column] = self.multi_learned(name, table, column, contacts, train_noise)
                print(f"  {name} {column}: {cells[column].text()}", flush=True)
            cells["P>0.5"] = self.p_cell(name, ids, paper_value(table, name, "P>0.5"))
            for mode, column, off in (("paper", "CT", c.skip_ct), ("tuned", "CT (tuned)", c.skip_ct or not c.ct_tuned)):
                paper = paper_value(table, name, column)
                cells[column] = (Cell(column, paper=paper, note="not run (--skip-ct / --no-ct-tuned)", skipped=True)
                                 if off else self.ct_cell(name, ids, paper, mode))
            cells = {col: cells[col] for col in columns(table)}
            rows[name] = {"pregrasp_ids": [int(i) for i in ids], "pregrasps_pose_sha256": self.pset(name).pose_hash(),
                          "cells": cells}
        result = {"table": table, "title": TITLES[table], "rows": rows, "seconds": round(time.perf_counter() - t0, 1)}
        result["verdicts"] = verdicts(table, rows)
        write_table(self.out, table, result, self.settings())
        return result

    def settings(self) -> dict:
        c = self.config
        s = {**c.to_json(), "merge": None}   # "merge": a key of the tables written before ExperimentConfig
        s["device"] = _device()
        s["git_commit"] = _git_commit()
        import jax

        s["jax"] = jax.__version__
        s["provenance"] = provenance.provenance()
        try:
            import mujoco

            s["mujoco"] = mujoco.__version__
        except Exception:
            pass
        from mjx_grasp import env as env_lib

        cfg = env_lib.make_config(c.preset)
        s["episode_steps"] = cfg.episode_steps
        s["ctrl_dt_s"] = cfg.ctrl_dt
        s["drop_duration_s"] = cfg.drop_duration
        return s
