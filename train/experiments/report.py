"""A table's outputs: Markdown (with the settings line, verdicts and trainings), CSV (one row per cell), a bar
chart with the paper's values as markers, and the JSON of everything; the console summary."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from mjx_grasp import io as fio
from train.experiments.cells import Cell
from train.experiments.paper import columns

# The one line a table regenerated from checkpoints has more than the table written by its training.
REGENERATED = "Regenerated from the checkpoints and CT caches in `{}` (nothing trained)."


def protocol(settings: dict) -> str:
    """A table's header line: its preset, episode length and iterations (and when it is not the paper's)."""
    s = settings
    steps, dt = s["episode_steps"], s.get("ctrl_dt_s", 0.01)
    window = s.get("plateau_window") or 0
    iters = (f"up to {s['iterations']} TRPO iterations (stopping at a plateau of {window})" if window
             else f"{s['iterations']} TRPO iterations")
    text = (f"preset `{s['preset']}`: T = {steps} steps of {1000 * dt:g} ms ({steps * dt:g} s) + 2 x "
            f"{s['drop_duration_s']} s drop test; {iters}")
    if s["preset"] != "paper":
        text += "; not the paper's episode (a CPU / --quick size)"
    return text


def markdown(result: dict, settings: dict) -> str:
    table = result["table"]
    cols = columns(table)
    head = ["object"] + [f"{c} {w}" for c in cols for w in ("ours", "paper")]
    lines = [f"# {result['title']}", "", f"**{protocol(settings)}**", "",
             _settings_line(table, settings), ""]
    if settings.get("from_checkpoints"):
        lines += [REGENERATED.format(settings["from_checkpoints"]), ""]
    lines += ["Ours: success % [95 % interval] (n trials; with several seeds the mean over seeds, and an interval "
              "over seeds and pre-grasps: the bootstrap of train.experiments.stats, widened to hold the pooled "
              "Wilson interval; one seed: Wilson). Paper: docs/paper.md. Our objects and pre-grasps are generated, "
              "not the paper's: compare the shape of the result, not absolute numbers.", "",
              "| " + " | ".join(head) + " |", "| --- |" + " ---: |" * (len(head) - 1)]
    notes: dict[str, list[str]] = {}
    for name, row in result["rows"].items():
        cells = []
        for c in cols:
            cell = row["cells"][c]
            cells += [cell.text(), "" if cell.paper is None else f"{cell.paper:g}"]
            if cell.note:
                notes.setdefault(cell.note, []).append(f"{name} {c}")
        lines.append("| " + " | ".join([name] + cells) + " |")
    if notes:
        lines += [""] + [f"- {', '.join(where)}: {note}" for note, where in notes.items()]
    if any(not row["cells"]["P>0.5"].available for row in result["rows"].values()):
        lines += ["", "P>0.5 is n/a where the stored physics scores are NaN (not computed yet): "
                      "`python -m mjx_grasp.baselines --compute-scores --objects ...` writes them."]
    lines += ["", "## Verdict", ""]
    for claim, v in result["verdicts"].items():
        lines.append(f"- **{claim}**: {v['summary']}")
        for p in v["pairs"]:
            lines.append(f"  - {p['text']}")
    lines += ["", VERDICT_RULE, "",
              "## Trainings", "", "| training | runs | envs | iterations done / asked (this call) | stopped | wall s "
              "(all calls) | first iteration s (compile) | s / iteration after | train success, last iteration | "
              "device |", "| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: | --- | --- |"]
    seen = set()
    for row in result["rows"].values():
        for c in cols:
            tr = row["cells"][c].detail.get("training")
            if tr and tr["run_dir"] not in seen:
                seen.add(tr["run_dir"])
                lines.append(f"| {tr['label']} (`{Path(tr['run_dir']).name}`) | {tr['num_runs']} | {tr['num_envs']} | "
                             f"{tr.get('iterations_done', '?')} / {tr['iterations']} ({tr['iterations_this_call']}) | "
                             f"{_or_dash(tr.get('stopped'))} | "
                             f"{tr['wall_s']} ({tr.get('wall_s_all_calls')}) | "
                             f"{tr['first_iteration_s']} | {_or_dash(tr['mean_iteration_s_after_first'])} | "
                             f"{_last_success(tr)} | {tr['device']} |")
    if seen:
        lines += ["", "Learning curves: table{}_curves.png (train success of the stochastic policy per iteration, "
                      "each column of each training).".format(table)]
    return "\n".join(lines) + "\n"


VERDICT_RULE = ("Each comparison is on the same test pre-grasps: the difference in points with its 95 % interval "
                "and a paired test. One seed: the paired bootstrap interval (pre-grasps resampled jointly for both "
                "columns) and the exact McNemar test. Several seeds: a t-test whose variance counts the seed-to-seed "
                "spread of the training as well as the pre-grasp sample (seeds and pre-grasps as random effects, "
                "Satterthwaite degrees of freedom), with its t interval; McNemar's pooled counts are shown, not "
                "tested, as pooling treats a pre-grasp's seeds as independent. It is resolved when the interval "
                "excludes 0 and p < 0.05; the drill's largest gain compares objects, whose pre-grasps differ, by "
                "the interval alone.")


def _settings_line(table: int, s: dict) -> str:
    window = s.get("plateau_window") or 0
    common = (f"TRPO preset `{s['trpo_preset']}`" + (f", max_kl {s['max_kl']}" if s.get("max_kl") else "")
              + "; a training stops at "
              + (f"a plateau of its train success (a rise under {s.get('plateau_delta', 0.01):g} over the last "
                 f"{window} iterations, checked every {window}) or " if window else "")
              + f"{s['iterations']} iterations"
              + (f" or {s['train_time_limit']:.0f} s, whichever comes first" if s.get("train_time_limit") else "")
              + f"; {s['seeds']} seed(s) from {s['seed']}, device {s['device']}"
              + (", quick (CPU-sized) run" if s.get("quick") else ""))
    if table == 1:
        size = (f"{s['pregrasps']} pre-grasps per object from the {s['table1_split']} split x "
                f"{s['envs_per_pregrasp']} envs per policy")
    else:
        which = "every test pre-grasp" if s.get("max_test") is None else f"the first {s['max_test']} test pre-grasps"
        size = f"{s['num_envs']} envs per policy, tested once on {which}" + (
            " with pose noise" if table == 3 else "")
    ct = ("CT: the paper's, one constant action for every object; CT (tuned): the grid's best on "
          + ("all" if s.get("ct_max_train") is None else f"the first {s['ct_max_train']}") + " train pre-grasps")
    # False, not absent: tables written before the pairing existed trained every column alone.
    pair = ("; a -C column and its C partner, where both ran, trained as runs of one program (the -C runs' "
            "contact inputs zeroed)" if s.get("separate_columns") is False else "")
    return f"{common}; {size}; {ct}{pair}."


def csv_text(result: dict, settings: dict | None = None) -> str:
    """One row a cell; the protocol (preset, episode steps, iteration budget) on every row when ``settings``."""
    buf = io.StringIO()
    fields = ["table", "object", "column", "pct", "ci95_low", "ci95_high", "interval", "k", "n", "seeds",
              "paper_pct", "note"]
    proto = {}
    if settings is not None:
        proto = {"preset": settings["preset"], "episode_steps": settings["episode_steps"],
                 "iterations": settings["iterations"]}
    w = csv.DictWriter(buf, fieldnames=fields + list(proto), extrasaction="ignore")
    w.writeheader()
    for name, row in result["rows"].items():
        for c in columns(result["table"]):
            d = row["cells"][c].as_dict()
            w.writerow({"table": result["table"], "object": name, **{k: ("" if v is None else v) for k, v in d.items()},
                        **proto})
    return buf.getvalue()


def plot_curves(result: dict, path: Path) -> bool:
    """Every training's learning curve (train success per iteration, one line a column); False if none."""
    trainings = {}
    for name, row in result["rows"].items():
        for cell in row["cells"].values():
            tr = cell.detail.get("training")
            if tr and tr.get("train_success"):
                trainings.setdefault(tr["run_dir"], tr)
    if not trainings:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for j, tr in enumerate(trainings.values()):
        for i, (col, curve) in enumerate(tr["train_success"].items()):
            label = tr["label"] if col == "all" else f"{tr['label']}: {col}"
            ax.plot(np.arange(1, len(curve) + 1), 100 * np.asarray(curve, float), color=f"C{j % 10}",
                    linestyle=("-", "--", ":", "-.")[i % 4], label=label, linewidth=1)
    ax.set_xlabel("TRPO iteration")
    ax.set_ylabel("train success % (stochastic policy)")
    ax.set_title(result["title"].split(":")[0] + ": learning curves", fontsize=9)
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot(result: dict, path: Path, settings: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table, rows = result["table"], result["rows"]
    cols = columns(table)
    names = list(rows)
    width = 0.8 / len(cols)
    fig, ax = plt.subplots(figsize=(2.6 + 1.4 * len(names) * len(cols) / 4, 3.8))
    x = np.arange(len(names))
    for j, c in enumerate(cols):
        xs = x - 0.4 + width * (j + 0.5)
        vals = np.array([rows[n]["cells"][c].pct for n in names])
        lo = np.array([rows[n]["cells"][c].ci[0] for n in names])
        hi = np.array([rows[n]["cells"][c].ci[1] for n in names])
        ok = np.isfinite(vals)
        ax.bar(xs[ok], vals[ok], width, color=f"C{j}", label=c,
               yerr=np.vstack([vals[ok] - lo[ok], hi[ok] - vals[ok]]), capsize=2, error_kw={"linewidth": 0.8})
        for xi in xs[~ok]:
            ax.text(xi, 1, "n/a", ha="center", va="bottom", fontsize=6, rotation=90)
        paper = np.array([rows[n]["cells"][c].paper or np.nan for n in names], float)
        ax.scatter(xs, paper, marker="_", s=120, color="k", zorder=3, label="paper" if j == 0 else None)
    ax.set_xticks(x, names)
    ax.set_ylim(0, 100)
    ax.set_ylabel("success % (95 % interval)")
    title = result["title"].split(":")[0] + " (bars: ours; black marks: paper)"
    ax.set_title(title if settings is None else f"{title}\n{protocol(settings).replace('`', '')}", fontsize=7)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _jsonable(x):
    if isinstance(x, Cell):
        return x.as_dict()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    return str(x)


def write_table(out: Path, table: int, result: dict, settings: dict) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {ext: out / f"table{table}.{ext}" for ext in ("md", "csv", "json", "png")}
    fio.write_text(paths["md"], markdown(result, settings))
    fio.write_text(paths["csv"], csv_text(result, settings))
    fio.write_text(paths["json"], json.dumps({"settings": settings, **result}, indent=1, default=_jsonable) + "\n")
    try:
        plot(result, paths["png"], settings)
        if plot_curves(result, out / f"table{table}_curves.png"):
            paths["curves"] = out / f"table{table}_curves.png"
    except ImportError as e:
        print(f"  no charts ({e})", flush=True)
    return paths


def print_summary(result: dict) -> None:
    table = result["table"]
    cols = columns(table)
    print(f"\n{result['title']}")
    print("  " + " | ".join(["object"] + list(cols)))
    for name, row in result["rows"].items():
        print("  " + " | ".join([name] + [row["cells"][c].text() + ("" if row["cells"][c].paper is None else
                                                                     f" (paper {row['cells'][c].paper:g})")
                                           for c in cols]))
    if any(not row["cells"]["P>0.5"].available for row in result["rows"].values()):
        print("  P>0.5: n/a - the stored physics scores are NaN (not computed yet; python -m mjx_grasp.baselines "
              "--compute-scores writes them)")
    print(f"Verdict, Table {table} (paired on the same pre-grasps: difference [95 % interval] and p of the exact "
          f"McNemar test, one seed, or the random-effects t-test, several; resolved when the interval excludes 0 "
          f"and p < 0.05):")
    for claim, v in result["verdicts"].items():
        print(f"  {claim}: {v['summary']}")
        for p in v["pairs"]:
            print(f"    {p['text']}")


def _last_success(tr: dict) -> str:
    """A training's last train success rate (stochastic policy), per column of a pair: '-C 0.104, C 0.098'."""
    curves = tr.get("train_success")
    if not curves:
        return _or_dash(tr.get("final_train_success"))
    if list(curves) == ["all"]:
        return f"{curves['all'][-1]:.3f}"
    return ", ".join(f"{c} {v[-1]:.3f}" for c, v in curves.items())


def _or_dash(x) -> str:
    """A table cell: '-' where a figure does not exist (one iteration has no mean time after the first)."""
    return "-" if x is None else str(x)
