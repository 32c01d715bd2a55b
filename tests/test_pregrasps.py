"""Tests of the pre-grasps: the generator and its checks (mjx_grasp.gen), the split, the stored files (pregrasps).

No MJX compile here: the checks run in C MuJoCo and take seconds.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from mjx_grasp import objects, pregrasps as P
from mjx_grasp.gen import pregrasp_generator as G
from mjx_grasp.gen import regions as R
from mjx_grasp.gen.scene_check import Closing, SceneChecker
from mjx_grasp.math import look_rotation_np, mat_to_quat_np, quat_to_mat_np


@pytest.fixture(scope="module")
def donut():
    return objects.load("donut")


@pytest.fixture(scope="module")
def small(donut):
    return G.generate(donut, n=24, seed=3)


@pytest.fixture(scope="module")
def stored():
    return {n: P.load(n) for n in objects.OBJECTS}


def _arrays_equal(a: P.PregraspSet, b: P.PregraspSet) -> bool:
    return a.object == b.object and all(
        np.array_equal(getattr(a, f), getattr(b, f), equal_nan=(f == "score")) for f in P._FIELDS)


def test_generator_deterministic(donut, small):
    again = G.generate(donut, n=24, seed=3)
    assert _arrays_equal(small, again)
    assert small.meta["counts"] == again.meta["counts"]
    other = G.generate(donut, n=24, seed=4)
    assert not np.allclose(other.palm_pos, small.palm_pos)


def _one(name: str, palm_pos, rot, spread: float) -> P.PregraspSet:
    return P.PregraspSet(object=name, palm_pos=np.asarray(palm_pos, float)[None],
                         palm_quat=mat_to_quat_np(np.asarray(rot, float)[None]), spread=np.full(1, spread),
                         train=np.ones(1, bool), score=np.full(1, np.nan))


def test_generator_counts(small):
    """Every rejection reason is reported, overall and per region, and the counts add up."""
    c = small.meta["counts"]
    reasons = [f"rejected_{r}" for r in G.REASONS]
    assert set(reasons) <= set(c) and c["accepted"] == 24
    assert c["generated"] == c["accepted"] + sum(c[r] for r in reasons)
    assert c["rejected_reach"] == sum(c[f"rejected_{r}"] for r in ("knuckle_only", "reach_opposition", "reach_region"))
    names = [r["name"] for r in small.meta["regions"]]
    assert list(c["regions"]) == names
    for k in ["generated", "accepted", "preshape_adjusted", *reasons]:
        assert c[k] == sum(v[k] for v in c["regions"].values()), k
    assert c["rejected_intersection"] > 0          # the open-hand check does reject on the donut


def test_region_mix(donut, small):
    """The mix of regions is the regions' weights (a quota each), recorded in meta and in the region array."""
    regions = R.for_object(donut)
    quota = G.region_quota(np.array([r.weight for r in regions]), 24)
    assert quota.sum() == 24 and len(regions) == 3 and np.all(quota >= 6)
    np.testing.assert_array_equal(np.bincount(small.region, minlength=3), quota)
    assert small.meta["region_mix"] == {r.name: int(q) for r, q in zip(regions, quota)}
    assert [c["accepted"] for c in small.meta["counts"]["regions"].values()] == list(quota)
    np.testing.assert_array_equal(G.region_quota(np.array([0.5, 0.3, 0.2]), 7), [4, 2, 1])


@pytest.mark.parametrize("name", objects.OBJECTS)
def test_stored_region_mix(name, stored):
    pset = stored[name]
    regions = pset.meta["regions"]
    assert len(regions) >= 3
    quota = G.region_quota(np.array([r["weight"] for r in regions]), len(pset))
    np.testing.assert_array_equal(np.bincount(pset.region, minlength=len(regions)), quota)
    assert pset.meta["region_mix"] == {r["name"]: int(q) for r, q in zip(regions, quota)}
    # made with the code's weights (a weight changed without regenerating fails here), every region kept in the mix
    assert [(r.name, r.weight) for r in R.for_object(objects.load(name))] == [(r["name"], r["weight"]) for r in regions]
    assert min(r["weight"] for r in regions) >= 0.10
    # the spreads are within each region's pre-shape
    for j, r in enumerate(regions):
        s = np.rad2deg(pset.spread[pset.region == j])
        assert np.all((s >= r["spread_deg"][0] / 2 ** 3 - 1e-9) & (s <= r["spread_deg"][1] + 1e-9)), r["name"]


