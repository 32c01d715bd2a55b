"""train.experiments: cells, verdicts and table bookkeeping (fast, synthetic; the tests themselves in
tests/test_stats.py), every runner path on a faked learner
(fast), and ``--table 1 2 3 --quick`` end to end on CPU with the tables regenerated from its checkpoints (slow).

The end-to-end run is one subprocess shared by the table tests (module fixture): the CLI as a user runs it, its
XLA fast-compile mode kept out of the pytest process, Table III's -N columns reusing Table II's training, and
every compiled program cached in the repository's persistent cache (conftest.py) for the next run. It builds as
few programs as cover the compiled paths (docs/training.md, "Experiments", CPU cost); the paths that differ
only in bookkeeping (unpaired columns, noise-trained policies, the plateau stop) run on the faked learner.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from train import experiments as ex
from train.experiments import cli as ex_cli

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------------ statistics


def _outcomes(k: int, n: int, seeds: int = 1, shift: int = 0) -> np.ndarray:
    """[seeds, n]: k successes a seed, rolled by ``shift`` pre-grasps."""
    return np.roll(np.arange(n) < k, shift)[None].repeat(seeds, 0)


def _cell(column: str, k: int, n: int, seeds: int = 1, paper: float | None = 50.0, shift: int = 0) -> ex.Cell:
    return ex.Cell(column, k=k * seeds, n=n * seeds, per_seed=[(k, n)] * seeds, paper=paper,
                   outcomes=_outcomes(k, n, seeds, shift))


def test_cell_mean_over_seeds_and_its_interval():
    c = ex.learned_cell("C", [np.array([1, 1, 0, 0], bool), np.array([1, 0, 0, 0], bool)], np.arange(10, 14), 56.3)
    assert (c.k, c.n, c.seeds) == (3, 8, 2)
    assert c.pct == pytest.approx(100 * (0.5 + 0.25) / 2)
    lo, hi = c.ci
    assert 0 <= lo < c.pct < hi <= 100 and c.interval == "t"
    wlo, whi = (100 * v for v in ex.wilson(3, 8))
    assert lo <= wlo and hi >= whi                                   # widened to hold the pooled Wilson interval
    # Two seeds far apart (10 and 90 % of 10 pre-grasps): the t interval over seeds is far wider than Wilson's
    # of the 20 pooled trials, and is cut to [0, 100].
    apart = ex.learned_cell("C", [np.arange(10) < 1, np.arange(10) < 9], np.arange(10), None)
    assert apart.ci == (0.0, 100.0) and apart.pct == pytest.approx(50.0)
    t = ex.t_mean(apart.outcomes, True)
    # seeds' means 10 and 90 %: the seed term dominates, se ~ 40 points on ~1 df
    assert t.df == pytest.approx(1.0, abs=0.05) and t.se == pytest.approx(40.0, rel=0.01)
    assert c.detail["held_ids_per_seed"] == [[10, 11], [10]]
    assert "2 seeds" in c.text() and "n=8" in c.text()
    one = ex.learned_cell("C", [np.array([1, 1, 0, 0], bool)], np.arange(4), None)
    assert one.interval == "wilson" and one.ci == pytest.approx(tuple(100 * v for v in ex.wilson(2, 4)))
    d = c.as_dict()
    assert d["outcomes"] == ["1100", "1000"] and d["interval"] == "t"
    back = ex.cell_from_dict(d)
    assert np.array_equal(back.outcomes, c.outcomes) and back.ci == c.ci
    old = {k: v for k, v in d.items() if k not in ("outcomes", "shared_seeds")}   # a table written before outcomes
    assert np.array_equal(ex.cell_from_dict(old, list(range(10, 14))).outcomes, c.outcomes)
    empty = ex.Cell("P>0.5", paper=37.0)
    assert empty.text() == "n/a" and math.isnan(empty.pct) and not empty.available


def test_compare_is_paired_on_the_same_pregrasps():
    # 90 vs 10 of 100: resolved both ways.
    assert ex.compare(_cell("C", 90, 100), _cell("CT", 10, 100))["verdict"] == "holds (resolved)"
    assert ex.compare(_cell("C", 10, 100), _cell("CT", 90, 100))["verdict"] == "reversed (resolved)"
    # 20 vs 12 of 40 with every CT success also a C success: 8 discordant pairs all one way, p = 2 / 2^8; the
    # unpaired Wilson intervals [35, 65] and [18, 46] would overlap.
    c = ex.compare(_cell("C", 20, 40), _cell("CT", 12, 40))
    assert c["verdict"] == "holds (resolved)" and c["mcnemar"]["p"] == pytest.approx(2 / 256)
    assert c["diff"] == pytest.approx(20.0) and 0 < c["ci95"][0] < 20 < c["ci95"][1]
    # The same rates on shifted pre-grasps: 14 vs 6 discordant, p = 0.115: not resolved.
    c = ex.compare(_cell("C", 20, 40), _cell("CT", 12, 40, shift=14))
    assert c["verdict"] == "not resolved" and c["mcnemar"]["p"] == pytest.approx(0.1153, abs=1e-4)
    assert ex.compare(_cell("C", 6, 10), ex.Cell("P>0.5"))["verdict"] == "n/a"


def test_largest_gain_on_the_drill():
    """Table III's fourth claim: the drill's C N - -C N gain against every other object's, objects resampled apart."""
    rows = {}
    for name, (k_cn, k_n) in {"donut": (20, 20), "drill": (35, 5)}.items():
        cells = {c: _cell(c, 10, 40, seeds=2) for c in ex.columns(3)}
        cells["C N"], cells["-C N"] = _cell("C N", k_cn, 40, seeds=2), _cell("-C N", k_n, 40, seeds=2)
        rows[name] = {"pregrasp_ids": list(range(40)), "cells": cells}
    v = ex.verdicts(3, rows)
    gain = v["largest gain of C N over -C N on the drill"]
    (line,) = gain["pairs"]
    assert line["object"] == "donut" and line["verdict"] == "holds (resolved)"
    assert line["diff"] == pytest.approx(100 * (30 / 40 - 0)) and line["ci95"][0] > 0
    rows["drill"]["cells"]["C N"] = _cell("C N", 5, 40, seeds=2)
    assert ex.verdicts(3, rows)["largest gain of C N over -C N on the drill"]["pairs"][0]["verdict"] == "not resolved"
    assert "largest gain of C N over -C N on the drill" not in ex.verdicts(3, {"donut": rows["donut"]})


