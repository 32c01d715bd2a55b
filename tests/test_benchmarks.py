"""The benchmark scripts run end to end at a tiny size on CPU (smoke tests: no timing assertions)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import backend_fidelity  # noqa: E402
import cull_fidelity  # noqa: E402
import physics_ablation  # noqa: E402
import scaling  # noqa: E402
import solver_fidelity  # noqa: E402
import throughput  # noqa: E402
import train_speed  # noqa: E402


@pytest.mark.slow
def test_throughput_tiny(tmp_path, capsys):
    out = tmp_path / "t.json"
    rows = throughput.main(["--tiny", "--objects", "donut", "--out", str(out)])
    engines = {r["engine"] for r in rows}
    assert any(e.startswith("mjx") for e in engines) and any(e.startswith("c-rollout") for e in engines)
    assert all(r["env_steps_per_s"] > 0 and r["physics_steps_per_s"] == pytest.approx(r["substeps"] * r["env_steps_per_s"])
               for r in rows)
    saved = json.loads(out.read_text())
    assert saved["rows"] and "device:" in saved["header"]
    assert all(r["program_mem_bytes"] > 0 for r in rows if r["engine"] == "mjx")   # the compiled step's own need
    assert "| engine | object | batch |" in capsys.readouterr().out


@pytest.mark.slow
def test_train_speed_tiny(tmp_path):
    result = train_speed.main(["--tiny", "--out", str(tmp_path / "s.json")])
    assert set(result["parts_s"]) == {"rollout", "prepare", "policy_update (grad+CG+line search)", "value_fit"}
    assert all(t > 0 for t in result["parts_s"].values()) and result["iteration_s"] > 0


@pytest.mark.slow
def test_scaling_tiny(tmp_path, capsys):
    # This process sees one CPU device: the 1-device row, and the 2-device size skipped with its reason
    # (tests/test_sharding.py runs the mesh on 4 forced host devices).
    rows = scaling.main(["--tiny", "--env", "toy", "--devices", "1", "2", "--out", str(tmp_path / "s.json")])
    assert [r["devices"] for r in rows] == [1]
    assert rows[0]["iteration_s"] > 0 and rows[0]["env_steps_per_s"] > 0 and rows[0]["speedup"] == 1.0
    saved = json.loads((tmp_path / "s.json").read_text())
    assert saved["rows"] and "devices: 1 x cpu" in saved["header"]
    out = capsys.readouterr().out
    assert "skipping 2 devices" in out and "| devices | B | B a device | iteration s | env-steps/s |" in out


@pytest.mark.slow
def test_physics_ablation_tiny(tmp_path):
    # One variant (one compile): the palm pairs removed must leave fewer contact slots than the full scene.
    rows = physics_ablation.main(["--tiny", "--objects", "donut", "--variants", "iter1_ls4_nopalm",
                                  "--out", str(tmp_path / "a.json")])
    (r,) = rows
    assert r["stage"] == "step" and r["per_s"] > 0 and r["solver_iterations"] == 1 and r["ls_iterations"] == 4
    full = physics_ablation._model("donut", physics_ablation._variant("default")[0], False)
    full_slots = physics_ablation.mjx.make_data(physics_ablation.mjx.put_model(full))._impl.contact.dist.shape[-1]
    assert 0 < r["contact_slots"] < full_slots
    with pytest.raises(ValueError, match="unknown variant"):
        physics_ablation._variant("fast")
    assert physics_ablation._variant("meshcopies")[0].share_meshes is False
    assert physics_ablation._variant("cull24")[0].max_pairs == 24
    assert r["overflow"] >= 0 and physics_ablation._variant("allpairs")[0].max_pairs == 0
    cfg, drop = physics_ablation._variant("iter2_ls4_palmplane")
    assert (cfg.solver_iterations, cfg.ls_iterations, cfg.palm_collision, drop) == (2, 4, "plane", False)


@pytest.mark.slow
def test_cull_fidelity_tiny(tmp_path):
    (r,) = cull_fidelity.main(["--tiny", "--out", str(tmp_path / "c.json")])
    assert r["n"] == 2 and 0.0 <= r["agree"] <= 1.0 and 0.0 <= r["overflow"] <= 1.0
    assert json.loads((tmp_path / "c.json").read_text())["rows"][0]["object"] == "donut"


@pytest.mark.slow
def test_backend_fidelity_scores_the_env_against_c_mujoco(tmp_path):
    # The JAX backend only (warp's env compiles in tests/test_warp.py): its per-scene outcomes are the env's own,
    # the agreement is counted from them, and the noise-floor pass reruns the same compile moved by the jitter.
    out = backend_fidelity.main(["--tiny", "--impls", "jax", "--jitter", "1e-6", "--out", str(tmp_path / "b.json")])
    (row,) = out["rows"]
    ps = row["per_scene"]
    assert row["n"] == len(ps["ids"]) == 2 and row["object"] == "drill"
    assert row["agree"] == np.mean(np.array(ps["held"]) == np.array(ps["c_held"]))
    assert row["flipped"] == [i for i, h, c in zip(ps["ids"], ps["held"], ps["c_held"]) if h != c]
    assert row["c_held"] == np.mean(backend_fidelity.c_outcomes("drill", np.array(ps["ids"]), 5,
                                                                 np.array([1.0, 1.0, 1.0, 0.0]))["held"])
    assert 0.0 <= row["noise_floor_agree"] <= 1.0 and len(ps["held_jittered"]) == 2
    assert all((w <= 0.025) == h for w, h in zip(ps["worst"], ps["held"]))   # held = the drop test's radius
    assert json.loads((tmp_path / "b.json").read_text())["rows"][0]["impl"] == "jax"
    for bad in (["--num", "0"], ["--objects", "cup"], ["--objects", "all", "drill"], ["--num", "100000"]):
        with pytest.raises(SystemExit) as e:
            backend_fidelity.main(bad + ["--impls", "jax"])
        assert e.value.code == 2


def test_solver_fidelity_tiny(tmp_path):
    # C MuJoCo only (seconds): every setting agrees with itself, and the reference row is 100 % agreement.
    out = solver_fidelity.main(["--tiny", "--objects", "drill", "--settings", "4/8", "--out", str(tmp_path / "f.json")])
    rows = out["drill"]
    assert rows["100/50"]["agree"] == 1.0 and 0.0 <= rows["4/8"]["success"] <= 1.0
    base = solver_fidelity.scene_lib.SceneConfig()
    assert solver_fidelity.setting_config("2/4:plane", base).palm_collision == "plane"
    assert solver_fidelity.setting_config("1/4", base).palm_collision == "box"
    assert solver_fidelity.setting_config("1/4", base).share_meshes
    c = solver_fidelity.setting_config("2/4:plane:copies", base)
    assert (c.palm_collision, c.share_meshes) == ("plane", False)
    with pytest.raises(ValueError, match="IT/LS"):
        solver_fidelity.setting_config("fast", base)
    with pytest.raises(ValueError, match="unknown flag"):
        solver_fidelity.setting_config("2/4:capsule", base)
    held, worst = solver_fidelity.episode_outcomes(
        "drill", solver_fidelity.scene_lib.SceneConfig(), [0, 1], 5, [1.0, 1.0, 1.0, 0.0],
        solver_fidelity.env_lib.make_config("paper"))
    assert held.shape == worst.shape == (2,) and np.all((worst <= 0.025) == held)


# Issue 23's two scripts: their end-to-end --tiny runs compile brax's PPO and TRPO programs (minutes on 2 cores,
# over the suite's budget; the same code paths run in tests/test_ppo.py), so here only what they compute from
# the runs: the tables, the plot and the refused flags.


def test_ppo_vs_trpo_table_plot_and_bad_flags(tmp_path, capsys):
    import ppo_vs_trpo

    curve = [{"env_steps": 0, "train_s": 0.0, "test_successes": 1, "test_n": 10, "test_success": 0.1},
             {"env_steps": 4096, "train_s": 50.0, "test_successes": 6, "test_n": 10, "test_success": 0.6}]
    results = [{"learner": "brax-ppo", "preset": "playground", "impl": "jax", "num_envs": 1024, "curve": curve},
               {"learner": "trpo", "preset": "learner", "impl": "warp", "num_envs": 1024, "curve": curve[:1]}]
    md = ppo_vs_trpo.table(results).splitlines()
    assert len(md) == 2 + 3
    assert md[3] == "| brax-ppo (playground, jax) | 1024 | 4.1e+03 | 50 | 60.0 % [31.3, 83.2] (6/10) |"
    assert md[4].startswith("| trpo (learner, warp) | 1024 | 0 | 0 | 10.0 % [")
    # the two ends paired on the same pre-grasps: PPO held 3 and 5 of ids 0-9 (its last test), TRPO 3, 7 and 9
    results[0]["curve"][-1]["success_ids"], results[1]["curve"][-1]["success_ids"] = [3, 5], [3, 7, 9]
    pair = ppo_vs_trpo.paired([results], np.arange(10))
    assert (pair["first"], pair["second"], pair["pregrasps"], pair["seeds"]) == ("brax-ppo", "trpo", 10, 1)
    assert pair["difference_points"] == -10.0 and (pair["first_only"], pair["second_only"]) == (1, 2)
    assert pair["mcnemar_p"] == 1.0 and pair["ci95_points"][0] < -10.0 < pair["ci95_points"][1]
    assert ppo_vs_trpo.paired([results[:1]], np.arange(10)) is None
    # --pool: a second seed's record where PPO held 0-4 and TRPO none; pooled over both seeds (crossed)
    import copy

    args = {"object": "donut", "preset": "tiny", "budget_s": 30.0, "eval_max": 10, "seed": 0}
    other = copy.deepcopy(results)
    other[0]["curve"][-1]["success_ids"], other[1]["curve"][-1]["success_ids"] = [0, 1, 2, 3, 4], []
    paths = []
    for seed, learners in ((0, results), (1, other)):
        paths.append(tmp_path / f"s{seed}.json")
        paths[-1].write_text(json.dumps({"args": {**args, "seed": seed}, "test_ids": list(range(10)),
                                         "learners": learners}))
    pooled = ppo_vs_trpo.main(["--pool", *map(str, paths), "--out", str(tmp_path / "pool")])
    assert pooled["first_held"] == [2, 5] and pooled["second_held"] == [3, 0] and pooled["seeds"] == 2
    assert pooled["difference_points"] == 20.0 and (pooled["first_only"], pooled["second_only"]) == (6, 2)
    assert pooled["stat_test"] == "random-effects t" and pooled["df"] > 0 and 0 < pooled["p"] < 1   # 2 seeds
    assert pair["stat_test"] == "exact McNemar" and pair["p"] == pair["mcnemar_p"]                    # 1 seed
    assert json.loads((tmp_path / "pool" / "pooled.json").read_text())["paired_end"] == pooled
    # the curves differ in length (PPO tested twice, TRPO once): the end only
    assert [p["difference_points"] for p in pooled["by_test"]] == [20.0]
    assert "2 seeds" in capsys.readouterr().out
    paths[1].write_text(json.dumps({"args": {**args, "seed": 1, "budget_s": 60.0}, "test_ids": list(range(10)),
                                    "learners": other}))
    with pytest.raises(SystemExit) as e:   # another budget: not the same comparison
        ppo_vs_trpo.main(["--pool", *map(str, paths), "--out", str(tmp_path / "pool")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "differs" in err and "budget_s" in err
    for path, pose in zip(paths, ("a" * 64, "b" * 64)):   # the same budget and ids, but other pre-grasp poses
        rec = json.loads(path.read_text())
        rec["args"]["budget_s"], rec["pregrasps_pose_sha256"] = 30.0, pose
        path.write_text(json.dumps(rec))
    with pytest.raises(SystemExit) as e:
        ppo_vs_trpo.main(["--pool", *map(str, paths), "--out", str(tmp_path / "pool")])
    assert e.value.code == 2 and "different pre-grasp sets" in capsys.readouterr().err
    pytest.importorskip("matplotlib")
    ppo_vs_trpo.plot(results, tmp_path / "p.png", "title")
    assert (tmp_path / "p.png").stat().st_size > 0
    for argv, message in ((["--budget-s", "0"], "--budget-s"), (["--trpo-preset", "nope"], "--trpo-preset"),
                          (["--trpo-max-kl", "-1"], "--trpo-max-kl"),
                          (["--object", "spoon"], "spoon")):
        with pytest.raises(SystemExit) as e:
            ppo_vs_trpo.main(argv + ["--out", str(tmp_path / "never")])
        assert e.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_ppo_vs_trpo_pairs_every_test_when_the_curves_line_up():
    import ppo_vs_trpo

    def learner(name, held):   # tests at 0, 100 and 200 training s, ``held`` the pre-grasps of each
        return {"learner": name, "curve": [{"train_s": 100.0 * k, "success_ids": h} for k, h in enumerate(held)]}
    seeds = [[learner("brax-ppo", [[], [0, 1, 2, 3], [0]]), learner("trpo", [[], [], [0, 1, 2, 3, 4, 5]])],
             [learner("brax-ppo", [[], [0, 1], [0, 1]]), learner("trpo", [[], [0], [0, 1, 2, 3]])]]
    by = ppo_vs_trpo.paired_by_test(seeds, np.arange(10))
    # held over both seeds, of 20: PPO 6 vs TRPO 1 at test 1, then 3 vs 10 at the end
    assert [p["difference_points"] for p in by] == [25.0, -35.0]
    assert [p["train_s"] for p in by] == [[[100.0, 100.0], [100.0, 100.0]], [[200.0, 200.0], [200.0, 200.0]]]
    assert [p["test"] for p in by] == [1, 2]
    assert by[-1] == {"test": 2, **ppo_vs_trpo.paired(seeds, np.arange(10))}   # the last is the end
    seeds[1][0]["curve"].pop(1)                                       # one curve shorter: the end only
    (end,) = ppo_vs_trpo.paired_by_test(seeds, np.arange(10))
    assert end["test"] == "last" and end["difference_points"] == -35.0


def test_verdict_calibration_scores_every_rule_on_known_truths(tmp_path, capsys):
    import verdict_calibration as vc

    rows = vc.main(["--tables", "40", "--pregrasps", "30", "--spreads", "0", "0.2", "--resamples", "200",
                    "--out", str(tmp_path / "c.json")])
    assert [(r["design"], r["spread"]) for r in rows] == [(d, s) for d in ("learned vs learned", "learned vs baseline")
                                                          for s in (0.0, 0.2)]
    assert all(0 <= r[rule] <= 1 for r in rows for rule in vc.RULES)
    wide = rows[1]   # two learned columns whose seeds spread by 20 points, no true difference
    assert wide["pooled McNemar"] > wide["random-effects t"]          # pooling seeds calls the spread a difference
    assert "| learned vs baseline | 3 | 30 | 20 |" in capsys.readouterr().out
    assert json.loads((tmp_path / "c.json").read_text())["rows"] == rows
    strong = vc.main(["--tables", "20", "--pregrasps", "60", "--spreads", "0", "--effect", "0.4"])
    assert all(r["random-effects t"] >= 0.9 for r in strong)           # a 40-point difference is found
    for argv in (["--seeds", "1"], ["--pregrasps", "1"], ["--effect", "1.5"]):
        with pytest.raises(SystemExit) as e:
            vc.main(argv)
        assert e.value.code == 2


def test_adapter_throughput_table_compares_with_native():
    import adapter_throughput

    row = {"object": "drill", "batch": 4096, "mode": "steady", "steps_a_call": 20, "compile_s": 1.0}
    rows = [{**row, "variant": "native", "env_steps_per_s": 2.0e6},
            {**row, "variant": "adapter-vmap", "env_steps_per_s": 1.5e6},
            {**row, "mode": "episode", "variant": "adapter-brax", "env_steps_per_s": 1.0e6}]
    md = adapter_throughput.table(rows).splitlines()
    assert md[2].split("|")[7].strip() == "1.00x" and md[3].split("|")[7].strip() == "0.75x"
    assert md[4].split("|")[7].strip() == "-"       # no native row in that mode: no ratio


def test_learner_variant_names_build_their_configs():
    import learner_variants as lv

    base = lv.trpo.PRESETS["learner"]
    assert lv.parse_variant("learner") == (lv.BASE_ENVS, base)
    envs, c = lv.parse_variant("learner_vf3_e64")
    assert envs == 64 and c.vf_epochs == 3 and c.vf_lr == base.vf_lr and c.normalize_value_targets
    envs, c = lv.parse_variant("baselines_kl0.01")
    assert c.max_kl == 0.01 and not c.normalize_value_targets and c.vf_epochs == lv.trpo.PRESETS["baselines"].vf_epochs
    assert lv.parse_variant("rawfit")[1].vf_lr == lv.trpo.PRESETS["baselines"].vf_lr
    c = lv.parse_variant("learner_vf3_vlr3e-4")[1]
    assert (c.vf_epochs, c.vf_lr, c.normalize_value_targets) == (3, 3e-4, True)
    assert lv.parse_variant("baselines_g0.999")[1].gamma == 0.999 and base.gamma == 0.99
    for bad, message in (("vf0", "value epoch"), ("klx", "bad max_kl"), ("vlr0", "value learning rate"),
                         ("vlrfast", "value learning rate"), ("spoon", "unknown token"), ("g1.5", "bad gamma"),
                         ("g0.9x", "bad gamma")):
        with pytest.raises(ValueError, match=message):
            lv.parse_variant(bad)


def test_learner_variants_redraws_table_and_curves_from_a_record(tmp_path, capsys):
    import learner_variants as lv

    def variant(name, successes):
        return {"name": name, "num_envs": 4, "episode_length": 10, "history": {"success": successes},
                "curve": [{"iteration": 0, "env_steps": 0, "train_s": 0.0, "test_successes": 0, "test_n": 8,
                           "test_success": 0.0},
                          {"iteration": len(successes), "env_steps": 40 * len(successes), "train_s": 3.0,
                           "train_success": successes[-1], "explained_variance": 0.5, "test_successes": 3,
                           "test_n": 8, "test_success": 0.375}]}

    record = {"device": "cpu:cpu", "args": {"objects": ["drill"], "preset": "tiny", "contacts": True, "noise": False},
              "variants": [variant("a", [0.25, 0.5]), variant("b", [0.0, 0.25, 0.75])]}
    assert lv.train_curve(record["variants"][1]) == ([40, 80, 120], [0.0, 25.0, 75.0])
    src = tmp_path / "lv.json"
    src.write_text(json.dumps(record))
    out = tmp_path / "redrawn"
    lv.main(["--plot-from", str(src), "--out", str(out)])
    rows = [r for r in (out / "table.md").read_text().splitlines() if r.startswith("| a ") or r.startswith("| b ")]
    assert len(rows) == 4 and "37.5 %" in rows[1] and "(3/8)" in rows[3]
    assert (out / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit) as e:
        lv.main(["--plot-from", str(tmp_path / "missing.json"), "--out", str(out)])
    assert e.value.code == 2 and "cannot read" in capsys.readouterr().err


def test_learner_variants_paired_comparison_over_seeds():
    import learner_variants as lv

    def run(variant, seed, held):
        return {"name": f"{variant} (seed {seed})", "variant": variant, "seed": seed,
                "curve": [{"test_n": 6, "test_held_ids": [held]}]}

    # a holds pre-grasps {1, 2} and {1, 3}, b holds {1} and {4}: a only 1 + 2, b only 0 + 1 over 6 pre-grasps
    record = {"variants": [run("a", 0, [1, 2]), run("b", 0, [1]), run("a", 1, [1, 3]), run("b", 1, [4]),
                           run("c", 0, [])]}
    c = lv.paired(record, "a", "b")
    assert c["seeds"] == [0, 1] and (c["a_only"], c["b_only"]) == (3, 1)
    assert abs(c["diff"] - 100 * (4 - 2) / 12) < 1e-9 and c["ci95"][0] <= c["diff"] <= c["ci95"][1]
    assert abs(c["mcnemar_p"] - 0.625) < 1e-12          # exact two-sided binomial, 3 of 4 discordant pairs
    assert c["test"] == "random-effects t" and 0 < c["p"] <= 1 and c["df"] > 0   # the verdict's test: 2 seeds
    assert lv.paired(record, "a", "b")["p"] == c["p"]
    assert lv.paired(record, "c", "b")["seeds"] == [0]
    with pytest.raises(ValueError, match="no seed"):
        lv.paired(record, "a", "missing")
