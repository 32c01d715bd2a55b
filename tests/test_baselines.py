"""Tests of mjx_grasp.baselines: Wilson intervals, the CT grid search, the physics score.

Two compiled rollout shapes serve the whole module (the C MuJoCo engine's tests compile nothing), both donut (the cheapest object to compile), 8 scenes, the
``tiny`` preset with a 0.2 s closing phase (``EPISODE``): the free-object one (CT and the ``drop`` score) and
the held-object one (the ``kappler`` score, always under ``RULE``). Every rollout here pads its pre-grasp table
to the same size, so later rollouts hit the persistent compilation cache of the first (docs/paper.md, "Fast
tests"). The MJX tests are marked slow (about 40-50 s of compile a shape on 2 cores when the cache is cold,
10 s of tracing each after).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mjx_grasp import baselines as B, objects, pregrasps as P
from mjx_grasp.gen import pregrasp_generator as G
from mjx_grasp.math import mat_to_quat_np

EPISODE = {"episode_steps": 20}   # 0.2 s of closing: the held pre-grasp below is closed by then (C MuJoCo)
BATCH = 8
# Kappler's closing with a cap inside the episode: the side grasp's fingers all touch by about 0.1 s (C MuJoCo,
# 0.08-0.12 s on the 4 and 2 cm donut tubes), the far one's are still swinging at 0.15 s.
RULE = B.ReleaseRule(cap=0.15)
CAP_STEPS = 15


def _side_grasp(palm_x: float, spread: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Palm on the donut's +x side looking at its centre, palm y = object z: fingers 1/2 above the ring, 3 below."""
    z = np.array([-1.0, 0.0, 0.0])
    y = np.array([0.0, 0.0, 1.0])
    rot = np.stack([np.cross(y, z), y, z], -1)
    return np.array([palm_x, 0.0, 0.0]), mat_to_quat_np(rot)


@pytest.fixture(scope="module")
def donut():
    return objects.load("donut")


@pytest.fixture(scope="module")
def hold_and_miss():
    """Two pre-grasps: a side grasp 2-3 mm off the ring (holds), the same 0.4 m away (fingers cannot reach)."""
    (p0, q0), (p1, q1) = _side_grasp(0.053), _side_grasp(0.4)
    return P.PregraspSet(object="donut", palm_pos=np.stack([p0, p1]), palm_quat=np.stack([q0, q1]),
                         spread=np.zeros(2), train=np.ones(2, bool), score=np.full(2, np.nan))


@pytest.fixture(scope="module")
def scores(hold_and_miss, donut):
    return B.physics_scores("donut", hold_and_miss, num_trials=4, preset="tiny", batch=BATCH, obj=donut,
                            release=RULE, **EPISODE)


@pytest.fixture(scope="module")
def held_trials(hold_and_miss):
    """The two pre-grasps without noise under Kappler's closing (the same compiled shape as ``scores``)."""
    roll = B.ConstantTorqueRollout("donut", hold_and_miss, BATCH, "tiny", release=RULE, **EPISODE)
    return roll(np.array([0, 1]), B.SCORE_ACTION)


# -- Wilson interval ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k, n, lo, hi", [
    (0, 10, 0.0, 0.27753),          # upper = z^2 / (n + z^2)
    (10, 10, 0.72247, 1.0),
    (5, 10, 0.23659, 0.76341),
    (1, 2, 0.09453, 0.90547),
])
def test_wilson_known(k, n, lo, hi):
    got = B.wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


@pytest.mark.parametrize("k, n", [(81, 263), (0, 3), (7, 150), (149, 150)])
def test_wilson_matches_scipy(k, n):
    from scipy.stats import binomtest, norm

    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    got = B.wilson_interval(k, n, z=float(norm.ppf(0.975)))
    assert got == pytest.approx((ref.low, ref.high), abs=1e-9)