def test_reach_check_rejects_built_case():
    """Reach rule (ii): a top grasp of the bottle from 3 mm above the cap closes on the body's top edge (not the
    neck or shoulder, the region's pieces) and is rejected; from 40 mm above, the fingers close on the shoulder."""
    bottle = objects.load("bottle")
    top = next(r for r in R.for_object(bottle) if r.name == "top")
    sampler = G._RegionSampler.of(top, bottle, G._Surface.of(bottle))
    checker = SceneChecker(bottle)
    z_top = bottle.visual.vertices[:, 2].max()
    down = np.diag([1.0, -1.0, -1.0])                  # palm +z along -z of the bottle
    verdicts = {}
    for standoff in (0.003, 0.04):
        pos, quat = _one("bottle", [0.0, 0.0, z_top + standoff], down, np.deg2rad(60)).object_pose_in_hand()
        verdicts[standoff] = G._check(checker, sampler, pos[0], quat[0], np.deg2rad(60), True, G.GeneratorConfig())[0]
        closing = checker.frozen_close(pos[0], quat[0], np.deg2rad(60))
        assert closing.touching().all()               # opposition holds in both: only the region rule differs
    assert verdicts == {0.003: "reach_region", 0.04: None}


def test_reach_verdict_reasons(donut):
    """Opposition (finger 3 against finger 1 or 2, by moving links) and knuckle-only contacts."""
    sampler = G._RegionSampler.of(R.for_object(donut)[1], donut, G._Surface.of(donut))   # rim_edge: any piece
    def closing(finger, knuckle):
        k = len(finger)
        return Closing(angle=np.zeros(3), finger=np.array(finger, np.int64), knuckle=np.array(knuckle, bool),
                       piece=np.zeros(k, np.int64), pos=np.zeros((k, 3)))
    pose = (np.zeros(3), np.array([1.0, 0, 0, 0]))
    assert G.reach_verdict(closing([0, 2], [False, False]), sampler, *pose) is None
    assert G.reach_verdict(closing([0, 1], [False, False]), sampler, *pose) == "reach_opposition"
    assert G.reach_verdict(closing([0, 2], [False, True]), sampler, *pose) == "knuckle_only"
    assert G.reach_verdict(closing([], []), sampler, *pose) == "reach_opposition"


def test_preshape_search_keeps_side_grasps():
    """A side grasp of the bottle's 60 mm body at a 60 degree spread hits the open fingers; the pre-shape search
    halves the spread and keeps it (the body admits about 33 degrees)."""
    bottle = objects.load("bottle")
    body = next(r for r in R.for_object(bottle) if r.name == "body_side")
    sampler = G._RegionSampler.of(body, bottle, G._Surface.of(bottle))
    checker = SceneChecker(bottle)
    z_mid = bottle.visual.vertices[:, 2].min() + 0.09
    rot = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])   # palm x along the axis, facing -x
    pos, quat = _one("bottle", [0.030 + 0.005, 0.0, z_mid], rot, np.deg2rad(60)).object_pose_in_hand()
    assert checker.min_distance(pos[0], quat[0], np.deg2rad(60)) < -P.PENETRATION_TOL
    reason, used, adjusted = G._check(checker, sampler, pos[0], quat[0], np.deg2rad(60), True, G.GeneratorConfig())
    assert reason is None and adjusted and used == pytest.approx(np.deg2rad(30))


def test_runtime_names_reach_the_generator(donut, small):
    """pregrasps.generate / handmade (used by train.cli, the README, tests) are the generator's functions."""
    again = P.generate(donut, n=24, seed=3)
    assert _arrays_equal(small, again) and again.meta["counts"] == small.meta["counts"]
    assert _arrays_equal(P.handmade(donut), G.handmade(donut))
    assert P.PENETRATION_TOL == G.GeneratorConfig.penetration_tol


def test_generated_pass_own_checks(donut, small):
    res = G.check(small, donut)
    assert np.all(res["min_distance"] >= -G.GeneratorConfig.penetration_tol)
    assert np.all(res["facing"] > 0)
    assert np.all((small.spread >= 0.0) & (small.spread <= np.pi / 2))
    np.testing.assert_allclose(np.linalg.norm(small.palm_quat, axis=-1), 1.0, atol=1e-12)
    assert np.all(np.isnan(small.score))


