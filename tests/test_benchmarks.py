"""The benchmark scripts run end to end at a tiny size on CPU (smoke tests: no timing assertions)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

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
