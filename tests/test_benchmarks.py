"""The benchmark scripts run end to end at a tiny size on CPU (smoke tests: no timing assertions)."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import throughput  # noqa: E402
import train_speed  # noqa: E402


@pytest.mark.slow
def test_throughput_tiny(tmp_path, capsys):
    out = tmp_path / "t.json"
    rows = throughput.main(["--tiny", "--objects", "donut", "--out", str(out)])
    engines = {r["engine"] for r in rows}
    assert "mjx" in engines and any(e.startswith("c-rollout") for e in engines)
    assert all(r["env_steps_per_s"] > 0 and r["physics_steps_per_s"] == pytest.approx(5 * r["env_steps_per_s"])
               for r in rows)
    saved = json.loads(out.read_text())
    assert saved["rows"] and "device:" in saved["header"]
    assert "| engine | object | batch |" in capsys.readouterr().out


@pytest.mark.slow
def test_train_speed_tiny(tmp_path):
    result = train_speed.main(["--tiny", "--out", str(tmp_path / "s.json")])
    assert set(result["parts_s"]) == {"rollout", "prepare", "policy_update (grad+CG+line search)", "value_fit"}
    assert all(t > 0 for t in result["parts_s"].values()) and result["iteration_s"] > 0