def test_reach_check_rejects_far_palm(donut):
    # A palm 0.4 m away: no finger touches in the frozen closing; the same palm 6 cm from the COM: they do.
    checker = SceneChecker(donut)
    sampler = G._RegionSampler.of(R.for_object(donut)[1], donut, G._Surface.of(donut))
    for dist, verdict in ((0.4, "reach_opposition"), (0.06, None)):
        g = P.PregraspSet(object="donut", palm_pos=np.array([[dist, 0.0, 0.0]]),
                          palm_quat=mat_to_quat_np(look_rotation_np(np.array([[-1.0, 0, 0]]), np.array([0.0]))),
                          spread=np.array([0.0]), train=np.ones(1, bool), score=np.full(1, np.nan))
        pos, quat = g.object_pose_in_hand()
        assert G.reach_verdict(checker.frozen_close(pos[0], quat[0], 0.0), sampler, pos[0], quat[0]) == verdict


def test_generated_reachable_along_approach(donut, small):
    checker = SceneChecker(donut)
    pos, quat = small.object_pose_in_hand()
    assert all(checker.approach_shift(p, q, s, 0.001) == 0.0 for p, q, s in zip(pos, quat, small.spread))


def test_approach_shift_stops_at_first_contact(donut):
    # Object centred 5 mm in front of the palm: the ring overlaps the palm; a hand coming in along the approach
    # stops where the ring's near side (its tube is 2 cm thick) first touches the palm or a finger.
    checker = SceneChecker(donut)
    g = P.PregraspSet(object="donut", palm_pos=np.array([[0.0, 0.0, -0.005]]),
                      palm_quat=np.array([[1.0, 0.0, 0.0, 0.0]]), spread=np.array([0.0]),
                      train=np.ones(1, bool), score=np.full(1, np.nan))
    pos, quat = g.object_pose_in_hand()
    shift = checker.approach_shift(pos[0], quat[0], 0.0, 0.001)
    assert shift > 0.01
    moved = pos[0] + np.array([0.0, 0.0, shift])
    assert checker.min_distance(moved, quat[0], 0.0) >= -0.001
    assert checker.min_distance(moved - np.array([0.0, 0.0, 0.002]), quat[0], 0.0) < -0.001


def test_intersection_check_catches_penetration(donut):
    # Palm site inside the torus' tube: deep penetration.
    g = P.PregraspSet(object="donut", palm_pos=np.array([[0.035, 0.0, 0.0]]),
                      palm_quat=mat_to_quat_np(look_rotation_np(np.array([[-1.0, 0, 0]]), np.array([0.0]))),
                      spread=np.array([0.0]), train=np.ones(1, bool), score=np.full(1, np.nan))
    assert not G.check(g, donut)["valid"][0]


@pytest.mark.parametrize("name", objects.OBJECTS)
def test_stored_sets_valid(name, stored):
    pset = stored[name]
    assert 450 <= len(pset) <= 550
    res = G.check(pset, objects.load(name))
    assert res["valid"].all(), f"{(~res['valid']).sum()} stored pre-grasps of {name} fail the checks"
    # Approaches come from many sides: at least 5 of the 6 signed object axes are used (the hammer's grip end,
    # approached along +x, is in no region).
    z = quat_to_mat_np(pset.palm_quat)[:, :, 2]
    assert np.sum((z > 0.5).sum(0) > 10) + np.sum((z < -0.5).sum(0) > 10) >= 5


@pytest.mark.parametrize("name", objects.OBJECTS)
def test_stored_split(name, stored):
    pset = stored[name]
    n = len(pset)
    train, test = pset.split("train"), pset.split("test")
    assert abs(len(test) - 0.3 * n) <= 1 and len(train) + len(test) == n
    assert not set(train) & set(test)
    np.testing.assert_array_equal(pset.train, P.split_mask(n, pset.meta["seed"]))


@pytest.mark.parametrize("n", [1, 7, 10, 499, 500, 501])
def test_split_mask_sizes(n):
    train = P.split_mask(n, 0)
    assert abs((~train).sum() - 0.3 * n) <= 1
    np.testing.assert_array_equal(train, P.split_mask(n, 0))


def test_stored_donut_is_current(donut, stored):
    # The generator is the source of truth: a stale file (generator changed, file not regenerated) fails here.
    meta = stored["donut"].meta
    fresh = G.generate(donut, n=meta["n"], seed=meta["seed"])
    assert fresh.meta["counts"] == meta["counts"], f"assets/pregrasps/donut.npz is stale: run `{P.GENERATE_CMD}`"
    np.testing.assert_allclose(fresh.palm_pos, stored["donut"].palm_pos, atol=1e-9)
    np.testing.assert_allclose(fresh.palm_quat, stored["donut"].palm_quat, atol=1e-9)
    np.testing.assert_array_equal(fresh.train, stored["donut"].train)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in objects.OBJECTS if n != "donut"])
