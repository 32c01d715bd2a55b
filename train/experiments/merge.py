"""One table from several runs' ``table<N>.json`` (e.g. one process per object and column sharing a GPU)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from train.experiments.cells import Cell, cell_from_dict, p_cell, verdicts
from train.experiments.paper import LEARNED, TITLES, columns
from train.experiments.report import write_table


# Settings that must agree for cells of several runs to share one table (objects and columns may differ).
_MERGE_KEYS = ("preset", "iterations", "num_envs", "pregrasps", "envs_per_pregrasp", "table1_split", "seeds",
               "seed", "trpo_preset", "max_kl", "ct_max_train", "max_test", "train_time_limit", "episode_steps",
               "drop_duration_s", "plateau_window", "plateau_delta", "impl")
# A key that tables written before it existed lack, read as its value then (every table before warp ran on jax).
_MERGE_DEFAULTS = {"impl": "jax"}


def _cells(table: int, row: dict) -> dict[str, Cell]:
    """A row's cells, with a column the run's table did not have yet (e.g. "CT (tuned)") as 'not run'."""
    cells = {c: cell_from_dict(d, row["pregrasp_ids"]) for c, d in row["cells"].items()}
    return {c: cells.get(c) or Cell(c, note="not in this run's table", skipped=True) for c in columns(table)}


def merge(table: int, sources: Sequence[str | os.PathLike], out: str | os.PathLike, rescore: bool = True) -> dict:
    """One table from several runs' ``table<N>.json`` (e.g. one process per object and column on a GPU).

    A learned cell is taken from the run that trained it (a run's "not run" cells are ignored, and so is a CT
    cell of ``--skip-ct``); the CT cells of an object that several runs computed must agree (CT is deterministic), and the runs must share the settings in
    ``_MERGE_KEYS``: otherwise ValueError. P>0.5 is recomputed from the physics scores stored in the pre-grasp
    files now (``pregrasps.load``; with ``rescore=False`` taken from the runs, which must agree): a score pass
    that ran beside the trainings fills it. Verdicts are recomputed; rows follow the paper's order.
    """
    from mjx_grasp import pregrasps
    from mjx_grasp.objects import OBJECTS

    loaded = []
    for src in sources:
        path = Path(src) / f"table{table}.json"
        if not path.exists():
            raise ValueError(f"{path}: not found (a run that did not finish writes no table)")
        loaded.append((path, json.loads(path.read_text())))
    ref_path, ref = loaded[0]
    rows: dict[str, dict] = {}
    for path, res in loaded:
        for key in _MERGE_KEYS:
            mine, theirs = (r["settings"].get(key, _MERGE_DEFAULTS.get(key)) for r in (res, ref))
            if mine != theirs:
                raise ValueError(f"{path}: {key} = {mine!r}, but {ref_path} has {theirs!r}: not one table")
        for name, row in res["rows"].items():
            cells = _cells(table, row)
            if name not in rows:
                rows[name] = {"pregrasp_ids": row["pregrasp_ids"], "cells": cells}
                if "pregrasps_pose_sha256" in row:
                    rows[name]["pregrasps_pose_sha256"] = row["pregrasps_pose_sha256"]
                continue
            have = rows[name]["cells"]
            if row["pregrasp_ids"] != rows[name]["pregrasp_ids"]:
                raise ValueError(f"{path}: {name} was tested on other pre-grasps than in an earlier run")
            # The same ids of a regenerated set are other poses: tables written since 2026-12-18 carry the poses'
            # hash (older ones cannot be checked and are merged as before).
            mine, theirs = row.get("pregrasps_pose_sha256"), rows[name].get("pregrasps_pose_sha256")
            if mine and theirs and mine != theirs:
                raise ValueError(f"{path}: {name} was tested on another pre-grasp set (pose hash {mine[:12]}, an "
                                 f"earlier run {theirs[:12]}): not the same pre-grasps")
            rows[name].setdefault("pregrasps_pose_sha256", mine)
            for c, cell in cells.items():
                if cell.skipped:              # "not run" here (--columns, --skip-ct): another run has it
                    continue
                if have[c].skipped:
                    have[c] = cell
                elif c in LEARNED[table]:
                    raise ValueError(f"{path}: {name} {c} was trained by two runs")
                elif (c != "P>0.5" or not rescore) and (cell.k, cell.n) != (have[c].k, have[c].n):
                    raise ValueError(f"{path}: {name} {c} = {cell.k}/{cell.n}, another run has "
                                     f"{have[c].k}/{have[c].n}: the baselines differ")
    rows = {name: rows[name] for name in OBJECTS if name in rows}
    if rescore:
        for name, row in rows.items():
            pset = pregrasps.load(name)
            tested = row.get("pregrasps_pose_sha256")
            if tested and tested != pset.pose_hash():   # the ids now name other poses: their scores are not these
                raise ValueError(f"{name}: the stored pre-grasps (pose hash {pset.pose_hash()[:12]}) are not the "
                                 f"ones the runs tested ({tested[:12]}): P>0.5 cannot be rescored from them "
                                 f"(rescore=False keeps the runs' own)")
            row["cells"]["P>0.5"] = p_cell(pset, np.asarray(row["pregrasp_ids"]), row["cells"]["P>0.5"].paper)
    settings = dict(ref["settings"])
    settings["objects"] = list(rows)
    settings["columns"] = [c for c in LEARNED[table]
                           if any(not r["cells"][c].skipped for r in rows.values())]   # trained in some run
    settings["merged_from"] = [str(p.parent) for p, _ in loaded]
    settings["device"] = " / ".join(sorted({r["settings"].get("device", "?") for _, r in loaded}))
    settings["provenance"] = [r["settings"].get("provenance") for _, r in loaded]   # one a source, as merged_from
    result = {"table": table, "title": TITLES[table], "rows": rows,
              "seconds": round(sum(float(r.get("seconds", 0.0)) for _, r in loaded), 1)}
    result["verdicts"] = verdicts(table, rows)
    write_table(Path(out), table, result, settings)
    return result
