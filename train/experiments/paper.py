"""The paper's Tables I-III (Merzic et al. 2019, Sec. V; docs/paper.md, "The paper in numbers"): its success %
per object and column, the learned columns' settings, and the layout of a paired -C / C training."""

from __future__ import annotations

import numpy as np

from mjx_grasp.paper import PAPER  # noqa: E402,F401  (the one copy of the paper's figures)

# Learned columns: name -> (contacts, trained with pose noise). Test-time noise: Table III only.
LEARNED: dict[int, dict[str, tuple[bool, bool]]] = {
    1: {"-C": (False, False), "C": (True, False)},
    2: {"-C": (False, False), "C": (True, False)},
    3: {"-C -N": (False, False), "C -N": (True, False), "-C N": (False, True), "C N": (True, True)},
}
TEST_NOISE = {1: False, 2: False, 3: True}
TITLES = {
    1: "Table I: single object, single pre-grasp (one policy per pre-grasp, tested on its own pre-grasp)",
    2: "Table II: single object, multiple pre-grasps (one policy per object, tested on the test split)",
    3: "Table III: multiple pre-grasps, pose noise at test time (policies trained without -N / with N noise)",
}
# CT is the paper's (one action for every object, train.experiments.ct.PAPER_CT_ACTION); "CT (tuned)" is ours: the
# best of a grid per object, chosen on its train split. The paper has no number for it.
BASELINE_COLUMNS = ("P>0.5", "CT", "CT (tuned)")
# The paper's "highest changes in performance ... for the drill" (its Table III discussion): (object, x, y), the
# gain being x - y.
GAIN_CLAIM = ("drill", "C N", "-C N")


def columns(table: int) -> tuple[str, ...]:
    return BASELINE_COLUMNS + tuple(LEARNED[table])


def paper_value(table: int, name: str, column: str) -> float | None:
    """The paper's success % of a cell (None: a column of ours only)."""
    return PAPER[table][name].get(column)


def partner(table: int, column: str) -> str:
    """The learned column of ``table`` with the other contacts setting and the same training noise."""
    contacts, noise = LEARNED[table][column]
    return next(c for c, v in LEARNED[table].items() if v == (not contacts, noise))


def pair_layout(n: int) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """A -C / C pair of n runs each: (obs_seen [2n, 44], column -> run indices, column of every run).

    Runs 0..n-1 are -C and see the 17 state dimensions only; runs n..2n-1 are C and see all 44.
    """
    from mjx_grasp import env as env_lib

    seen = np.ones((2 * n, env_lib.STATE_SIZE + env_lib.CONTACT_SIZE), np.float32)
    seen[:n, env_lib.STATE_SIZE:] = 0.0
    return seen, {"-C": np.arange(n), "C": np.arange(n, 2 * n)}, ["-C"] * n + ["C"] * n
