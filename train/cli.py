"""``python -m train.trpo``: train grasp policies with TRPO, log, checkpoint, evaluate.

    python -m train.trpo --objects drill                    # CPU: a short demo; GPU: the paper-scale run
    python -m train.trpo --objects drill --no-contacts --noise --num-envs 4096 --iterations 300 --out runs/x
    python -m train.trpo --resume runs/x --iterations 400   # continue exactly where runs/x stopped
    python -m train.trpo --mesh mug.obj --mass 0.3          # a user's mesh: decompose, pre-grasps, train, evaluate

Writes into ``--out``: ``args.json``, ``metrics.csv`` (one row per iteration, means over runs), TensorBoard
events (``tb/``), ``checkpoints/``, ``learning_curve.png``, ``eval.json`` / ``eval.md`` (success on every
evaluated pre-grasp with a 95 % Wilson interval) and ``summary.json``; with ``--mesh`` also ``object/`` (the
decomposed object) and ``pregrasps/`` (its generated pre-grasps). This module maps flags onto the env's and
TRPO's frozen configs; it defines no settings of its own beyond the CPU/GPU defaults below.

Nothing is lost on a failure: a results file is replaced atomically, never truncated in place; ``metrics.csv``
of a resumed run is rewritten only once the checkpoint has been restored and an iteration has run; a resumed
run whose newest checkpoint is damaged continues from the newest one that verifies (the damaged ones are
renamed ``*.corrupt``, never deleted); and every writer is closed on every exit path.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

# Defaults by backend: a CPU run is a demo that finishes in minutes on 2 cores; a GPU run is paper-sized.
# On 2 CPU cores an MJX step of the drill scene costs ~1-3 ms a scene (benchmarks/RESULTS.md), so the CPU demo is
# small. It trains on a few fixed pre-grasps (`fixed_ids`: the best-scored ones, `num_envs / fixed_pregrasps`
# envs each) and evaluates the deterministic policy on those same ones, before and after training (said so in its
# output): that shows learning within minutes (drill: 0/8 -> 4/8 held, README), which sampling the train split and
# testing on unseen pre-grasps cannot at this size (10 iterations of 32 sampled episodes went from 0/32 to 2-3/32
# test pre-grasps). Its max_kl is 50x baselines' (the "demo" TRPO preset's 0.02 moved too little in 16 iterations).
CPU_DEFAULTS = {"preset": "short", "num_envs": 32, "iterations": 32, "eval_max": 32, "trpo_preset": "demo",
                "max_kl": 0.05, "fixed_pregrasps": 8}
GPU_DEFAULTS = {"preset": "paper", "num_envs": 4096, "iterations": 100, "eval_max": 0, "trpo_preset": "baselines",
                "max_kl": None, "fixed_pregrasps": 0}
# What a resumed run whose args.json predates a flag did (the flag's old behaviour).
ADDED_FLAGS = {"fixed_pregrasps": 0, "mesh": None, "mass": None, "mesh_pregrasps": None, "max_pairs": -1,
               "impl": "jax"}
# Flags that steer one invocation only: given anew on --resume, they replace the saved values.
STEERING = ("iterations", "eval", "eval_max", "checkpoint_every", "iterations_per_call", "no_progress",
            "time_limit")
NOT_SAVED = ("resume", "out", "no_progress", "devices", "start_fresh", "jax_cache", "resume_from",
             "resume_skipped", "saved_keys")
DEFAULT_MASS = 0.5
DEFAULT_MESH_PREGRASPS = 100
_REPO = Path(__file__).resolve().parents[1]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()   # what open() gives a new file (0644 under the usual umask)


def _both(key: str) -> str:
    show = lambda v: "all" if key == "eval_max" and v == 0 else v  # noqa: E731
    return f"CPU {show(CPU_DEFAULTS[key])}, GPU {show(GPU_DEFAULTS[key])}"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.trpo", description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=None, help="object names, or 'all' (default: drill)")
    p.add_argument("--mesh", default=None, metavar="FILE",
                   help="train on your own mesh (OBJ/STL/PLY, metres) instead of --objects: convex decomposition "
                        "(CoACD, the 'decomp' extra), mesh checks, pre-grasp generation and 70/30 split, then "
                        "training and evaluation as for --objects")
    p.add_argument("--mass", type=float, default=None, metavar="KG",
                   help=f"with --mesh: the object's mass, uniform density (default {DEFAULT_MASS})")
    p.add_argument("--mesh-pregrasps", type=int, default=None, metavar="N",
                   help=f"with --mesh: pre-grasps to generate (default {DEFAULT_MESH_PREGRASPS})")
    p.add_argument("--contacts", action=argparse.BooleanOptionalAction, default=True,
                   help="observe the 27-D link forces (default: on)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=False,
                   help="noisy object pose in the observation (default: off)")
    p.add_argument("--num-envs", type=int, default=None, help=f"parallel episodes per run ({_both('num_envs')})")
    p.add_argument("--iterations", type=int, default=None, help=f"total TRPO iterations ({_both('iterations')})")
    p.add_argument("--preset", default=None, help=f"env preset: paper, short, tiny ({_both('preset')})")
    p.add_argument("--trpo-preset", default=None,
                   help=f"TRPO preset, train.trpo.PRESETS ({_both('trpo_preset')})")
    p.add_argument("--max-kl", type=float, default=None,
                   help=f"override the TRPO preset's max_kl (CPU {CPU_DEFAULTS['max_kl']}, GPU the preset's)")
    p.add_argument("--fixed-pregrasps", type=int, default=None, metavar="N",
                   help="train on N fixed pre-grasps of each object only (those with the highest stored physics "
                        "score, i.e. ones a firm closing can hold; without scores the first N train ones), "
                        "num-envs / N envs each, and evaluate on those same N, before and after: shows learning, "
                        "not generalisation. 0 = sample the train split, evaluate on the test split "
                        f"({_both('fixed_pregrasps')})")
    p.add_argument("--num-runs", type=int, default=1, help="independent runs (seeds seed..seed+K-1) trained at once")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-pairs", type=int, default=-1,
                   help="broad-phase cull, pairs a collision group (mjx_grasp/broadphase.py): -1 each object's "
                        "validated value (donut 32, tape 48, others every pair), 0 every pair")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"),
                   help="physics: MJX's JAX implementation (default) or its warp one (MuJoCo Warp; needs the "
                        "'warp' extra; docs/physics.md)")
    p.add_argument("--out", default=None, help="output directory (default runs/<objects>-<variant>-<time>)")
    p.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the run in DIR (its settings) from its newest checkpoint that verifies")
    p.add_argument("--start-fresh", action="store_true",
                   help="with --resume: train DIR's run from iteration 0 if it has no checkpoint yet (else an error)")
    p.add_argument("--checkpoint-every", type=int, default=10, help="iterations between checkpoints (default 10)")
    p.add_argument("--iterations-per-call", type=int, default=1, help="iterations fused into one jitted call")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="stop training after S wall-clock s (compile included), checkpoint, then evaluate")
    p.add_argument("--eval", action=argparse.BooleanOptionalAction, default=True,
                   help="evaluate at the end (default: on)")
    p.add_argument("--eval-max", type=int, default=None,
                   help=f"evaluate on the first N test pre-grasps per object only; 0 = all ({_both('eval_max')})")
    p.add_argument("--no-progress", action="store_true", help="log lines instead of a progress bar")
    p.add_argument("--devices", type=int, default=None,
                   help="devices to split the env batch over (default: all local ones if the batch splits, else 1)")
    p.add_argument("--jax-cache", default=str(_REPO / ".jax_cache"),
                   help="persistent XLA compilation cache: a second run skips most compiles ('' to disable)")
    return p


class UserError(Exception):
    """A problem with the user's inputs or files: reported as one line, exit status 2, no traceback."""