def test_plateau_detector():
    rising, flat = [0.1 * i for i in range(8)], [0.1, 0.2] + [0.3] * 6
    assert not ex.plateaued({"C": rising}, 2, 0.01)
    assert ex.plateaued({"C": flat}, 2, 0.01) and ex.plateaued({"C": flat}, 3, 0.01)
    assert not ex.plateaued({"C": flat, "-C": rising}, 2, 0.01)     # every column of the training
    assert not ex.plateaued({"C": flat[:3]}, 2, 0.01)                # fewer than two windows
    assert not ex.plateaued({"C": flat}, 0, 0.01)                    # window 0: the whole budget


# ------------------------------------------------------------------------------------------ bookkeeping


def _synthetic(table: int) -> dict:
    rows = {}
    for o, name in enumerate(("donut", "drill")):
        cells = {"P>0.5": ex.Cell("P>0.5", paper=ex.PAPER[table][name]["P>0.5"], note="no scores"),
                 "CT": _cell("CT", 10 + o, 40, paper=ex.PAPER[table][name]["CT"]),
                 "CT (tuned)": _cell("CT (tuned)", 14 + o, 40, paper=None)}
        for j, col in enumerate(ex.LEARNED[table]):
            cells[col] = _cell(col, 20 + 5 * j, 40, seeds=2, paper=ex.PAPER[table][name][col])
        rows[name] = {"pregrasp_ids": list(range(40)), "cells": cells}
    result = {"table": table, "title": ex.TITLES[table], "rows": rows, "seconds": 1.0}
    result["verdicts"] = ex.verdicts(table, rows)
    return result


@pytest.mark.parametrize("table", [1, 2, 3])
def test_outputs_of_a_synthetic_table(tmp_path, table):
    result = _synthetic(table)
    settings = {"preset": "tiny", "episode_steps": 8, "drop_duration_s": 0.1, "iterations": 2, "trpo_preset": "baselines",
                "max_kl": None, "seeds": 2, "seed": 0, "device": "cpu", "quick": True, "pregrasps": 2,
                "envs_per_pregrasp": 4, "table1_split": "test", "num_envs": 8, "ct_max_train": 4, "max_test": 16}
    paths = ex.write_table(tmp_path, table, result, settings)
    assert all(p.stat().st_size > 0 for p in paths.values())
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(paths["csv"].open()))
    assert len(rows) == 2 * len(ex.columns(table))
    assert [r["column"] for r in rows[: len(ex.columns(table))]] == list(ex.columns(table))
    md = paths["md"].read_text()
    assert "| object |" in md and "n/a" in md and "## Verdict" in md and "t p = " in md   # 2 seeds: the t-test
    assert md.splitlines()[2] == ("**preset `tiny`: T = 8 steps of 10 ms (0.08 s) + 2 x 0.1 s drop test; 2 TRPO "
                                  "iterations; not the paper's episode (a CPU / --quick size)**")
    assert rows[0]["preset"] == "tiny" and rows[0]["episode_steps"] == "8" and rows[0]["iterations"] == "2"
    data = json.loads(paths["json"].read_text())
    assert set(data["rows"]["drill"]["cells"]) == set(ex.columns(table))
    claims = set(result["verdicts"])
    assert {"learned > CT", "contacts >= no contacts"} <= claims
    assert (table == 3) == any("noise" in c for c in claims) == any("drill" in c for c in claims)
    # 2 objects x learned columns against CT; contacts pairs: 1 per object (I, II) or 2 (III).
    assert len(result["verdicts"]["learned > CT"]["pairs"]) == 2 * len(ex.LEARNED[table])
    assert len(result["verdicts"]["contacts >= no contacts"]["pairs"]) == 2 * (2 if table == 3 else 1)


_SETTINGS = {"preset": "short", "episode_steps": 100, "drop_duration_s": 0.5, "iterations": 40,
             "trpo_preset": "baselines", "max_kl": 0.01, "seeds": 1, "seed": 0, "device": "gpu:H200", "quick": False,
             "pregrasps": 100, "envs_per_pregrasp": 32, "table1_split": "test", "num_envs": 1024,
             "ct_max_train": None, "max_test": None, "train_time_limit": 300.0}


