"""A table cell (success k of n, over seeds) with its 95 % Wilson interval, and the verdicts on the paper's claims
(a claim is resolved only when two cells' intervals are disjoint)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from train.experiments.paper import LEARNED


def wilson(k: int, n: int) -> tuple[float, float]:
    from mjx_grasp import baselines

    return baselines.wilson_interval(k, n)


@dataclasses.dataclass
class Cell:
    """One table entry: ours (k of n over all seeds, mean over seeds), its interval, and the paper's number."""

    column: str
    k: int = 0
    n: int = 0
    per_seed: list[tuple[int, int]] = dataclasses.field(default_factory=list)
    paper: float | None = None
    note: str = ""
    detail: dict[str, Any] = dataclasses.field(default_factory=dict)
    skipped: bool = False           # left out: a learned column by --columns, CT by --skip-ct

    @property
    def available(self) -> bool:
        return self.n > 0

    @property
    def seeds(self) -> int:
        return len(self.per_seed)

    @property
    def pct(self) -> float:
        """Mean over seeds of each seed's success % (baselines: one 'seed')."""
        if not self.available:
            return float("nan")
        return 100.0 * float(np.mean([k / n for k, n in self.per_seed if n]))

    @property
    def ci(self) -> tuple[float, float]:
        """95 % Wilson interval (%) pooled over all seed x pre-grasp trials."""
        if not self.available:
            return float("nan"), float("nan")
        lo, hi = wilson(self.k, self.n)
        return 100.0 * lo, 100.0 * hi

    def text(self) -> str:
        if self.skipped:
            return "not run"
        if not self.available:
            return "n/a"
        lo, hi = self.ci
        seeds = f", {self.seeds} seeds" if self.seeds > 1 else ""
        return f"{self.pct:.1f} [{lo:.1f}, {hi:.1f}] (n={self.n}{seeds})"

    def as_dict(self) -> dict:
        lo, hi = self.ci
        return {"column": self.column, "pct": _num(self.pct), "ci95_low": _num(lo), "ci95_high": _num(hi),
                "k": self.k, "n": self.n, "seeds": self.seeds, "per_seed": [list(x) for x in self.per_seed],
                "paper_pct": self.paper, "note": self.note, "skipped": self.skipped, **self.detail}


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 4)


def learned_cell(column: str, per_seed_success: Sequence[np.ndarray], ids: np.ndarray, paper: float | None,
                 **detail) -> Cell:
    """A learned column from per-seed boolean success arrays over the same pre-grasps ``ids``."""
    per_seed = [(int(np.sum(s)), int(len(s))) for s in per_seed_success]
    held = [[int(i) for i in np.asarray(ids)[np.asarray(s, bool)]] for s in per_seed_success]
    return Cell(column, k=sum(k for k, _ in per_seed), n=sum(n for _, n in per_seed), per_seed=per_seed,
                paper=paper, detail={"held_ids_per_seed": held, **detail})


def p_cell(pset, ids: np.ndarray, paper: float | None) -> Cell:
    """The P>0.5 column: share of pre-grasps ``ids`` whose stored physics score is > 0.5."""
    from mjx_grasp import baselines

    k, n, missing = baselines.p_above(pset, ids)
    note = ""
    if missing:
        note = (f"{missing} of {len(ids)} pre-grasps have no physics score (run python -m mjx_grasp.baselines "
                f"--compute-scores)")
    return Cell("P>0.5", k=k, n=n, per_seed=[(k, n)] if n else [], paper=paper, note=note,
                detail={"missing_scores": missing, "score": baselines.score_kind(pset)})


def compare(a: Cell, b: Cell) -> str:
    """Is a > b? 'holds (resolved)', 'reversed (resolved)', 'not resolved' (intervals overlap) or 'n/a'."""
    if not (a.available and b.available):
        return "n/a"
    (alo, ahi), (blo, bhi) = a.ci, b.ci
    if alo > bhi:
        return "holds (resolved)"
    if ahi < blo:
        return "reversed (resolved)"
    return "not resolved"


def verdicts(table: int, rows: dict) -> dict:
    """Each of the paper's claims, checked pairwise per object with our intervals (module doc)."""
    claims: dict[str, list[tuple[str, str, str]]] = {"learned > CT": [], "contacts >= no contacts": []}
    if table == 3:
        claims["noise-trained >= noise-free-trained (tested under noise)"] = []
    for name in rows:
        for col in LEARNED[table]:
            claims["learned > CT"].append((name, col, "CT"))
        if table in (1, 2):
            claims["contacts >= no contacts"].append((name, "C", "-C"))
        else:
            claims["contacts >= no contacts"] += [(name, "C -N", "-C -N"), (name, "C N", "-C N")]
            claims["noise-trained >= noise-free-trained (tested under noise)"] += [
                (name, "-C N", "-C -N"), (name, "C N", "C -N")]
    out = {}
    for claim, pairs in claims.items():
        lines, counts = [], {"holds (resolved)": 0, "reversed (resolved)": 0, "not resolved": 0, "n/a": 0}
        for name, x, y in pairs:
            cx, cy = rows[name]["cells"][x], rows[name]["cells"][y]
            v = compare(cx, cy)
            counts[v] += 1
            order = ("vs" if v == "n/a" else ">" if cx.pct > cy.pct else "=" if cx.pct == cy.pct else "<")
            lines.append({"object": name, "a": x, "b": y, "verdict": v,
                          "text": f"{name}: {x} {cx.text()} {order} {y} {cy.text()}: {v}"})
        n = len(pairs)
        summary = (f"holds in {counts['holds (resolved)']}/{n}, reversed in {counts['reversed (resolved)']}/{n}, "
                   f"not resolved in {counts['not resolved']}/{n}"
                   + (f", n/a in {counts['n/a']}/{n}" if counts["n/a"] else ""))
        out[claim] = {"summary": summary, "counts": counts, "pairs": lines}
    return out
