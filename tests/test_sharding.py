"""Data-parallel training (train/sharding.py): 1 device and 4 devices give the same training to float tolerance.

Several devices on a CPU need `XLA_FLAGS=--xla_force_host_platform_device_count=4` before jax is imported, and
conftest (like every other test module) has imported it already: the 4-device runs are one subprocess (this file
run as a script), which runs every selected case in one interpreter (a fresh one costs ~10 s of imports). The
1-device reference runs in the test process meanwhile, on its one CPU device (until 2026-12-17 it was a second
subprocess on a mesh of the first of 4 host devices: a 1-device program either way), so the two compile at once.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from train import cli, sharding, trpo
from train.toy_env import PointMassEnv

REPO = Path(__file__).resolve().parents[1]
DEVICES = 4
GRASP_TEST = "test_grasp_env_training_same_on_1_and_4_devices"


def _keep(state, history, compiles_before: int) -> dict[str, np.ndarray]:
    result = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
        result["state" + jax.tree_util.keystr(path)] = np.asarray(leaf)
    for name, v in history.items():
        result["history/" + name] = v
    # The learner state goes back replicated, so every later call hits the same compiled iteration: the run
    # adds one entry to the iteration's jit cache (counted from before it: a process may run several cases).
    result["compiles"] = np.asarray(trpo.run_iterations._cache_size() - compiles_before)
    return result


def _toy_case(mesh: jax.sharding.Mesh) -> dict[str, np.ndarray]:
    """Toy env, two runs of 8 envs: on 4 devices each run is split over two devices (its means are
    all-reduces) and the runs live on different devices. One compile of the iteration."""
    before = trpo.run_iterations._cache_size()
    env = PointMassEnv(num_envs=16, episode_length=8)
    state, history = trpo.train(env, trpo.TRPOConfig(), num_runs=2, seed=7, iterations=3, mesh=mesh)
    result = _keep(state, history, before)
    senv = sharding.shard_env(PointMassEnv(num_envs=16, episode_length=8), mesh)
    obs = jax.jit(senv.reset)(jax.random.PRNGKey(0)).obs  # [B, D], B / n rows a device
    result["reset_obs_shard_rows"] = np.asarray([s.data.shape[0] for s in obs.addressable_shards])
    if jax.device_count() == DEVICES:   # what only a 4-device process can tell
        result["auto_devices"] = np.asarray([sharding.auto_num_devices(16), sharding.auto_num_devices(6),
                                             sharding.auto_num_devices(8, groups=2)])
        for batch, runs in ((6, 1), (12, 3)):  # 6 envs over 4 devices; 3 runs of 4 envs over 4 devices (3 each)
            try:
                trpo.train(PointMassEnv(num_envs=batch), trpo.TRPOConfig(), num_runs=runs, iterations=1,
                           mesh=sharding.make_mesh(DEVICES))
            except ValueError as e:
                result[f"error_{batch}_{runs}"] = np.asarray(str(e))
    return result


def _grasp_case(mesh: jax.sharding.Mesh) -> dict[str, np.ndarray]:
    """The grasp env (MJX), tiny preset: one compile of the whole iteration, 20-60 s on this CPU."""
    import mjx_grasp

    before = trpo.run_iterations._cache_size()
    env = mjx_grasp.make_env(("donut",), preset="tiny", num_envs=4)
    state, history = trpo.train(env, trpo.TRPOConfig(), seed=0, iterations=2, mesh=mesh)
    return _keep(state, history, before)


CASES = {"toy": _toy_case, "grasp": _grasp_case}


@pytest.fixture(scope="module")
def four_devices(request, tmp_path_factory):
    """The selected cases on a mesh of 4 devices, in one subprocess started at once: ``wait() -> {case: dict}``."""
    names = ["toy"] + (["grasp"] if any(item.name == GRASP_TEST for item in request.session.items) else [])
    tmp = tmp_path_factory.mktemp("sharding")
    out, log = tmp / "four.npz", tmp / "four.log"
    env = dict(os.environ)
    env.update(
        XLA_FLAGS=f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={DEVICES}".strip(),
        JAX_PLATFORMS="cpu",
        PYTHONPATH=f"{REPO}{os.pathsep}{env.get('PYTHONPATH', '')}",
        # The tests' persistent compilation cache (conftest), so that reruns skip the compiles.
        JAX_COMPILATION_CACHE_DIR=str(REPO / ".jax_cache"),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1",
    )
    # its output to a file, not a pipe: nothing reads it while this process computes the reference
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, __file__, str(out), *names], env=env, cwd=REPO, stdout=f,
                                stderr=subprocess.STDOUT)
    results = {}

    def wait() -> dict[str, dict[str, np.ndarray]]:
        if not results:
            proc.wait(timeout=900)
            assert proc.returncode == 0, f"{DEVICES} devices:\n{log.read_text()[-4000:]}"
            flat = dict(np.load(out))
            for name in names:
                results[name] = {k.split("/", 1)[1]: v for k, v in flat.items() if k.split("/", 1)[0] == name}
        return results
    yield wait
    if proc.poll() is None:   # a test failed before waiting: do not leave the subprocess running
        proc.kill()
        proc.wait()


def _assert_close(one: dict, many: dict, prefix: str, tol: float) -> None:
    """Leafwise |a - b| <= tol * max(1, max |b|), as tests/test_trpo.py compares K runs with separate runs."""
    keys = sorted(k for k in one if k.startswith(prefix) and k != "compiles")
    assert keys and keys == sorted(k for k in many if k.startswith(prefix) and k != "compiles")
    for k in keys:
        a, b = np.asarray(many[k], np.float64), np.asarray(one[k], np.float64)
        scale = max(1.0, float(np.abs(b).max(initial=0.0)))
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale, err_msg=k)


# Measured: at most 3e-5 of a leaf's scale after three iterations (the batch means sum in another order on 4
# devices, and ten CG iterations amplify float32 round-off, as in tests/test_trpo.py); a mix-up of envs, keys
# or runs shows at order 1.
TOL = 1e-3


def test_toy_training_same_on_1_and_4_devices(four_devices):
    one = _toy_case(sharding.make_mesh(1))
    four = four_devices()["toy"]
    _assert_close(one, four, "state", TOL)
    _assert_close(one, four, "history/", TOL)
    # One compile on 4 devices; in this process at most one (an earlier test may have compiled the same program).
    assert int(four["compiles"]) == 1 and int(one["compiles"]) <= 1
    # Not vacuous: the runs took steps and differ from each other.
    assert four["history/accepted"].mean() > 0.5
    kernel = four["state.policy.mean[0].kernel"]
    assert not np.allclose(kernel[0], kernel[1], atol=1e-2)
    np.testing.assert_array_equal(four["reset_obs_shard_rows"], [4, 4, 4, 4])
    np.testing.assert_array_equal(one["reset_obs_shard_rows"], [16])
    np.testing.assert_array_equal(four["auto_devices"], [4, 1, 4])
    assert "not divisible by 4 devices" in str(four["error_6_1"])
    assert "3 runs x 4 envs do not split over 4 devices" in str(four["error_12_3"])


@pytest.mark.slow
def test_grasp_env_training_same_on_1_and_4_devices(four_devices):
    one = _grasp_case(sharding.make_mesh(1))
    four = four_devices()["grasp"]
    _assert_close(one, four, "state", TOL)
    _assert_close(one, four, "history/", TOL)
    assert int(four["compiles"]) == 1
    assert "history/success" in four and "history/env/reward/drop/last" in four


def test_bad_layouts_raise_clear_errors():
    with pytest.raises(ValueError, match="num_envs 6 .* not divisible by 4 devices"):
        sharding.check_layout(6, 4)
    with pytest.raises(ValueError, match="neither whole runs nor an equal part of one"):
        sharding.check_layout(12, 4, groups=3)
    with pytest.raises(ValueError, match="sub-batches .* divisible by 4 devices"):
        sharding.check_layout(8, 4, parts=4)  # 4 objects of 2 envs each
    with pytest.raises(ValueError, match="asked for 2 devices"):
        sharding.make_mesh(2, devices=[sharding.make_mesh(1).devices.flat[0]])
    sharding.check_layout(8, 1, groups=2)  # one device: any layout
    assert sharding.auto_num_devices(PointMassEnv().num_envs) == 1  # this process sees one CPU device


def test_place_puts_batch_leaves_on_the_mesh_axis():
    mesh = sharding.make_mesh(1)
    learner = {"theta": np.zeros((2, 5), np.float32), "iteration": np.int32(3)}
    env_state = {"obs": np.zeros((4, 7), np.float32), "t": np.int32(0), "rng": np.zeros(2, np.uint32)}
    learner, env_state = sharding.place(mesh, learner, env_state, batch=4)
    assert learner["theta"].sharding.spec == learner["iteration"].sharding.spec == sharding.P()
    assert env_state["obs"].sharding.spec == sharding.P("b")
    assert env_state["t"].sharding.spec == env_state["rng"].sharding.spec == sharding.P()  # shared by the batch


@pytest.mark.parametrize("argv, message", [
    (["--num-envs", "3", "--devices", "2"], "--devices 2: num_envs 3 (all runs' envs) is not divisible by 2"),
    (["--num-envs", "4", "--devices", "2"], "--devices 2: 2 devices asked for, 1 available"),
    (["--num-envs", "4", "--devices", "0"], "--devices 0: the number of devices must be >= 1"),
])
def test_cli_devices_flag_is_checked(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--objects", "donut", "--preset", "tiny", "--out", "/nonexistent/never-written"] + argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


if __name__ == "__main__":   # the 4-device subprocess of ``four_devices``: python tests/test_sharding.py OUT CASE...
    assert jax.device_count() == DEVICES, jax.devices()
    _out, *_names = sys.argv[1:]
    _mesh = sharding.make_mesh(DEVICES)
    np.savez(_out, **{f"{name}/{k}": v for name in _names for k, v in CASES[name](_mesh).items()})