def test_wilson_properties():
    assert B.wilson_interval(0, 0) == (0.0, 1.0)
    for n in (1, 7, 150):
        for k in range(0, n + 1, max(1, n // 7)):
            lo, hi = B.wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
            lo2, hi2 = B.wilson_interval(k, n, z=2.576)
            assert lo2 <= lo and hi2 >= hi
    # symmetric about 1/2
    lo, hi = B.wilson_interval(3, 20)
    assert B.wilson_interval(17, 20) == pytest.approx((1 - hi, 1 - lo))
    assert B.wilson_interval(50, 100, z=0)[0] == pytest.approx(0.5)
    with pytest.raises(ValueError):
        B.wilson_interval(3, 2)


# -- CT grid search (selection logic, no physics) ----------------------------------------------------------------


class _FakeRollout:
    """Success iff the action's flexion is >= 0.75 and the spread action is 0; records the ids it saw."""

    def __init__(self):
        self.calls = []

    def __call__(self, ids, action):
        action = np.broadcast_to(np.asarray(action, float).reshape(-1, 4), (len(ids), 4))
        self.calls.append((np.array(ids), action.copy()))
        ok = (action[:, 0] >= 0.75) & (action[:, 3] == 0.0)
        return {"success": ok, "unstable": np.zeros(len(ids), bool), "displacement": np.zeros(len(ids))}


def test_ct_selects_on_train_only(hold_and_miss):
    pset = P.load("donut")
    fake = _FakeRollout()
    res = B.constant_torque("donut", pset, split="test", rollout=fake)
    assert res.action == (0.75, 0.75, 0.75, 0.0)        # best on train, ties broken by grid order
    train = set(pset.split("train"))
    (grid_ids, grid_actions), (final_ids, final_actions) = fake.calls     # the grid in one batch, then test
    assert len(grid_ids) == 12 * len(train) and set(grid_ids) == train
    assert {tuple(a) for a in grid_actions} == set(B.ct_grid())
    assert len(res.grid) == 12 and all(g["train_n"] == len(train) for g in res.grid)
    assert not set(final_ids) & train and len(final_ids) == len(pset.split("test"))
    assert np.all(final_actions == (0.75, 0.75, 0.75, 0.0))
    assert res.n == len(pset.split("test")) and res.k == res.n


# -- physics: one compiled shape -----------------------------------------------------------------------------------


@pytest.mark.slow
def test_physics_score_hold_and_miss(scores):
    s, info = scores
    assert s.shape == (2,)
    assert s[0] >= 0.5, f"the side grasp should hold under pose noise, score {s[0]}"
    assert s[1] == 0.0, f"a palm 0.4 m away cannot hold, score {s[1]}"
    assert info["num_trials"] == 4 and info["episode_steps"] == 20
    assert (info["score"], info["definition"]) == ("kappler", "kappler-freeze-v2")
    assert info["release"]["cap"] == 0.15 and info["release_cap_s"] == pytest.approx(0.15)
    assert info["capped_fraction"] >= 0.5            # every trial of the far pre-grasp
    assert info["max_hold_drift"] < 1e-5
    assert info["held_b"][1] == 0.0 and len(info["held_a"]) == 2
    np.testing.assert_allclose(s, info["held_b"], atol=1e-4)       # the default score is (b), the drop test
    assert "no slip" not in info["success"]


@pytest.mark.slow
def test_kappler_hold_then_release(held_trials):
    """The hold: the object does not move until all fingers touch it, then the fingers' push moves it."""
    r = held_trials
    assert r["release_step"][0] < CAP_STEPS and not r["capped"][0], r
    assert r["hold_drift"][0] < 1e-5, f"the held object moved {r['hold_drift'][0]} m before its release"
    assert r["slip"][0] > 1e-3, "after the release the fingers should push the object (2 against 1)"
    assert r["success"][0] and not r["unstable"][0]


@pytest.mark.slow
def test_kappler_c_twin_agrees(held_trials, hold_and_miss):
    """The C MuJoCo twin of the held closing (`c_episode`, also benchmarks/solver_fidelity.py's): same outcomes,
    same release (+-1 step)."""
    from mjx_grasp import c_episode as C, env as env_lib

    cfg = env_lib.make_config("tiny", **EPISODE)
    pos, quat = hold_and_miss.object_pose_in_hand()
    c = C.run_trials("donut", cfg.scene, pos, quat, hold_and_miss.spread, EPISODE["episode_steps"], B.SCORE_ACTION,
                     cfg, RULE)
    np.testing.assert_array_equal(C.trial_success(c, "kappler", cfg), held_trials["success"])
    assert np.all(np.abs(c["release_step"] - held_trials["release_step"]) <= 1), (c, held_trials)
    np.testing.assert_array_equal(c["capped"], held_trials["capped"])


@pytest.mark.slow
def test_c_engine_scores_agree_with_mjx(scores, hold_and_miss, donut):
    """``engine="c"``: the same noisy trials in C MuJoCo give the MJX rollout's scores, and say how they were made."""
    import mujoco

    s_mjx, info_mjx = scores
    s, info = B.physics_scores("donut", hold_and_miss, num_trials=4, preset="tiny", obj=donut, release=RULE,
                               engine="c", **EPISODE)
    np.testing.assert_allclose(s, s_mjx, atol=0.25 + 1e-9)     # at most one of the 4 trials flips
    assert s[0] >= 0.5 and s[1] == 0.0
    assert info["engine"] == "c-mujoco" and info_mjx["engine"] == "mjx" and "impl" not in info
    assert info["mujoco"] == mujoco.__version__ and info["timestep"] == 0.005 and info["substeps"] == 2
    assert (info["solver"], info["solver_iterations"], info["ls_iterations"]) == ("Newton", 2, 4)
    assert info["definition"] == info_mjx["definition"] and info["release"] == info_mjx["release"]
    assert info["capped_fraction"] == info_mjx["capped_fraction"] and info["max_hold_drift"] == 0.0


@pytest.mark.slow
def test_c_trials_do_not_depend_on_workers(hold_and_miss, donut):
    """Every C trial starts from a reset: 1 process or 2 (spawned, one trial a chunk) give the same bits; most of
    the test's time is the two workers importing mjx_grasp."""
    from mjx_grasp import c_episode as C, env as env_lib

    cfg = env_lib.make_config("tiny", episode_steps=10)
    trials, _ = B.perturbed_pregrasps(donut, hold_and_miss, np.array([0, 1]), num_trials=2, back_off=False)
    pos, quat = trials.object_pose_in_hand()
    args = ("donut", cfg.scene, pos, quat, trials.spread, 10, B.SCORE_ACTION, cfg, RULE)
    one = C.run_trials(*args, workers=1)
    two = C.run_trials(*args, workers=2, chunk=1)
    reversed_ = C.run_trials("donut", cfg.scene, pos[::-1], quat[::-1], trials.spread[::-1], 10, B.SCORE_ACTION,
                             cfg, RULE)
    assert set(one) == set(two) and len(one["held"]) == 4
    for k in one:
        np.testing.assert_array_equal(one[k], two[k], err_msg=k)
        np.testing.assert_array_equal(one[k], reversed_[k][::-1], err_msg=k)
    with pytest.raises(ValueError, match="workers"):
        C.run_trials(*args, workers=0)


def test_c_blow_up_fails(hold_and_miss):
    """A scene that blows up (here: a 0.5 s physics step) fails as in the env; C MuJoCo's auto-reset, which would
    carry on from the rest pose, is off."""
    import copy

    import mujoco

    from mjx_grasp import c_episode as C, env as env_lib

    cfg = env_lib.make_config("tiny")
    m, _, _, idx = C._scene("donut", cfg.scene)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET
    m = copy.deepcopy(m)
    m.opt.timestep = 0.5
    pos, quat = hold_and_miss.object_pose_in_hand()
    for rule in (None, RULE):
        r = C.c_trial(m, mujoco.MjData(m), idx, pos[0], quat[0], 0.0, 20, np.array(B.SCORE_ACTION), cfg, 2, rule)
        assert r["unstable"] and not r["held"] and r["worst"] == np.inf, r


def test_cli_c_engine(tmp_path):
    """``--engine c``: scores stored like the MJX ones with the engine in meta, the paper's CT in C MuJoCo, both in
    the record (a 0.1 s episode, 2 pre-grasps, 2 trials: no MJX compile)."""
    import json

    from mjx_grasp import baselines_cli

    stored = P.load("donut")
    unscored = stored.with_scores(np.full(len(stored), np.nan))
    unscored.meta.pop("score", None)
    P.save(unscored, tmp_path)
    out = tmp_path / "out"
    assert baselines_cli.main(["--objects", "donut", "--compute-scores", "--score-split", "test", "--engine", "c",
                               "--workers", "1", "--preset", "tiny", "--episode-steps", "10", "--num-trials", "2",
                               "--max-pregrasps", "2", "--ct-paper", "--pregrasp-dir", str(tmp_path),
                               "--out", str(out), "--jax-cache", ""]) == 0
    back = P.load("donut", tmp_path)
    test = back.split("test")
    assert np.all(np.isfinite(back.score[test[:2]])) and np.sum(np.isfinite(back.score)) == 2
    meta = back.meta["score"]
    assert meta["engine"] == "c-mujoco" and meta["num_trials"] == 2 and meta["episode_steps"] == 10
    assert meta["scored_ids"] == [int(i) for i in test[:2]] and B.score_kind(back) == "kappler"
    row, = json.loads((out / "baselines.json").read_text())["rows"]
    assert row["score_engine"] == "c-mujoco" and row["ct_engine"] == "c-mujoco" and row["ct_choice"] == "paper"
    assert row["ct_n"] == 2 and row["ct_grid"] == [] and (row["ct_flex"], row["ct_spread"]) == (1.0, 0.0)
    assert "c-mujoco" in (out / "table.md").read_text()


@pytest.mark.parametrize("flags", [["--engine", "c", "--impl", "warp"], ["--workers", "2"],
                                   ["--engine", "c", "--workers", "0"], ["--ct-paper", "--skip-ct"]])
def test_cli_bad_engine_flags(flags, capsys):
    from mjx_grasp import baselines_cli

    with pytest.raises(SystemExit) as e:
        baselines_cli.main(["--objects", "donut", "--jax-cache", "", *flags])
    assert e.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("python -m mjx_grasp.baselines: error:")


@pytest.mark.slow
def test_kappler_miss_released_at_cap(held_trials):
    """Fingers that touch nothing within the cap (still closing): released at the cap, and the trial fails."""
    r = held_trials
    assert r["release_step"][1] == CAP_STEPS and r["capped"][1]
    assert r["slip"][1] == 0.0 and r["hold_drift"][1] < 1e-5       # nothing touched it
    assert not r["success"][1]


def test_perturbed_trials(hold_and_miss, donut):
    trials, shift = B.perturbed_pregrasps(donut, hold_and_miss, np.array([0, 1]), num_trials=64)
    assert len(trials) == 128
    pos0, quat0 = hold_and_miss.object_pose_in_hand()
    pos, quat = trials.object_pose_in_hand()
    pos, quat = pos.reshape(2, 64, 3), quat.reshape(2, 64, 4)
    # position offset within the 1.5 cm ball, plus the guarded approach's shift along +z of the hand
    off = pos - pos0[:, None]
    off[..., 2] -= shift.reshape(2, 64)
    assert np.all(np.linalg.norm(off, axis=-1) <= 0.015 + 1e-6)
    assert np.linalg.norm(off, axis=-1).max() > 0.01
    angle = 2 * np.arccos(np.clip(np.abs(np.sum(quat * quat0[:, None], -1)), 0, 1))
    assert np.all(angle <= 0.3 + 1e-5) and angle.max() > 0.2
    # after the guarded approach nothing starts inside the hand; the far pre-grasp never needs it
    assert np.all(G.check(trials, donut)["min_distance"] >= -P.PENETRATION_TOL - 1e-4)
    assert np.all(shift.reshape(2, 64)[1] == 0)
    # trial noise of a pre-grasp does not depend on which others are scored
    alone, _ = B.perturbed_pregrasps(donut, hold_and_miss, np.array([1]), num_trials=64)
    np.testing.assert_allclose(alone.palm_pos, trials.palm_pos[64:], atol=1e-12)


@pytest.mark.slow
def test_ct_runs(hold_and_miss):
    # 8 train + 8 test pre-grasps of the stored set, two grid points: a rate in [0, 1].
    res = B.constant_torque("donut", split="test", preset="tiny", grid=[(1, 1, 1, 0), (0.5, 0.5, 0.5, 0)],
                            batch=BATCH, max_pregrasps=8, **EPISODE)
    assert res.n == 8 and 0.0 <= res.rate <= 1.0
    assert res.action in {(1.0, 1.0, 1.0, 0.0), (0.5, 0.5, 0.5, 0.0)}
    assert len(res.grid) == 2 and all(0 <= g["train_k"] <= 8 for g in res.grid)


@pytest.mark.slow
def test_score_and_store(tmp_path):
    stored = P.load("donut")
    pset = stored.with_scores(np.full(len(stored), np.nan))   # unscored: the committed file holds scores
    pset.meta.pop("score", None)
    P.save(pset, tmp_path)
    assert B.score_kind(P.load("donut", tmp_path)) == "none"
    out = B.score_and_store("donut", np.array([0, 1]), tmp_path, num_trials=4, preset="tiny", batch=BATCH,
                            release=RULE, **EPISODE)
    back = P.load("donut", tmp_path)                    # hash recomputed over the new scores
    assert np.all(np.isfinite(back.score[:2])) and np.all(np.isnan(back.score[2:]))
    np.testing.assert_array_equal(back.score, out.score)
    assert back.meta["score"]["num_trials"] == 4 and back.meta["counts"] == pset.meta["counts"]
    assert back.meta["score"]["score"] == "kappler" and B.score_kind(back) == "kappler"
    k, n, missing = B.p_above(back, np.arange(10))
    assert n == 2 and missing == 8 and k == int(np.sum(back.score[:2] > 0.5))
    held_b = B.stored_part_scores(back, "held_b")           # the drop test alone, per pre-grasp
    assert np.all(held_b[:2] >= back.score[:2]) and np.all(np.isnan(held_b[2:]))


def test_score_and_store_never_mixes_scores(tmp_path, monkeypatch):
    """Scoring some pre-grasps with another definition clears the others (the physics is faked here)."""
    stored = P.load("donut")
    P.save(stored.with_scores(np.full(len(stored), 0.25), {"score": "kappler"}), tmp_path)

    def fake(name, pset, ids, score="kappler", **kw):
        return np.ones(len(ids)), {"score": score}
    monkeypatch.setattr(B, "physics_scores", fake)
    same = B.score_and_store("donut", np.array([2]), tmp_path, score="kappler")
    assert same.score[2] == 1.0 and np.all(np.delete(same.score, 2) == 0.25)
    other = B.score_and_store("donut", np.array([2]), tmp_path, score="drop")
    assert B.score_kind(P.load("donut", tmp_path)) == "drop"
    assert other.score[2] == 1.0 and np.all(np.isnan(np.delete(other.score, 2)))


def test_score_kind_of_stored_sets():
    """Sets scored before the choice existed hold drop-test scores; the CLI refuses to report them as another."""
    from mjx_grasp import baselines_cli

    meta = {"score": {"success": "drop test passed after closing (mjx_grasp.baselines module doc)"}}
    g = P.PregraspSet(object="donut", palm_pos=np.zeros((1, 3)), palm_quat=np.array([[1.0, 0, 0, 0]]),
                      spread=np.zeros(1), train=np.ones(1, bool), score=np.zeros(1), meta=meta)
    assert B.score_kind(g) == "drop"
    assert B.score_kind(g.with_scores(g.score, {"score": "kappler"})) == "kappler"
    assert B.score_kind(dataclasses.replace(g, meta={})) == "none"
    stored = B.score_kind(P.load("donut"))
    other = next(s for s in B.SCORES if s != stored)
    with pytest.raises(SystemExit) as e:
        baselines_cli.main(["--objects", "donut", "--score", other, "--skip-ct", "--jax-cache", ""])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:        # --no-slip only where a kappler score is being computed
        baselines_cli.main(["--objects", "donut", "--no-slip", "--skip-ct", "--jax-cache", ""])
    assert e.value.code == 2
    with pytest.raises(ValueError, match="unknown score"):
        B.physics_scores("donut", g, score="grasp")
    with pytest.raises(ValueError, match="kappler score only"):
        B.physics_scores("donut", g, score="drop", no_slip=True)


def test_release_rule():
    rule = B.ReleaseRule()
    assert rule.cap_steps(0.01, 1000) == 200 and rule.cap_steps(0.01, 100) == 100
    assert B.ReleaseRule(settle=0.5).settle_steps(0.01) == 50
    touching = np.array([[True, False, False]] * 4)
    angle = np.array([[0.3, np.radians(139.5), 0.3]] * 4)
    speed = np.array([[2.0, 2.0, 0.01]] * 4)
    got = B.fingers_done(touching, angle, speed, 0.05, rule)
    np.testing.assert_array_equal(got[0], [True, True, False])            # no stall before 0.1 s
    np.testing.assert_array_equal(B.fingers_done(touching, angle, speed, 0.2, rule)[0], [True, True, True])


def test_batch_for():
    assert B._batch_for(4650, 4096) == 2328       # two chunks, 6 padded scenes
    assert B._batch_for(350, 4096) == 352
    assert B._batch_for(16, 8) == 8 and B._batch_for(3, 8) == 8


def test_p_above():
    s = np.array([0.0, 0.5, 0.51, 1.0, np.nan])
    g = P.PregraspSet(object="donut", palm_pos=np.zeros((5, 3)), palm_quat=np.tile([1.0, 0, 0, 0], (5, 1)),
                      spread=np.zeros(5), train=np.ones(5, bool), score=s)
    assert B.p_above(g, np.arange(5)) == (2, 4, 1)
    assert math.isclose(B.PAPER_TABLE2["drill"][0], 7.3)