def _fail(message: str) -> None:
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr, flush=True)
    sys.exit(2)


def check_common(a: argparse.Namespace, p: argparse.ArgumentParser) -> None:
    """Flags shared with train.experiments: expand/validate --objects, check --preset and --trpo-preset."""
    from mjx_grasp import env as env_lib
    from train import evaluation, trpo

    if getattr(a, "mesh", None) is None:
        try:
            a.objects = list(evaluation.check_objects(a.objects))
        except ValueError as e:
            p.error(str(e))
    if a.preset not in env_lib.PRESETS:
        p.error(f"unknown --preset {a.preset!r}: expected one of {', '.join(env_lib.PRESETS)}")
    if a.trpo_preset not in trpo.PRESETS:
        p.error(f"unknown --trpo-preset {a.trpo_preset!r}: expected one of {', '.join(trpo.PRESETS)}")


def _check_out(out: Path, flag: str) -> None:
    """Make sure `out` is (or can be made) a writable directory: one clear line and exit 2 if not."""
    for parent in (out, *out.parents):
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                _fail(f"{flag} {out}: " + ("exists and is not a directory" if parent == out else
                                           f"{parent} is a file, not a directory"))
            break
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        _fail(f"{flag} {out}: cannot write there ({e.strerror or e})")


def _given(argv: list[str] | None) -> set[str]:
    """The flags (dest names) given on the command line, whatever their values."""
    unset = object()   # not a string: argparse would run a string default through the flag's type
    q = parser()
    q.set_defaults(**{action.dest: unset for action in q._actions if action.dest != "help"})
    return {k for k, v in vars(q.parse_args(argv)).items() if v is not unset}


