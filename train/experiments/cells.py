"""A table cell (per-pre-grasp outcomes of every seed, success %, its 95 % interval over seeds and pre-grasps) and
the verdicts on the paper's claims, each decided by a paired test on the same pre-grasps (train.experiments.stats;
docs/training.md, "Experiments")."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from train.experiments import stats
from train.experiments.paper import GAIN_CLAIM, LEARNED


def wilson(k: int, n: int) -> tuple[float, float]:
    from mjx_grasp import baselines

    return baselines.wilson_interval(k, n)


@dataclasses.dataclass
class Cell:
    """One table entry: ours (k of n over all seeds, mean over seeds), its interval, and the paper's number.

    outcomes: [S, P] success of seed s from pre-grasp p (the row's ``pregrasp_ids``), where known; shared_seeds:
    seed s is one policy over every pre-grasp (Tables II/III) rather than each pre-grasp's own (Table I).
    """

    column: str
    k: int = 0
    n: int = 0
    per_seed: list[tuple[int, int]] = dataclasses.field(default_factory=list)
    paper: float | None = None
    note: str = ""
    detail: dict[str, Any] = dataclasses.field(default_factory=dict)
    skipped: bool = False           # left out: a learned column by --columns, CT by --skip-ct
    outcomes: np.ndarray | None = None
    shared_seeds: bool = True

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
    def interval(self) -> str:
        """Which 95 % interval `ci` is: 'wilson' (one seed: a binomial proportion over pre-grasps) or 't'
        (several: the random-effects t interval over seeds and pre-grasps, `stats.t_mean`, widened to hold the
        pooled Wilson interval and cut to [0, 100])."""
        return "t" if self.seeds > 1 and self.outcomes is not None else "wilson"

    @property
    def ci(self) -> tuple[float, float]:
        """95 % interval (%), see `interval`."""
        if not self.available:
            return float("nan"), float("nan")
        lo, hi = (100.0 * x for x in wilson(self.k, self.n))
        if self.interval == "t":
            t = stats.t_mean(self.outcomes, self.shared_seeds)
            lo, hi = max(0.0, min(lo, t.lo)), min(100.0, max(hi, t.hi))
        return lo, hi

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
        out = {"column": self.column, "pct": _num(self.pct), "ci95_low": _num(lo), "ci95_high": _num(hi),
               "interval": self.interval, "k": self.k, "n": self.n, "seeds": self.seeds,
               "per_seed": [list(x) for x in self.per_seed], "paper_pct": self.paper, "note": self.note,
               "skipped": self.skipped, **self.detail}
        if self.outcomes is not None:   # one string a seed, one character a pre-grasp of the row's pregrasp_ids
            out["outcomes"] = ["".join("1" if x else "0" for x in row) for row in self.outcomes]
            out["shared_seeds"] = self.shared_seeds
        return out


_BASE_KEYS = {"column", "pct", "ci95_low", "ci95_high", "interval", "k", "n", "seeds", "per_seed", "paper_pct",
              "note", "skipped", "outcomes", "shared_seeds"}


def cell_from_dict(d: dict, pregrasp_ids: Sequence[int] | None = None) -> Cell:
    """A cell of a ``table<N>.json``. Outcomes come from its "outcomes" or, in tables written before them, from
    its held ids ("held_ids_per_seed", CT's "held_ids") and the row's ``pregrasp_ids``."""
    outcomes = None
    if d.get("outcomes"):
        outcomes = np.array([[c == "1" for c in row] for row in d["outcomes"]], bool)
    elif pregrasp_ids is not None and ("held_ids_per_seed" in d or "held_ids" in d):
        held = d.get("held_ids_per_seed") or [d["held_ids"]]
        outcomes = np.array([np.isin(pregrasp_ids, h) for h in held], bool)
    return Cell(d["column"], k=int(d["k"]), n=int(d["n"]), per_seed=[tuple(x) for x in d["per_seed"]],
                paper=d.get("paper_pct"), note=d.get("note", ""), skipped=bool(d.get("skipped", False)),
                outcomes=outcomes, shared_seeds=bool(d.get("shared_seeds", True)),
                detail={k: v for k, v in d.items() if k not in _BASE_KEYS})


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 4)


def physics_record(unstable: Sequence[np.ndarray], inexact: Sequence[np.ndarray]) -> tuple[dict, str]:
    """(detail, note) of a cell's episodes whose physics failed, from per-seed boolean arrays over its pre-grasps:
    blow-ups (rolled back and frozen by the env, so counted as not held) and inexact episodes (a physics step
    left approximate by a culled broad phase or a full warp buffer: the outcome may differ from exact physics).
    The note is empty when there were none."""
    blown = [int(np.sum(u)) for u in unstable]
    approx = [int(np.sum(x)) for x in inexact]
    n = sum(len(u) for u in unstable)
    parts = [f"{sum(blown)} of {n} episodes blew up (counted as not held)"] if sum(blown) else []
    parts += [f"{sum(approx)} of {n} episodes had an inexact physics step (approximate outcome)"] if sum(approx) else []
    return {"unstable_per_seed": blown, "inexact_per_seed": approx}, "; ".join(parts)


def learned_cell(column: str, per_seed_success: Sequence[np.ndarray], ids: np.ndarray, paper: float | None,
                 shared_seeds: bool = True, unstable: Sequence[np.ndarray] | None = None,
                 inexact: Sequence[np.ndarray] | None = None, **detail) -> Cell:
    """A learned column from per-seed boolean success arrays over the same pre-grasps ``ids``; ``unstable`` /
    ``inexact``: per-seed boolean arrays as `physics_record` reads them (None: not recorded)."""
    outcomes = np.array([np.asarray(s, bool) for s in per_seed_success], bool)
    per_seed = [(int(np.sum(s)), int(len(s))) for s in outcomes]
    held = [[int(i) for i in np.asarray(ids)[s]] for s in outcomes]
    note = ""
    if unstable is not None and inexact is not None:
        physics, note = physics_record(unstable, inexact)
        detail = {**physics, **detail}
    return Cell(column, k=sum(k for k, _ in per_seed), n=sum(n for _, n in per_seed), per_seed=per_seed,
                paper=paper, outcomes=outcomes, shared_seeds=shared_seeds, note=note,
                detail={"held_ids_per_seed": held, **detail})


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


def _verdict(lo: float, hi: float, p: float | None = None) -> str:
    """Resolved only when the 95 % interval of the difference excludes 0 and, where there is one, the test
    agrees (p < 0.05)."""
    significant = p is None or p < stats.ALPHA
    if significant and lo > 0:
        return "holds (resolved)"
    if significant and hi < 0:
        return "reversed (resolved)"
    return "not resolved"


def compare(a: Cell, b: Cell) -> dict:
    """Is a > b on the same pre-grasps? {"verdict", "diff", "ci95", "test", "p", "df", "seeds", "mcnemar"}
    (`stats.compare_paired`): the verdict is 'holds (resolved)', 'reversed (resolved)', 'not resolved'
    (`_verdict`) or 'n/a' (a cell missing, or no per-pre-grasp outcomes to pair)."""
    if not (a.available and b.available) or a.outcomes is None or b.outcomes is None:
        return {"verdict": "n/a"}
    try:
        c = stats.compare_paired(a.outcomes, b.outcomes, a.shared_seeds and b.shared_seeds)
    except ValueError as e:
        return {"verdict": "n/a", "why": str(e)}
    return {"verdict": _verdict(c.lo, c.hi, c.p), "diff": round(c.diff, 3), "ci95": [round(c.lo, 3), round(c.hi, 3)],
            "test": c.test, "p": c.p, "df": c.df, "seeds": c.seeds, "mcnemar": dataclasses.asdict(c.mcnemar)}


def _pair_text(name: str, x: str, y: str, cx: Cell, cy: Cell, c: dict) -> str:
    if c["verdict"] == "n/a":
        return f"{name}: {x} {cx.text()} vs {y} {cy.text()}: n/a" + (f" ({c['why']})" if "why" in c else "")
    m = c["mcnemar"]
    pairs = f"{m['a_only']} vs {m['b_only']} discordant of {m['pairs']} pairs"
    test = (f"McNemar p = {c['p']:.3g} ({pairs})" if c.get("df") is None else
            f"t p = {c['p']:.3g} ({c['seeds']} seeds, {c['df']:.1f} df; {pairs} pooled)")
    return (f"{name}: {x} - {y} = {c['diff']:+.1f} points [{c['ci95'][0]:+.1f}, {c['ci95'][1]:+.1f}] "
            f"({x} {cx.pct:.1f}, {y} {cy.pct:.1f}); {test}: {c['verdict']}")


def gain_claim(rows: dict) -> dict | None:
    """Table III: is the drill's gain of `GAIN_CLAIM` (x - y on its own pre-grasps) larger than every other
    object's? One comparison an other object, decided by the 95 % interval of the gap (bootstrap with
    one seed, t with several; no McNemar test: the objects' pre-grasps differ); None without the drill."""
    target, x, y = GAIN_CLAIM
    if target not in rows:
        return None

    def usable(name: str) -> bool:
        cells = rows[name]["cells"]
        return all(cells[c].available and cells[c].outcomes is not None for c in (x, y))

    lines, counts = [], {"holds (resolved)": 0, "reversed (resolved)": 0, "not resolved": 0, "n/a": 0}
    for name in rows:
        if name == target:
            continue
        if not (usable(target) and usable(name)):
            counts["n/a"] += 1
            lines.append({"object": name, "verdict": "n/a", "text": f"{target} vs {name}: n/a"})
            continue
        ct, co = rows[target]["cells"], rows[name]["cells"]
        shared = all(c.shared_seeds for c in (ct[x], ct[y], co[x], co[y]))
        pairs = ((ct[x].outcomes, ct[y].outcomes), (co[x].outcomes, co[y].outcomes))
        if max(o.shape[0] for pair in pairs for o in pair) == 1:
            gap, lo, hi = stats.bootstrap_gap(*pairs, shared)
        else:   # several seeds: the t interval counts their spread (stats.t_gap)
            t = stats.t_gap(*pairs, shared)
            gap, lo, hi = t.diff, t.lo, t.hi
        v = _verdict(lo, hi)
        counts[v] += 1
        gt, go = ct[x].pct - ct[y].pct, co[x].pct - co[y].pct
        lines.append({"object": name, "verdict": v, "diff": round(gap, 3), "ci95": [round(lo, 3), round(hi, 3)],
                      "text": f"{target} gain {gt:+.1f} - {name} gain {go:+.1f} = {gap:+.1f} points "
                              f"[{lo:+.1f}, {hi:+.1f}]: {v}"})
    return {"summary": _summary(counts, len(lines)), "counts": counts, "pairs": lines}


def _summary(counts: dict, n: int) -> str:
    return (f"holds in {counts['holds (resolved)']}/{n}, reversed in {counts['reversed (resolved)']}/{n}, "
            f"not resolved in {counts['not resolved']}/{n}" + (f", n/a in {counts['n/a']}/{n}" if counts["n/a"] else ""))


def verdicts(table: int, rows: dict) -> dict:
    """Each of the paper's claims, per object on the same test pre-grasps (`compare`); Table III adds the drill's
    largest gain (`gain_claim`)."""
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
            c = compare(cx, cy)
            counts[c["verdict"]] += 1
            lines.append({"object": name, "a": x, "b": y, **c, "text": _pair_text(name, x, y, cx, cy, c)})
        out[claim] = {"summary": _summary(counts, len(pairs)), "counts": counts, "pairs": lines}
    if table == 3:
        gain = gain_claim(rows)
        if gain is not None:
            target, x, y = GAIN_CLAIM
            out[f"largest gain of {x} over {y} on the {target}"] = gain
    return out