def test_stored_is_current(name, stored):
    meta = stored[name].meta
    fresh = G.generate(objects.load(name), n=meta["n"], seed=meta["seed"])
    assert fresh.meta["counts"] == meta["counts"], f"assets/pregrasps/{name}.npz is stale: run `{P.GENERATE_CMD}`"
    np.testing.assert_allclose(fresh.palm_pos, stored[name].palm_pos, atol=1e-9)


def test_files_small():
    size = sum(f.stat().st_size for f in P.DEFAULT_ASSET_DIR.glob("*.npz"))
    assert size < 500_000


def test_round_trip(tmp_path, small):
    scored = small.with_scores(np.linspace(0, 1, len(small)), {"how": "test"})
    path = P.save(scored, tmp_path)
    assert path == tmp_path / "donut.npz"
    back = P.load("donut", tmp_path)
    assert _arrays_equal(back, scored)
    assert back.train.dtype == bool
    assert back.meta == json.loads(json.dumps(scored.meta))
    assert back.content_hash() == scored.content_hash() != small.content_hash()
    assert scored.pose_hash() == small.pose_hash()              # scoring changes the content, not the poses
    moved = dataclasses.replace(small, palm_pos=small.palm_pos + 1e-6)
    assert moved.pose_hash() != small.pose_hash()


def test_pose_inverse(small):
    pos, quat = small.object_pose_in_hand()
    back = P.from_object_pose_in_hand("donut", pos, quat, small.spread)
    np.testing.assert_allclose(back.palm_pos, small.palm_pos, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(back.palm_quat * small.palm_quat, -1)), 1.0, atol=1e-12)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="python -m mjx_grasp.pregrasps"):
        P.load("donut", tmp_path)


def test_corrupted_file(tmp_path, small):
    path = P.save(small, tmp_path)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="corrupted"):
        P.load("donut", tmp_path)
    path.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="corrupted"):
        P.load("donut", tmp_path)


def _rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as z:
        entries = {k: z[k] for k in z.files}
    entries.update(changes)
    np.savez_compressed(path, **entries)


def test_wrong_version(tmp_path, small):
    path = P.save(small, tmp_path)
    _rewrite(path, format_version=np.array(P.FORMAT_VERSION + 1))
    with pytest.raises(ValueError, match="format version"):
        P.load("donut", tmp_path)


def test_old_version_error(tmp_path, small):
    """A set written before issue 21 (format version 1: no regions) is refused with its version and the fix."""
    path = P.save(small, tmp_path)
    with np.load(path, allow_pickle=False) as z:
        entries = {k: z[k] for k in z.files if k != "region"}
    entries["format_version"] = np.array(1)
    np.savez_compressed(path, **entries)
    with pytest.raises(ValueError) as e:
        P.load("donut", tmp_path)
    msg = str(e.value)
    assert "format version 1 (the sets made before issue 21" in msg and f"reads version {P.FORMAT_VERSION}" in msg
    assert "python -m mjx_grasp.pregrasps --objects donut" in msg and "\n" not in msg


def test_hash_mismatch(tmp_path, small):
    # Editing any array, the scores included, without updating the hash is refused.
    path = P.save(small, tmp_path)
    _rewrite(path, score=np.full(len(small), 0.5))
    with pytest.raises(ValueError, match="content hash"):
        P.load("donut", tmp_path)
    path = P.save(small, tmp_path)
    _rewrite(path, train=~small.train)
    with pytest.raises(ValueError, match="content hash"):
        P.load("donut", tmp_path)
    path = P.save(small, tmp_path)
    _rewrite(path, region=(small.region + 1) % 3)
    with pytest.raises(ValueError, match="content hash"):
        P.load("donut", tmp_path)


def test_wrong_object_and_missing_entry(tmp_path, small):
    path = P.save(dataclasses.replace(small, object="tape"), tmp_path)
    path.rename(tmp_path / "donut.npz")
    with pytest.raises(ValueError, match="holds object 'tape'"):
        P.load("donut", tmp_path)
    path = P.save(small, tmp_path)
    with np.load(path, allow_pickle=False) as z:
        entries = {k: z[k] for k in z.files if k != "palm_quat"}
    np.savez_compressed(path, **entries)
    with pytest.raises(ValueError, match="missing"):
        P.load("donut", tmp_path)


def test_make_env_loads_stored():
    import mjx_grasp

    env = mjx_grasp.make_env(("drill",), preset="tiny")
    assert len(env.scenes[0].grasps) == len(P.load("drill"))