def _resolve_resume(a: argparse.Namespace, p: argparse.ArgumentParser, given: set[str]) -> argparse.Namespace:
    d = Path(a.resume)
    if not d.is_dir():
        _fail(f"--resume {d}: no such directory")
    saved_path = d / "args.json"
    if not saved_path.exists():
        _fail(f"--resume {d}: no args.json there (not a training output directory)")
    try:
        saved = json.loads(saved_path.read_text())
        if not isinstance(saved, dict):
            raise ValueError("not a JSON object")
    except (ValueError, OSError) as e:
        _fail(f"--resume {d}: {saved_path} is unreadable ({e})")
    # The saved flags define the run; the steering ones only steer this invocation and may be given anew.
    steering = {k: getattr(a, k) for k in STEERING if k in given}
    a = argparse.Namespace(**{**vars(a), **{k: v for k, v in ADDED_FLAGS.items() if k not in saved}, **saved,
                              "resume": a.resume, "start_fresh": a.start_fresh, "jax_cache": a.jax_cache})
    a.out = a.resume
    for k, v in steering.items():
        setattr(a, k, v)
    a.saved_keys = sorted(saved)   # these keep their saved values (None included: e.g. max_kl "the preset's")
    return a


def _resolve(a: argparse.Namespace, p: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    if a.start_fresh and not a.resume:
        p.error("--start-fresh goes with --resume DIR (a run directory without a checkpoint yet)")
    if a.resume:
        a = _resolve_resume(a, p, _given(argv))
    elif a.mesh is not None:
        if a.objects is not None:
            p.error("--mesh trains on the mesh's object: leave out --objects")
        a.objects = [Path(a.mesh).stem]
    elif a.mass is not None or a.mesh_pregrasps is not None:
        p.error("--mass and --mesh-pregrasps go with --mesh FILE")
    if a.objects is None:
        a.objects = ["drill"]
    defaults = GPU_DEFAULTS if jax.default_backend() == "gpu" else CPU_DEFAULTS
    for k, v in defaults.items():
        if getattr(a, k) is None and k not in getattr(a, "saved_keys", ()):
            setattr(a, k, v)
    check_common(a, p)
    if a.eval_max < 0:
        p.error("--eval-max must be >= 0")
    if a.max_pairs < -1:
        p.error("--max-pairs must be -1 (each object's validated value), 0 (every pair) or K >= 1")
    if a.impl == "warp":
        from mjx_grasp import backend
        if not backend.warp_available():
            p.error("--impl warp needs warp-lang: pip install -e '.[warp]'")
    for name in ("num_envs", "iterations", "num_runs", "checkpoint_every", "iterations_per_call"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.num_runs > 1 and len(a.objects) > 1:
        # The env lays its batch out by object, TRPO by run: run k would see only some objects.
        p.error("--num-runs > 1 needs a single object (train several objects one run at a time)")
    if a.num_envs % len(a.objects):
        p.error(f"--num-envs {a.num_envs} must be a multiple of the number of objects ({len(a.objects)})")
    if a.max_kl is not None and not a.max_kl > 0:
        p.error("--max-kl must be > 0")
    if a.time_limit is not None and not a.time_limit > 0:
        p.error("--time-limit must be > 0 seconds")
    if a.mesh is not None:
        a.mass = DEFAULT_MASS if a.mass is None else a.mass
        a.mesh_pregrasps = DEFAULT_MESH_PREGRASPS if a.mesh_pregrasps is None else a.mesh_pregrasps
        if not a.mass > 0:
            p.error(f"--mass must be > 0 kg, got {a.mass}")
        if a.mesh_pregrasps < 4:
            p.error(f"--mesh-pregrasps must be >= 4 (a 70/30 split needs both parts), got {a.mesh_pregrasps}")
        if not a.resume and not Path(a.mesh).is_file():
            _fail(f"--mesh {a.mesh}: no such file")
    from train import sharding  # the batch B = K * M envs, split over the devices (train/sharding.py)

    layout = (a.num_envs * a.num_runs, a.num_runs, len(a.objects))
    if a.devices is None:
        a.devices = sharding.auto_num_devices(*layout)
    try:
        sharding.check_layout(layout[0], a.devices, *layout[1:])
    except ValueError as e:
        p.error(f"--devices {a.devices}: {e}")
    if a.fixed_pregrasps < 0:
        p.error("--fixed-pregrasps must be >= 0")
    if a.fixed_pregrasps and (a.num_envs // len(a.objects)) % a.fixed_pregrasps:
        p.error(f"--fixed-pregrasps {a.fixed_pregrasps}: each object's {a.num_envs // len(a.objects)} envs must be "
                f"a multiple of it (or pass --fixed-pregrasps 0 to sample the train split)")
    if a.mesh is None:   # the stored pre-grasps must load (a damaged file: one line, before any compile)
        from mjx_grasp import pregrasps as pregrasps_lib

        for name in a.objects:
            try:
                pset = pregrasps_lib.load(name)
            except (ValueError, OSError) as e:
                _fail(str(e))
            if len(fixed_ids(pset, a.fixed_pregrasps)) < a.fixed_pregrasps:
                p.error(f"--fixed-pregrasps {a.fixed_pregrasps}: {name} has {len(pset.split('train'))} train "
                        f"pre-grasps")
    if a.out is None:
        variant = ("C" if a.contacts else "noC") + ("-N" if a.noise else "")
        a.out = str(Path("runs") / f"{'+'.join(a.objects)}-{variant}-{time.strftime('%Y%m%d-%H%M%S')}")
    _check_out(Path(a.out), "--resume" if a.resume else "--out")
    a.resume_from, a.resume_skipped = None, []
    from train import checkpoint as ckpt

    ckpt_dir = Path(a.out) / "checkpoints"
    found = ckpt.list_checkpoints(ckpt_dir)
    if not a.resume:
        if found:
            _fail(f"--out {a.out} holds checkpoints of an earlier run ({found[-1][1].name}): continue it with "
                  f"--resume {a.out}, or choose another --out")
        return a
    chosen, skipped = ckpt.newest_valid(ckpt_dir)
    if not found and not a.start_fresh:
        _fail(f"--resume {a.out}: no checkpoint in {ckpt_dir} (nothing to continue); pass --start-fresh to train "
              f"this run from iteration 0")
    if found and chosen is None:
        _fail(f"--resume {a.out}: no checkpoint in {ckpt_dir} verifies ("
              + "; ".join(f"{path.name}: {why}" for path, why in skipped)
              + "); nothing was changed. Move them away (and pass --start-fresh) to train from iteration 0")
    for path, why in skipped:   # out of the trainer's sight, kept for inspection
        moved = ckpt.set_aside(path)
        a.resume_skipped.append({"checkpoint": path.name, "reason": why, "moved_to": moved.name})
        print(f"warning: skipped checkpoint {path} ({why}); renamed to {moved.name}", file=sys.stderr, flush=True)
    if chosen is not None:
        step, _, _, _ = ckpt.read(chosen)
        a.resume_from = {"checkpoint": chosen.name, "iteration": int(step)}
        if skipped:
            print(f"resuming from {chosen} (iteration {step}), the newest checkpoint that verifies", flush=True)
    return a


def _write_atomic(path: Path, text: str) -> None:
    """Replace `path` by a complete file with `text` (never a truncated one), with a new file's usual mode."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fchmod(f.fileno(), _FILE_MODE)   # mkstemp makes 0600 files
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _scalar_rows(history: dict[str, np.ndarray]) -> list[dict]:
    n = len(next(iter(history.values())))
    return [{"iteration": i, **{k: float(np.mean(v[i])) for k, v in sorted(history.items())}} for i in range(n)]


def _csv_text(rows: list[dict]) -> str:
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


class MetricsLog:
    """metrics.csv, one row an iteration, rewritten atomically after each: a kill leaves the last complete file.

    A resumed run starts from the restored checkpoint's history (its metric values, with the wall times of the
    earlier metrics.csv where it has them), and only writes once the restore has succeeded and an iteration ran.
    """

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[dict] = []
        self.wall_offset = 0.0

    def restore(self, history: dict[str, np.ndarray]) -> None:
        rows = _scalar_rows(history) if history else []
        old: dict[int, dict] = {}
        if self.path.exists():
            try:
                with open(self.path, newline="") as f:
                    old = {int(r["iteration"]): r for r in csv.DictReader(f)}
            except (ValueError, KeyError, csv.Error, OSError):
                old = {}   # unreadable: the metric values come from the checkpoint anyway
        for r in rows:
            prev = old.get(r["iteration"], {})
            timing = {k: _float(prev.get(k)) for k in ("wall_s", "step_s")}
            self.rows.append({"iteration": r.pop("iteration"), **timing, **r})
        if self.rows and math.isfinite(self.rows[-1]["wall_s"]):
            self.wall_offset = self.rows[-1]["wall_s"]

    def append(self, row: dict) -> None:
        self.rows.append(row)
        self.write()

    def write(self) -> None:
        if self.rows:
            _write_atomic(self.path, _csv_text(self.rows))


def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def plot_learning_curve(history: dict[str, np.ndarray], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    it = np.arange(len(history["episode_return"]))
    for ax, key, label in zip(axes, ("success", "episode_return", "kl"), ("train success", "episode return", "KL")):
        if key not in history:
            ax.set_visible(False)
            continue
        v = np.asarray(history[key])
        ax.plot(it, v.mean(axis=1), color="C0")
        if v.shape[1] > 1:
            ax.fill_between(it, v.min(axis=1), v.max(axis=1), color="C0", alpha=0.2, linewidth=0)
        ax.set_xlabel("iteration")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_ENVS: dict[tuple, object] = {}


def _cached_env(key: tuple | None, build):
    """The env `build()` makes, kept per process by what defines it (`key`; None: not kept): a second run in one
    process (a resume, the tests, a loop over runs) then reuses the first one's compiled programs, which jax
    keys on the env object."""
    if key is None:
        return build()
    if key not in _ENVS:
        while len(_ENVS) >= 4:
            _ENVS.pop(next(iter(_ENVS)))
        _ENVS[key] = build()
    return _ENVS[key]


def fixed_ids(pset, n: int) -> np.ndarray:
    """The `n` pre-grasps of a --fixed-pregrasps run: those with the highest stored physics score (the share of
    noisy full-torque closings that held, mjx_grasp.baselines; the shipped files score their test split), i.e.
    ones a firm closing can hold; for a set with fewer than `n` scores (a user's mesh), the first `n` train ones."""
    scored = np.flatnonzero(np.isfinite(pset.score))
    if len(scored) >= n:
        return scored[np.argsort(-pset.score[scored], kind="stable")[:n]]
    return pset.split("train")[:n]


def fixed_description(pset, n: int) -> str:
    return (f"{n} fixed pre-grasps with the highest stored physics score" if np.isfinite(pset.score).sum() >= n
            else f"the first {n} train pre-grasps")


def prepare_mesh(a: argparse.Namespace, out: Path):
    """(ObjectModel, PregraspSet) of a --mesh run: decompose and check the mesh, generate and split pre-grasps,
    save both under `out` (object/, pregrasps/); a resumed run loads what it saved."""
    from mjx_grasp import objects as objects_lib
    from mjx_grasp import pregrasps as pregrasps_lib
    from mjx_grasp import scene as scene_lib

    name = a.objects[0]
    obj_dir, pg_dir = out / "object", out / "pregrasps"
    if a.resume and (obj_dir / "object.json").exists() and pregrasps_lib.path_of(name, pg_dir).exists():
        try:
            model, pset = objects_lib.load_mesh_model(obj_dir), pregrasps_lib.load(name, pg_dir)
        except (ValueError, OSError) as e:
            raise UserError(str(e)) from e
        print(f"{name}: the object and its {len(pset)} pre-grasps from {obj_dir} and {pg_dir}", flush=True)
        return model, pset
    if a.resume and a.resume_from is not None:
        raise UserError(f"--resume {out}: its object/ or pregrasps/ is missing; the checkpoints need them")
    if not Path(a.mesh).is_file():
        raise UserError(f"--mesh {a.mesh}: no such file")
    t0 = time.perf_counter()
    try:
        model = objects_lib.from_mesh(a.mesh, a.mass, name=name)
    except (ValueError, ImportError, FileNotFoundError) as e:
        raise UserError(str(e)) from e
    print(f"{name}: {a.mesh} decomposed into {len(model.pieces)} convex pieces (CoACD), {model.mass:g} kg, "
          f"{2 * model.radius * 100:.1f} cm across, in {time.perf_counter() - t0:.1f} s", flush=True)
    try:   # the scene must build and settle in C MuJoCo before anything is generated on it
        import mujoco

        m = scene_lib.build(model)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        if not (np.all(np.isfinite(d.qacc)) and np.all(np.isfinite(d.xpos))):
            raise ValueError("the hand-object scene is not finite")
    except Exception as e:   # MuJoCo's compiler rejects a piece: say which file, in one line
        raise UserError(f"--mesh {a.mesh}: the object does not build into a MuJoCo scene ({e})") from e
    t0 = time.perf_counter()
    try:
        pset = pregrasps_lib.generate(model, n=a.mesh_pregrasps, seed=a.seed)
    except RuntimeError as e:   # too few valid pre-grasps: the object does not fit the hand
        raise UserError(f"--mesh {a.mesh}: {e}") from e
    c = pset.meta["counts"]
    print(f"{name}: {len(pset)} pre-grasps generated from {c['generated']} candidates (rejected: geometry "
          f"{c['rejected_geometry']}, intersection {c['rejected_intersection']}, approach {c['rejected_path']}, "
          f"reach {c['rejected_reach']}), split {int(pset.train.sum())} train / {int((~pset.train).sum())} test, "
          f"in {time.perf_counter() - t0:.1f} s", flush=True)
    objects_lib.save_mesh_model(model, obj_dir)
    pregrasps_lib.save(pset, pg_dir)
    return model, pset


def run(a: argparse.Namespace) -> dict:
    """Train per the resolved flags; returns a summary dict (also written as summary.json)."""
    import dataclasses

    from mjx_grasp import make_env
    from mjx_grasp import pregrasps as pregrasps_lib
    from train import checkpoint as ckpt
    from train import evaluation, sharding, trpo

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    saved_args = {k: v for k, v in vars(a).items() if k not in NOT_SAVED}
    if not (out / "args.json").exists():
        _write_atomic(out / "args.json", json.dumps(saved_args, indent=1))
    config = trpo.PRESETS[a.trpo_preset]
    if a.max_kl is not None:
        config = dataclasses.replace(config, max_kl=a.max_kl)
    max_pairs = a.max_pairs
    if a.mesh is not None:
        model, pset = prepare_mesh(a, out)
        objects, sets = (model,), [pset]
    else:
        objects, sets = tuple(a.objects), [pregrasps_lib.load(n) for n in a.objects]
    fixed = a.fixed_pregrasps
    train_ids = chosen = None
    if fixed:
        chosen = [fixed_ids(s, fixed) for s in sets]
        for s, c in zip(sets, chosen):
            if len(c) < fixed:
                raise UserError(f"--fixed-pregrasps {fixed}: {s.object} has {len(s.split('train'))} train pre-grasps")
        per_object = a.num_envs * a.num_runs // len(objects)
        train_ids = [np.tile(c, per_object // fixed) for c in chosen]
    key = None if a.mesh is not None else (
        tuple(a.objects), tuple(s.content_hash() for s in sets), a.contacts, a.noise, a.preset,
        a.num_envs * a.num_runs, max_pairs, None if chosen is None else tuple(tuple(map(int, c)) for c in chosen),
        a.impl)
    env = _cached_env(key and ("train", *key), lambda: make_env(
        objects, contacts=a.contacts, pose_noise=a.noise, preset=a.preset, pregrasps=sets, pregrasp_ids=train_ids,
        num_envs=a.num_envs * a.num_runs, scene_max_pairs=max_pairs, impl=a.impl))
    device = jax.devices()[0]
    where = (f"{fixed_description(sets[0], fixed)}, {a.num_envs // len(objects) // fixed} envs each"
             f"{' (ids ' + ', '.join(map(str, chosen[0])) + ')' if len(objects) == 1 else ''}" if fixed
             else "sampled from the train split")
    print(f"{'+'.join(a.objects)} | contacts={a.contacts} noise={a.noise} | preset {a.preset}: "
          f"T={env.episode_length}, {a.num_runs} run(s) x {a.num_envs} envs ({where}) | {a.iterations} iterations | "
          f"{device.platform}:{getattr(device, 'device_kind', '')} | out {out}", flush=True)

    metrics_log = MetricsLog(out / "metrics.csv")
    restored: dict[str, np.ndarray] = {}
    start = 0
    if a.resume_from is not None:
        _, _, _, restored = ckpt.read(out / "checkpoints" / a.resume_from["checkpoint"])
        start = a.resume_from["iteration"]
    writer = None
    bar = None
    t_start = time.perf_counter()
    t_last = [t_start]

    def log_fn(i: int, m: dict[str, np.ndarray]) -> None:
        nonlocal writer, bar
        if writer is None:   # the first iteration after a successful restore: only now touch the logs
            from tensorboardX import SummaryWriter

            if a.resume:
                metrics_log.restore(restored)
            writer = SummaryWriter(str(out / "tb"), purge_step=start if a.resume else None)
        now = time.perf_counter()
        dt, t_last[0] = now - t_last[0], now
        row = {"iteration": i, "wall_s": metrics_log.wall_offset + now - t_start, "step_s": dt,
               **{k: float(np.mean(v)) for k, v in sorted(m.items())}}
        for k, v in row.items():
            if k != "iteration":
                writer.add_scalar(k, v, i)
        metrics_log.append(row)
        post = {"success": f"{row.get('success', float('nan')):.3f}", "return": f"{row['episode_return']:.2f}",
                "kl": f"{row['kl']:.1e}", "s/it": f"{dt:.2f}"}
        if row.get("env/broadphase_overflow/mean", 0.0) > 0:   # the broad-phase cull was not exact somewhere
            post["broadphase_overflow"] = f"{row['env/broadphase_overflow/mean']:.1e}"
        if not a.no_progress:
            if bar is None:
                from tqdm import tqdm

                bar = tqdm(total=a.iterations, initial=i, unit="it", dynamic_ncols=True)
            bar.set_postfix(post)
            bar.update(1)
        else:
            print(f"iter {i:4d} " + " ".join(f"{k} {v}" for k, v in post.items()), flush=True)

    try:
        state, history = trpo.train(env, config, num_runs=a.num_runs, seed=a.seed, iterations=a.iterations,
                                    log_fn=log_fn, checkpoint_dir=out / "checkpoints",
                                    checkpoint_every=a.checkpoint_every, resume=bool(a.resume),
                                    iterations_per_call=a.iterations_per_call, mesh=sharding.make_mesh(a.devices),
                                    time_limit_s=a.time_limit)
        train_s = time.perf_counter() - t_start
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    eval_split = "fixed" if fixed else "test"
    names = list(a.objects)
    untrained = results = None
    if a.eval:
        eval_env, eval_ids = _cached_env(key and ("eval", *key, a.eval_max), lambda: evaluation.split_env(
            objects, eval_split, a.contacts, a.noise, a.preset, pregrasp_sets=sets, ids=chosen,
            max_per_object=a.eval_max or None, scene_max_pairs=max_pairs, impl=a.impl))

        def evaluate(s: "trpo.TrainState") -> list[dict]:
            out_ = []
            for k in range(a.num_runs):  # one env, one compile, for every run (and for before/after)
                out_ += [dict(r.as_dict(), run=k) for r in evaluation.evaluate_on_env(
                    eval_env, eval_ids, s, k, names, eval_split, seed=a.seed)]
            return out_

        # The untrained policy on the same pre-grasps, for "before -> after": the same seed gives train()'s initial
        # policy (deterministic, so a resumed run gets it too), placed on the device as train() returns its state
        # so that both evaluations share one compile.
        untrained = evaluate(jax.device_put(trpo.init_state(env, config, num_runs=a.num_runs, seed=a.seed),
                                            state.iteration.devices().pop()))
        results = evaluate(state)
    if history:
        if not metrics_log.rows:   # resumed with nothing left to train: the restored history is the log
            metrics_log.restore(history)
        metrics_log.write()
        variant = f"{'+'.join(a.objects)}, {'contacts' if a.contacts else 'no contacts'}, {'noise' if a.noise else 'no noise'}"
        try:
            plot_learning_curve(history, out / "learning_curve.png", variant)
        except ImportError as e:  # matplotlib is optional on a bare accelerator image
            logging.warning("no learning-curve plot: %s", e)
    summary = {"objects": a.objects, "contacts": a.contacts, "noise": a.noise, "preset": a.preset,
               "num_envs": a.num_envs, "num_runs": a.num_runs, "iterations": a.iterations,
               "iterations_done": int(state.iteration), "train_wall_s": train_s,
               "device": f"{device.platform}:{getattr(device, 'device_kind', '')}",
               "fixed_pregrasps": fixed}
    if a.mesh is not None:
        summary["mesh"] = {"file": a.mesh, "mass": a.mass, "pregrasps": len(sets[0]),
                           "train": int(sets[0].train.sum()), "test": int((~sets[0].train).sum())}
    if a.resume:
        summary["resumed_from"] = a.resume_from
        summary["skipped_checkpoints"] = a.resume_skipped
    if history:
        summary["final_train_success"] = float(np.mean(history["success"][-1])) if "success" in history else None
        summary["first_train_success"] = float(np.mean(history["success"][0])) if "success" in history else None
        if "success" in history and len(history["success"]) >= 8:   # one iteration's 32 episodes are noisy
            k = len(history["success"]) // 4
            first, last = (float(np.mean(history["success"][sl])) for sl in (slice(0, k), slice(-k, None)))
            summary["train_success_trend"] = (f"{100 * first:.0f} % in the first {k} iterations, "
                                              f"{100 * last:.0f} % in the last {k}")
    if a.eval:
        _write_atomic(out / "eval.json", json.dumps(results, indent=1))
        md = evaluation.markdown([evaluation.SplitResult(r["object"], r["split"], r["n"], r["successes"], ())
                                  for r in results])
        _write_atomic(out / "eval.md", md + "\n")
        if fixed:
            what = f"the {fixed_description(sets[0], fixed)} it trained on"
        else:
            what = "test pre-grasps" + (f" (first {a.eval_max} per object only)" if a.eval_max else "")
        print(f"\nEvaluated on {what} (deterministic policy, one episode per pre-grasp):\n" + md, flush=True)
        key = "fixed" if fixed else "test"
        summary["eval_on"] = what
        summary[key] = results
        summary[f"{key}_untrained"] = untrained
        for r0, r1 in zip(untrained, results):
            print(f"{r1['object']} run {r1['run']}: success {r0['successes']}/{r0['n']} before training "
                  f"-> {r1['successes']}/{r1['n']} after", flush=True)
    _write_atomic(out / "summary.json", json.dumps(summary, indent=1))
    print(f"trained in {train_s:.0f} s; outputs in {out}", flush=True)
    if a.eval:
        print(_verdict(a, summary, untrained, results), flush=True)
    return summary


def _contacts(results: list[dict]) -> float:
    """Mean finger links touching the object after the last control step, over the evaluated pre-grasps."""
    pairs = [(r["contacts"], r["n"]) for r in results if r.get("contacts") is not None]
    return sum(c * n for c, n in pairs) / max(1, sum(n for _, n in pairs)) if pairs else float("nan")


def _verdict(a: argparse.Namespace, summary: dict, untrained: list[dict], results: list[dict]) -> str:
    """The last line: what was learned, and what the full run is."""
    k0, k1 = sum(r["successes"] for r in untrained), sum(r["successes"] for r in results)
    c0, c1 = _contacts(untrained), _contacts(results)
    n = sum(r["n"] for r in results)
    done = summary["iterations_done"]
    done = f"{done} iteration{'' if done == 1 else 's'}"
    learned = []
    if c1 > c0 + 0.25:
        learned.append(f"to close the hand on the object ({c0:.1f} -> {c1:.1f} of its 9 finger links touching it "
                       f"at the end of an episode)")
    if k1 > k0:
        learned.append(f"to hold {k1} of {n} pre-grasps through the drop test ({k0} untrained)")
    trend = summary.get("train_success_trend")
    if learned and trend:
        learned[-1] += f"; its training episodes held {trend}"
    change = ("learned " + " and ".join(learned) if learned else
              f"did not visibly improve ({k0} -> {k1} of {n} held; {c0:.1f} -> {c1:.1f} finger links touching)")
    if a.fixed_pregrasps:
        what = f"--mesh {a.mesh}" if a.mesh is not None else f"--objects {' '.join(a.objects)}"
        full = (f"python -m train.trpo {what} on a GPU: {GPU_DEFAULTS['preset']} preset, "
                f"{GPU_DEFAULTS['num_envs']:,} envs sampling the train split, {GPU_DEFAULTS['iterations']} "
                f"iterations, tested on every unseen test pre-grasp")
        return (f"In {done} the policy {change}, on the same pre-grasps it trained on: this shows the "
                f"pipeline learning, not grasping unseen pre-grasps. The full run: {full}.")
    return f"In {done} the policy {change} on test pre-grasps (95 % intervals in eval.md)."


def main(argv: list[str] | None = None) -> dict:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for noisy in ("jax", "absl", "root"):  # backend probing chatter
        logging.getLogger(noisy).setLevel(logging.WARNING)
    p = parser()
    a = p.parse_args(argv)
    if a.jax_cache:
        jax.config.update("jax_compilation_cache_dir", a.jax_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    a = _resolve(a, p, argv)
    from train.checkpoint import CheckpointError

    try:
        return run(a)
    except (CheckpointError, UserError) as e:  # checkpoint mismatch, a bad mesh: one clear line
        _fail(str(e))


if __name__ == "__main__":
    main()