def test_merge_takes_each_learned_cell_from_the_run_that_trained_it(tmp_path):
    """One process per object and column (the GPU session's layout), merged into one Table II."""
    full = _synthetic(2)
    for name in ("drill", "donut"):
        for col in ("C", "-C"):
            rows = {name: {"pregrasp_ids": full["rows"][name]["pregrasp_ids"],
                           "cells": {c: (ex.Cell(c, paper=cell.paper, note="not run (--columns)", skipped=True)
                                         if c in ex.LEARNED[2] and c != col else cell)
                                     for c, cell in full["rows"][name]["cells"].items()}}}
            part = {"table": 2, "title": ex.TITLES[2], "rows": rows, "seconds": 2.0,
                    "verdicts": ex.verdicts(2, rows)}
            ex.write_table(tmp_path / f"{name}{col}", 2, part, {**_SETTINGS, "objects": [name], "columns": [col],
                                                                 "provenance": {"cpu": f"host-{name}{col}"}})
    sources = [tmp_path / f"{n}{c}" for n in ("drill", "donut") for c in ("C", "-C")]
    merged = ex.merge(2, sources, tmp_path / "all", rescore=False)
    assert list(merged["rows"]) == ["donut", "drill"]                       # the paper's row order
    for name in ("donut", "drill"):
        for col, cell in full["rows"][name]["cells"].items():
            got = merged["rows"][name]["cells"][col]
            assert (got.k, got.n, got.skipped) == (cell.k, cell.n, False), (name, col)
    assert merged["verdicts"] == full["verdicts"]
    data = json.loads((tmp_path / "all" / "table2.json").read_text())
    assert data["settings"]["objects"] == ["donut", "drill"] and len(data["settings"]["merged_from"]) == 4
    # each source's machine, in the order of merged_from
    assert [p["cpu"] for p in data["settings"]["provenance"]] == [f"host-{p.name}" for p in sources]
    assert data["settings"]["columns"] == ["-C", "C"]
    assert "not run" not in (tmp_path / "all" / "table2.md").read_text()
    # rescore: P>0.5 from the physics scores stored in the pre-grasp files now.
    from mjx_grasp import baselines, pregrasps

    rescored = ex.merge(2, sources, tmp_path / "rescored")
    k, n, missing = baselines.p_above(pregrasps.load("drill"), np.arange(40))
    got = rescored["rows"]["drill"]["cells"]["P>0.5"]
    assert (got.k, got.n, got.detail["missing_scores"]) == (k, n, missing)
    assert rescored["rows"]["drill"]["cells"]["CT"].k == full["rows"]["drill"]["cells"]["CT"].k
    # Runs of other settings, or with disagreeing baselines, are not one table.
    other = json.loads((tmp_path / "drillC" / "table2.json").read_text())
    other["settings"]["iterations"] = 41
    (tmp_path / "drillC" / "table2.json").write_text(json.dumps(other))
    with pytest.raises(ValueError, match="iterations"):
        ex.merge(2, sources, tmp_path / "bad", rescore=False)
    other["settings"]["iterations"] = 40
    other["rows"]["drill"]["cells"]["CT"]["k"] += 1
    (tmp_path / "drillC" / "table2.json").write_text(json.dumps(other))
    with pytest.raises(ValueError, match="baselines differ"):
        ex.merge(2, sources, tmp_path / "bad", rescore=False)
    with pytest.raises(ValueError, match="not found"):
        ex.merge(2, [tmp_path / "nowhere"], tmp_path / "bad")
    # The same ids of another pre-grasp set (their poses' hashes differ) are not the same pre-grasps.
    other["rows"]["drill"]["cells"]["CT"]["k"] -= 1
    for src, pose in (("drillC", "a" * 64), ("drill-C", "b" * 64)):
        rec = json.loads((tmp_path / src / "table2.json").read_text())
        rec["rows"]["drill"]["pregrasps_pose_sha256"] = pose
        (tmp_path / src / "table2.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="another pre-grasp set"):
        ex.merge(2, sources, tmp_path / "bad", rescore=False)
    # ... and P>0.5 is not rescored from stored pre-grasps other than the ones the runs tested.
    (tmp_path / "drillC" / "table2.json").write_text(json.dumps(other))    # its CT agrees again
    for src in ("drillC", "drill-C"):
        rec = json.loads((tmp_path / src / "table2.json").read_text())
        rec["rows"]["drill"]["pregrasps_pose_sha256"] = "a" * 64
        (tmp_path / src / "table2.json").write_text(json.dumps(rec))
    assert ex.merge(2, sources, tmp_path / "kept", rescore=False)["rows"]["drill"]["cells"]["CT"].k == \
        full["rows"]["drill"]["cells"]["CT"].k
    with pytest.raises(ValueError, match="cannot be rescored"):
        ex.merge(2, sources, tmp_path / "bad")
    # Cells of the two physics backends are not one table (a table from before "impl" was recorded ran on jax).
    rec = json.loads((tmp_path / "drillC" / "table2.json").read_text())
    assert "impl" not in rec["settings"]
    rec["settings"]["impl"] = "jax"
    (tmp_path / "drillC" / "table2.json").write_text(json.dumps(rec))
    ex.merge(2, sources, tmp_path / "kept", rescore=False)
    rec["settings"]["impl"] = "warp"
    (tmp_path / "drillC" / "table2.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="impl = 'jax', but .* has 'warp'"):
        ex.merge(2, sources, tmp_path / "bad", rescore=False)


def test_merge_takes_ct_from_the_run_that_computed_it(tmp_path):
    """One process a column (--columns), the C one with --skip-ct: merge takes CT from the -C process."""
    full = _synthetic(2)
    name = "drill"
    for col in ("C", "-C"):
        cells = {}
        for c, cell in full["rows"][name]["cells"].items():
            if (c in ex.LEARNED[2] and c != col) or (c == "CT" and col == "C"):
                cell = ex.Cell(c, paper=cell.paper, note="not run", skipped=True)
            cells[c] = cell
        rows = {name: {"pregrasp_ids": full["rows"][name]["pregrasp_ids"], "cells": cells}}
        part = {"table": 2, "title": ex.TITLES[2], "rows": rows, "seconds": 1.0, "verdicts": ex.verdicts(2, rows)}
        ex.write_table(tmp_path / col, 2, part, {**_SETTINGS, "objects": [name], "columns": [col]})
    for order in (("C", "-C"), ("-C", "C")):          # the skipped CT may come first or last
        merged = ex.merge(2, [tmp_path / c for c in order], tmp_path / "all", rescore=False)
        got, want = merged["rows"][name]["cells"]["CT"], full["rows"][name]["cells"]["CT"]
        assert (got.k, got.n, got.skipped) == (want.k, want.n, False)
        assert merged["verdicts"]["learned > CT"] == ex.verdicts(2, {name: full["rows"][name]})["learned > CT"]


def _fake_ct(monkeypatch) -> dict:
    """The CT rollout and grid search faked (their own tests are in test_baselines.py): success where the
    pre-grasp id is a multiple of 3; every rollout call's action is recorded."""
    from mjx_grasp import baselines

    calls = {"rollout": 0, "grid": 0, "run": 0, "actions": []}

    class FakeRollout:
        def __init__(self, *args, **kw):
            calls["rollout"] += 1

        def __call__(self, ids, action):
            calls["run"] += 1
            calls["actions"].append(tuple(np.asarray(action, float).reshape(-1)[:4]))
            ids = np.asarray(ids)
            return {"success": ids % 3 == 0, "unstable": ids % 4 == 1, "inexact": np.zeros(len(ids), bool)}

    def fake_ct(name, pset, split, grid, max_pregrasps, rollout):
        calls["grid"] += 1
        return baselines.CTResult(object=name, action=(0.5, 0.5, 0.5, 0.5 if name == "drill" else 0.0),
                                  grid=[{"action": [1.0] * 4}], split=split, k=5, n=10, success=np.zeros(10, bool),
                                  ids=np.arange(10))

    monkeypatch.setattr(baselines, "ConstantTorqueRollout", FakeRollout)
    monkeypatch.setattr(baselines, "constant_torque", fake_ct)
    return calls


def _runner(tmp_path, *extra) -> ex.Runner:
    p = ex_cli.parser()
    return ex.Runner(ex_cli.resolve(p.parse_args(["--table", "2", "--quick", "--out", str(tmp_path), *extra]), p))


def test_ct_column_is_one_action_for_every_object(tmp_path, monkeypatch):
    """The paper's CT: the same constant action (full flexion, spread motor off) on every object, no grid; the
    per-object grid is the extra column "CT (tuned)"."""
    calls = _fake_ct(monkeypatch)
    runner = _runner(tmp_path)
    ids = np.arange(12)
    cells = {name: runner.ct_cell(name, ids, 48.3, "paper") for name in ("donut", "drill")}
    assert calls["grid"] == 0 and set(calls["actions"]) == {ex.PAPER_CT_ACTION}
    assert ex.PAPER_CT_ACTION == (1.0, 1.0, 1.0, 0.0)
    for cell in cells.values():
        assert cell.column == "CT" and cell.detail["ct"]["action"] == list(ex.PAPER_CT_ACTION)
        assert (cell.k, cell.n) == (4, 12) and "for every object" in cell.note
    tuned = {name: runner.ct_cell(name, ids, None, "tuned") for name in ("donut", "drill")}
    assert calls["grid"] == 2 and calls["rollout"] == 2               # one rollout an object, both columns
    assert {tuple(c.detail["ct"]["action"]) for c in tuned.values()} == {(0.5, 0.5, 0.5, 0.0), (0.5, 0.5, 0.5, 0.5)}
    assert all(c.column == "CT (tuned)" and "chosen on the train split" in c.note for c in tuned.values())


def test_ct_is_cached_in_the_out_folder_and_reused(tmp_path, monkeypatch):
    """Runner.ct_cell: the grid runs once; a new Runner on the same folder compiles no CT program; a changed
    setting recomputes; the paper's CT has a file of its own, which no grid setting invalidates."""
    calls = _fake_ct(monkeypatch)

    def counts():
        return {k: calls[k] for k in ("rollout", "grid", "run")}

    ids = np.arange(12)
    cell = _runner(tmp_path).ct_cell("donut", ids, 48.3, "tuned")
    assert (cell.k, cell.n) == (4, 12) and counts() == {"rollout": 1, "grid": 1, "run": 1}
    cache = json.loads((tmp_path / "ct" / "donut.json").read_text())
    assert cache["info"]["action"] == [0.5, 0.5, 0.5, 0.0] and cache["key"]["preset"] == "tiny"
    again = _runner(tmp_path).ct_cell("donut", ids, 48.3, "tuned")    # new process, same folder: from the file
    assert (again.k, again.n, again.detail["held_ids"]) == (cell.k, cell.n, cell.detail["held_ids"])
    assert counts() == {"rollout": 1, "grid": 1, "run": 1}
    other_ids = _runner(tmp_path).ct_cell("donut", ids[:6], 48.3, "tuned")   # cached action, new pre-grasps
    assert (other_ids.k, other_ids.n) == (2, 6) and counts() == {"rollout": 2, "grid": 1, "run": 2}
    paper = _runner(tmp_path).ct_cell("donut", ids, 48.3, "paper")
    assert counts() == {"rollout": 3, "grid": 1, "run": 3} and (tmp_path / "ct" / "donut-paper.json").exists()
    _runner(tmp_path, "--ct-max-train", "3").ct_cell("donut", ids, 48.3, "tuned")   # another setting: the grid again
    assert calls["grid"] == 2
    again = _runner(tmp_path, "--ct-max-train", "3").ct_cell("donut", ids, 48.3, "paper")   # ... not for CT
    assert calls["run"] == 4 and again.outcomes.tolist() == paper.outcomes.tolist()
    (tmp_path / "ct" / "donut.json").write_text("{not json")         # a broken file is recomputed, not trusted
    _runner(tmp_path).ct_cell("donut", ids, 48.3, "tuned")
    assert calls["grid"] == 3 and json.loads((tmp_path / "ct" / "donut.json").read_text())["key"]["ct_max_train"] == 4


def test_paper_numbers_are_the_papers():
    assert ex.PAPER[1]["donut"] == {"P>0.5": 37, "CT": 57, "-C": 81, "C": 91}
    assert ex.PAPER[2]["drill"]["C"] == 25.6 and ex.PAPER[3]["tape"]["C N"] == 44.4
    for t in (1, 2, 3):
        assert set(ex.PAPER[t]) == {"donut", "bottle", "hammer", "drill", "tape"}
        assert all(tuple(v) == tuple(c for c in ex.columns(t) if c != "CT (tuned)") for v in ex.PAPER[t].values())
        assert ex.paper_value(t, "drill", "CT (tuned)") is None


# ------------------------------------------------------------------------------------ a faked learner


class _FakeState:
    def __init__(self, iteration: int, runs: int, run: int | None = None):
        self.iteration, self.runs, self.run = iteration, runs, run


class _FakeEnv:
    def __init__(self, contacts: bool, noise: bool, num_envs: int, ids: np.ndarray | None = None):
        self.contacts, self.noise, self.num_envs, self.ids = contacts, noise, num_envs, ids


def _ok(ids: np.ndarray, run: int, noise: bool) -> np.ndarray:
    """The faked policies' outcomes: run k holds pre-grasp i when (i + k + noise) % 3 == 0."""
    return (np.asarray(ids) + run + int(noise)) % 3 == 0


@pytest.fixture
def fake_learner(monkeypatch):
    """driver.training_env / driver.train / trpo.evaluate / select_run and the test envs faked: no compile. Train
    success of every run is 0.1 (i + 1) up to 0.3 at iteration i (a plateau from the fourth iteration on)."""
    from train import checkpoint as ckpt
    from train import driver, trpo

    log = {"envs": [], "segments": []}

    def training_env(objects, *, contacts, noise, preset, num_envs, pregrasp_sets, pregrasp_ids=None, **kw):
        env = _FakeEnv(contacts, noise, num_envs, None if pregrasp_ids is None else np.asarray(pregrasp_ids[0]))
        log["envs"].append(env)
        return env

    def train(env, training, run_dir, args, *, replace_args, resume, obs_seen=None, **kw):
        """Resumes from and writes real checkpoint files (of a one-leaf tree), as trpo.train does."""
        driver.write_args(run_dir, args, replace_args)
        latest = ckpt.latest(run_dir / "checkpoints") if resume else None
        done = 0 if latest is None else ckpt.read(latest)[0]
        log["segments"].append((run_dir.name, done, training.iterations))
        target = max(done, training.iterations)
        curve = np.minimum(0.3, 0.1 * (np.arange(target) + 1))
        history = {"success": np.repeat(curve[:, None], training.num_runs, 1),
                   "episode_return": np.zeros((target, training.num_runs))}
        if target > done:
            ckpt.save(run_dir / "checkpoints", target, {"x": np.zeros(1)}, {}, history, keep=2)
        return driver.Trained(_FakeState(target, training.num_runs), history, [0.1] * (target - done), 0.1)

    def evaluate(env, state, key=None, deterministic=True):
        """The env's final metrics: success as `_ok`, an inexact physics step from pre-grasps 5, 10, ..., no
        blow-up."""
        if state.run is not None:                         # one run on a test env
            ids, shape = env.ids, (1, -1)
            success = _ok(ids, state.run, env.noise)
        else:                                             # Table I: every run on its own pre-grasp's M envs
            m = env.num_envs // state.runs
            ids, shape = env.ids, (state.runs, m)
            success = _ok(ids, np.repeat(np.arange(state.runs), m), False)
        out = {"success": success, "inexact": (ids % 5 == 0) & (ids > 0), "unstable": np.zeros(len(ids), bool)}
        return {k: v.reshape(shape).astype(float) for k, v in out.items()}

    def eval_env(self, name, contacts, noise):
        ids = self.test_ids(name)
        return _FakeEnv(contacts, noise, len(ids), ids), ids

    monkeypatch.setattr(driver, "training_env", training_env)
    monkeypatch.setattr(driver, "train", train)
    monkeypatch.setattr(trpo, "evaluate", evaluate)
    monkeypatch.setattr(trpo, "select_run", lambda state, k: _FakeState(state.iteration, 1, k))
    monkeypatch.setattr(ex.Runner, "_eval_env", eval_env)
    _fake_ct(monkeypatch)
    return log


def _fake_run(tmp_path, *extra) -> tuple[ex.Runner, dict[int, dict]]:
    p = ex_cli.parser()
    c = ex_cli.resolve(p.parse_args(["--table", "1", "2", "3", "--quick", "--out", str(tmp_path), "--seeds", "2",
                                     "--iterations", "20", "--plateau-window", "2", *extra]), p)
    runner = ex.Runner(c)
    return runner, {t: runner.table(t) for t in c.table}


def test_every_table_and_column_on_a_faked_learner(tmp_path, fake_learner):
    """Which run of which training each cell reads, the pairing, the -N columns shared by Tables II and III, the
    noise-trained pair, the plateau stop, and the verdicts' structure, with the learner faked (`fake_learner`)."""
    runner, res = _fake_run(tmp_path)
    s, p = 2, ex.QUICK.pregrasps
    # Table I: run k of a pair's C block (after P x S -C runs) is pre-grasp k // S, seed k % S.
    ids = np.asarray(res[1]["rows"]["donut"]["pregrasp_ids"])
    cells = res[1]["rows"]["donut"]["cells"]
    for col, block in (("-C", 0), ("C", 1)):
        want = [_ok(ids, block * p * s + np.arange(p) * s + j, False) for j in range(s)]
        assert cells[col].outcomes.tolist() == np.array(want).tolist() and not cells[col].shared_seeds
        assert cells[col].detail["replica_agreement"] == 1.0
    # Tables II / III: seed j of -C is run j, of C run S + j; III tests the same policies under noise.
    test = runner.test_ids("donut")
    t2, t3 = res[2]["rows"]["donut"]["cells"], res[3]["rows"]["donut"]["cells"]
    for col, noise_col, block in (("-C", "-C -N", 0), ("C", "C -N", 1)):
        assert t2[col].outcomes.tolist() == [_ok(test, block * s + j, False).tolist() for j in range(s)]
        assert t3[noise_col].outcomes.tolist() == [_ok(test, block * s + j, True).tolist() for j in range(s)]
        assert t3[noise_col].detail["training"]["run_dir"] == t2[col].detail["training"]["run_dir"]
    noisy = t3["C N"].detail["training"]
    assert noisy["run_dir"] == t3["-C N"].detail["training"]["run_dir"] and "pair-N" in noisy["run_dir"]
    assert [e.noise for e in fake_learner["envs"]] == [False, False, True]   # T1 pair, T2 pair, T3 noise pair
    # Plateau: curves flat from iteration 4 on; checked every 2 iterations from 4: stopped at 6 of 20.
    for tr, cols in ((cells["C"].detail["training"], ["-C", "C"]), (t2["C"].detail["training"], ["-C", "C"]),
                     (noisy, ["-C N", "C N"])):
        assert (tr["iterations_done"], tr["stopped"], tr["iterations"]) == (6, "plateau", 20)
        assert list(tr["train_success"]) == cols and all(len(v) == 6 for v in tr["train_success"].values())
    segments = [(start, end) for name, start, end in fake_learner["segments"] if name == Path(noisy["run_dir"]).name]
    assert segments == [(0, 4), (4, 6)]
    # Every cell records its episodes' physics failures, and says so in its note (the faked evaluation: inexact
    # from pre-grasps 5, 10, ...; the faked CT: blow-ups from 1, 5, 9, ...).
    inexact = int(np.sum((test % 5 == 0) & (test > 0)))
    assert t2["C"].detail["inexact_per_seed"] == [inexact] * s and t2["C"].detail["unstable_per_seed"] == [0] * s
    assert t2["C"].note == (f"{s * inexact} of {s * len(test)} episodes had an inexact physics step (approximate "
                            f"outcome)" if inexact else "")
    blown = int(np.sum(test % 4 == 1))
    assert t2["CT"].detail["unstable_per_seed"] == [blown]
    assert f"{blown} of {len(test)} episodes blew up" in t2["CT"].note
    # CT, both columns; verdicts on every claim, paired.
    for t in (1, 2, 3):
        row = res[t]["rows"]["donut"]["cells"]
        assert row["CT"].detail["ct"]["action"] == list(ex.PAPER_CT_ACTION) and row["CT (tuned)"].available
        for claim in res[t]["verdicts"].values():
            assert all("verdict" in pair for pair in claim["pairs"])
    assert all("t p = " in pair["text"] and "2 seeds" in pair["text"]      # 2 seeds: the random-effects t-test
               for pair in res[2]["verdicts"]["learned > CT"]["pairs"])
    # Regenerated from the checkpoints (through the command line's settings reader): the same tables.
    jobs = ex_cli.regenerated(ex_cli.parser().parse_args(["--table", "1", "2", "3", "--from-checkpoints",
                                                          str(tmp_path)]), ex_cli.parser())
    ((config, tables),) = jobs
    assert tables == [1, 2, 3] and config.from_checkpoints == str(tmp_path) and config.seeds == s
    before = len(fake_learner["segments"])
    regen = ex.Runner(config)
    for t in tables:
        again = regen.table(t)
        assert _without_timings(json.loads((tmp_path / "from-checkpoints" / f"table{t}.json").read_text())["rows"]) \
            == _without_timings(json.loads((tmp_path / f"table{t}.json").read_text())["rows"])
        assert again["verdicts"] == res[t]["verdicts"]
    assert all(start == end == 6 for _, start, end in fake_learner["segments"][before:])   # restored, not trained
    # A resumed runner finds every training stopped at its plateau: nothing more trains.
    before = len(fake_learner["segments"])
    _, res2 = _fake_run(tmp_path)
    assert all(start == end == 6 for _, start, end in fake_learner["segments"][before:])
    assert res2[2]["rows"]["donut"]["cells"]["C"].outcomes.tolist() == t2["C"].outcomes.tolist()
    # Unpaired (--separate-columns): Table I's single-column runs, Table III's "C N" alone, -C from the 17 inputs.
    _, sep = _fake_run(tmp_path / "separate", "--separate-columns", "--no-ct-tuned", "--plateau-window", "0")
    t1 = sep[1]["rows"]["donut"]["cells"]
    assert t1["C"].detail["training"]["num_runs"] == p * s and "-C-" in Path(t1["C"].detail["training"]["run_dir"]).name
    assert t1["C"].outcomes.tolist() == [_ok(ids, np.arange(p) * s + j, False).tolist() for j in range(s)]
    cn = sep[3]["rows"]["donut"]["cells"]["C N"].detail["training"]
    assert cn["num_runs"] == s and cn["stopped"] == "budget" and cn["iterations_done"] == 20
    assert sep[2]["rows"]["donut"]["cells"]["CT (tuned)"].skipped


# ------------------------------------------------------------------------------------------- end to end


# Three compiled programs (each costs about 60 CPU-s to build on this CPU): Table II trains -C and C paired (two
# seeds) and tests them, Table III tests the same policies under noise (its "-C -N" and "C -N"). Then the same
# process regenerates both tables from the checkpoints (--from-checkpoints), compiling nothing more. Table I, the
# noise-trained and unpaired columns, the CT columns and the plateau stop run on the faked learner above; the
# programs they would add are compiled elsewhere (the CT rollout: test_baselines.py, test_ct_runs; K-run training
# and evaluation: test_trpo.py; an env on fixed pre-grasps, as Table I trains on: this file's test envs).
TABLES = (2, 3)
COLUMNS = ("-C", "C", "-C -N", "C -N")
SEEDS = 2
ITERATIONS = 3   # with --plateau-window 1: at least two segments a training (a resume from its checkpoint)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiments")
    tables = [str(t) for t in TABLES]
    args = ["--table", *tables, "--quick", "--out", str(out), "--columns", *(c.replace("-C", "noC") for c in COLUMNS),
            "--train-time-limit", "100000", "--seeds", str(SEEDS), "--iterations", str(ITERATIONS), "--skip-ct"]
    regen = ["--table", *tables, "--from-checkpoints", str(out), "--out", str(out / "regenerated")]
    code = ("import sys; from train.experiments.cli import main; "
            f"main({args!r}); print('=== regenerating ===', flush=True); main({regen!r})")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, f"{code} failed:\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    trained, regenerated = r.stdout.split("=== regenerating ===")
    return out, trained, regenerated


@pytest.mark.slow
@pytest.mark.parametrize("table", TABLES)
def test_quick_table_end_to_end(quick_run, table):
    out, stdout, _ = quick_run
    for ext in ("md", "csv", "json", "png"):
        assert (out / f"table{table}.{ext}").stat().st_size > 0
    assert (out / f"table{table}_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"Verdict, Table {table}" in stdout
    data = json.loads((out / f"table{table}.json").read_text())
    assert list(data["rows"]) == ["donut"]
    cells = data["rows"]["donut"]["cells"]
    assert list(cells) == list(ex.columns(table))
    n_ids = ex.QUICK.max_test
    assert len(data["rows"]["donut"]["pregrasp_ids"]) == n_ids
    for col, c in cells.items():
        assert c["paper_pct"] == ex.paper_value(table, "donut", col)
        if col in ("CT", "CT (tuned)") or (col not in ex.BASELINE_COLUMNS and col not in COLUMNS):
            assert c["skipped"] and c["n"] == 0 and "not run" in c["note"]
            continue
        if c["n"] == 0:  # P>0.5 before the physics scores are computed
            assert col == "P>0.5" and c["pct"] is None and "physics score" in c["note"]
            continue
        seeds = 1 if col in ex.BASELINE_COLUMNS else SEEDS
        assert c["n"] == n_ids * seeds and 0 <= c["k"] <= c["n"] and c["seeds"] == seeds
        assert 0.0 <= c["ci95_low"] <= c["pct"] <= c["ci95_high"] <= 100.0
        if col not in ex.BASELINE_COLUMNS:
            assert c["interval"] == "t" and len(c["outcomes"]) == SEEDS
            tr = c["training"]
            assert tr["iterations"] == ITERATIONS and tr["wall_s"] > 0
            assert tr["stopped"] in ("plateau", "budget") and tr["iterations_done"] == (
                ITERATIONS if tr["stopped"] == "budget" else 2)
    verdicts = data["verdicts"]
    outcomes = {"holds (resolved)", "reversed (resolved)", "not resolved"}
    for claim in verdicts.values():
        for p in claim["pairs"]:
            assert p["verdict"] in outcomes | {"n/a"}
            if p["verdict"] != "n/a":
                assert 0 <= p["mcnemar"]["p"] <= 1 and p["ci95"][0] <= p["diff"] <= p["ci95"][1]
    contacts_pairs = verdicts["contacts >= no contacts"]["pairs"]
    assert [p["verdict"] != "n/a" for p in contacts_pairs] == ([True, False] if table == 3 else [True])
    assert all(p["verdict"] == "n/a" for p in verdicts["learned > CT"]["pairs"])      # --skip-ct
    tr = cells["C"]["training"] if table != 3 else cells["C -N"]["training"]
    assert cells["-C" if table != 3 else "-C -N"]["training"]["run_dir"] == tr["run_dir"]
    assert "-pair-" in Path(tr["run_dir"]).name
    runs = 2 * SEEDS
    assert tr["num_runs"] == runs
    args = json.loads((Path(tr["run_dir"]) / "args.json").read_text())
    assert args["paired"] == ["-C"] * (runs // 2) + ["C"] * (runs // 2) and args["contacts"]
    assert list(tr["train_success"]) == ["-C", "C"]                  # Table III's: Table II's training
    assert all(len(v) == tr["iterations_done"] and all(0 <= x <= 1 for x in v) for v in tr["train_success"].values())
    md = (out / f"table{table}.md").read_text()
    assert "trained as runs of one program" in md and "| donut |" in md and ("t p = " if SEEDS > 1 else "McNemar p") in md
    assert "**preset `tiny`: T = 8 steps" in md
    if table == 3:  # the -N policies are Table II's, trained once, tested under noise
        t2 = json.loads((out / "table2.json").read_text())["rows"]["donut"]["cells"]
        assert cells["C -N"]["training"]["run_dir"] == t2["C"]["training"]["run_dir"]
        assert cells["C -N"]["test_noise"] and not t2["C"]["test_noise"]
    rows = list(csv.DictReader((out / f"table{table}.csv").open()))
    assert [r["column"] for r in rows] == list(ex.columns(table))
    assert data["settings"]["device"].startswith("cpu") and data["settings"]["preset"] == "tiny"
    assert data["settings"]["train_time_limit"] == 100000
    # Every training folder can be loaded by train.render.
    for c in cells.values():
        if "training" in c:
            run_dir = Path(c["training"]["run_dir"])
            assert json.loads((run_dir / "args.json").read_text())["objects"] == ["donut"]
            assert any((run_dir / "checkpoints").glob("ckpt_*.msgpack"))


def _without_timings(x):
    if isinstance(x, dict):
        return {k: _without_timings(v) for k, v in x.items() if k != "seconds_eval"}
    if isinstance(x, list):
        return [_without_timings(v) for v in x]
    return x


@pytest.mark.slow
@pytest.mark.parametrize("table", TABLES)
def test_table_regenerated_from_checkpoints_equals_the_one_written_by_training(quick_run, table):
    out, _, stdout = quick_run
    regen = out / "regenerated"
    assert "iteration 1/" not in stdout and "restored iteration" in stdout    # nothing trained
    assert (regen / f"table{table}.csv").read_text() == (out / f"table{table}.csv").read_text()
    md = (regen / f"table{table}.md").read_text()
    line = ex.report.REGENERATED.format(out)
    assert line in md and md.replace(line + "\n\n", "") == (out / f"table{table}.md").read_text()
    a, b = (json.loads((d / f"table{table}.json").read_text()) for d in (out, regen))
    assert _without_timings(a["rows"]) == _without_timings(b["rows"]) and a["verdicts"] == b["verdicts"]
    assert b["settings"]["from_checkpoints"] == str(out)


@pytest.mark.parametrize("tables, cols, want", [
    # (tables, --columns, {(table, column): paired})
    ([2], None, {(2, "-C"): True, (2, "C"): True}),
    ([2], ["C"], {(2, "C"): False}),
    # III's -N columns are II's policies: a partner asked for in either table pairs them in both.
    ([2, 3], ["C", "noC -N", "C -N"], {(2, "C"): True, (3, "-C -N"): True, (3, "C -N"): True}),
    ([2, 3], ["noC", "C N"], {(2, "-C"): False, (3, "C N"): False}),
    ([1, 2], ["noC", "C"], {(1, "-C"): True, (1, "C"): True, (2, "C"): True}),
])
def test_columns_pair_when_both_policies_of_a_training_noise_are_asked_for(tmp_path, tables, cols, want):
    p = ex_cli.parser()
    argv = ["--table", *map(str, tables), "--quick", "--out", str(tmp_path)] + (["--columns", *cols] if cols else [])
    runner = ex.Runner(ex_cli.resolve(p.parse_args(argv), p))
    assert {k: runner.paired(*k) for k in want} == want
    separate = ex.Runner(ex_cli.resolve(p.parse_args(argv + ["--separate-columns"]), p))
    assert not any(separate.paired(*k) for k in want)


def test_from_checkpoints_refuses_what_it_cannot_regenerate(tmp_path, capsys):
    """--from-checkpoints: exit 2 with one line when DIR has no such table, when it is a merge, or with flags that
    would change the settings it reads."""
    def fails(*argv: str) -> str:
        with pytest.raises(SystemExit) as e:
            ex_cli.main(list(argv))
        assert e.value.code == 2
        return capsys.readouterr().err

    assert "table2.json not found" in fails("--table", "2", "--from-checkpoints", str(tmp_path))
    assert "drop --seeds" in fails("--table", "2", "--from-checkpoints", str(tmp_path), "--seeds", "3")
    assert "another --out" in fails("--table", "2", "--from-checkpoints", str(tmp_path), "--out", str(tmp_path))
    ex.write_table(tmp_path, 2, _synthetic(2), {**_SETTINGS, "merged_from": ["a", "b"]})
    assert "regenerate each of them" in fails("--table", "2", "--from-checkpoints", str(tmp_path))
