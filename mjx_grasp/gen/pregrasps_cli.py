"""``python -m mjx_grasp.pregrasps``: generate the pre-grasp files assets/pregrasps/<object>.npz (unscored).

Prints one Markdown row per object: candidates examined, rejected by each check, kept, the region mix, the
split, the time.
Scores are a separate, GPU-sized pass: ``python -m mjx_grasp.baselines --compute-scores``.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Sequence

from mjx_grasp import objects as objects_lib
from mjx_grasp.gen.pregrasp_generator import generate
from mjx_grasp.pregrasps import DEFAULT_ASSET_DIR, save


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_grasp.pregrasps",
                                 description="Generate the pre-grasp files assets/pregrasps/<object>.npz.")
    ap.add_argument("--objects", nargs="+", default=["all"], help="object names or 'all'")
    ap.add_argument("-n", type=int, default=500, help="pre-grasps per object (default 500)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(DEFAULT_ASSET_DIR), help="output folder (default: assets/pregrasps)")
    args = ap.parse_args(argv)
    names = list(objects_lib.OBJECTS) if args.objects == ["all"] else args.objects
    for name in names:
        if name not in objects_lib.OBJECTS:
            ap.error(f"unknown object {name!r}: expected 'all' or names from {objects_lib.OBJECTS}")
    print("| object | generated | rejected: geometry | intersection | approach path | reach: opposition | "
          "knuckle only | region | pre-shape adjusted | kept | region mix | train/test | seconds | file |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in names:
        t0 = time.perf_counter()
        pset = generate(objects_lib.load(name), n=args.n, seed=args.seed)
        path = save(pset, args.out)
        c = pset.meta["counts"]
        mix = ", ".join(f"{k} {v}" for k, v in pset.meta["region_mix"].items())
        print(f"| {name} | {c['generated']} | {c['rejected_geometry']} | {c['rejected_intersection']} | "
              f"{c['rejected_path']} | {c['rejected_reach_opposition']} | {c['rejected_knuckle_only']} | "
              f"{c['rejected_reach_region']} | {c['preshape_adjusted']} | {c['accepted']} | {mix} | "
              f"{int(pset.train.sum())}/{int((~pset.train).sum())} | {time.perf_counter() - t0:.1f} | "
              f"{path} ({path.stat().st_size} B) |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
