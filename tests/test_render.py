"""train.render on CPU: a GIF (and an MP4 where imageio-ffmpeg is installed) with the expected frame count.

Rendering needs an offscreen OpenGL backend, chosen before mujoco is imported, so the renders run in a
subprocess (one for both) with MUJOCO_GL set to the backend found by `render.gl_backend` (Mesa's EGL or OSMesa
on CPU; docs/render.md, "Offscreen OpenGL", has the install line). The policy test renders a checkpoint written
here without training (a freshly initialised policy): loading, the MJX rollout, the C MuJoCo drop test and the
arrows are the same for any weights.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from train import render

REPO = Path(__file__).resolve().parents[1]
# subprocess after jax started its threads here (fixture below): fork is followed by exec at once, so harmless.
pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
TINY_T, TINY_DROP = 8, 10  # mjx_grasp.env PRESETS["tiny"]: 8 policy steps, drop test 2 x 0.1 s / 10 ms


@pytest.fixture(scope="module")
def gl() -> str:
    backend = os.environ.get("MUJOCO_GL") or render.gl_backend()
    if backend is None or not render.gl_works(backend):
        why = ("no offscreen OpenGL backend can be initialised (tried MUJOCO_GL=egl and osmesa); on a CPU "
               "machine: apt-get install -y libegl-mesa0 libosmesa6")
        if os.environ.get("CI"):  # .ci/run installs Mesa: in CI a missing backend is a failure, not a skip
            pytest.fail(why)
        pytest.skip(why)
    return backend


def _render(gl: str, *runs: list[str]) -> list[dict]:
    """`python -m train.render` once for each argument list, all in one fresh interpreter (the module run as
    `-m` runs it, by runpy: ~10 s of imports once instead of once a render); each run's info JSON."""
    env = dict(os.environ, MUJOCO_GL=gl, PYOPENGL_PLATFORM=gl)
    code = ("import runpy, sys\n"
            f"for argv in {[list(r) for r in runs]!r}:\n"
            "    sys.argv = ['train.render', *argv]\n"
            "    runpy.run_module('train.render', run_name='__main__', alter_sys=True)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, f"python -m train.render {runs} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    infos = []
    for args in runs:
        out = Path(args[args.index("--out") + 1])
        infos.append(json.loads(out.with_name(out.name + ".json").read_text()))
    return infos


def _gif_frames(path: Path) -> list[np.ndarray]:
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


def test_frame_count_rule():
    assert render.expected_frames(TINY_T, TINY_DROP) == 1 + TINY_T + 2 * TINY_DROP == 29
    assert render.expected_frames(TINY_T, TINY_DROP, stride=2) == 15       # 0, 2, ..., 28
    assert render.expected_frames(TINY_T, TINY_DROP, stride=4) == 8        # 0, 4, ..., 28
    assert render.expected_frames(TINY_T, TINY_DROP, stride=5) == 7        # 0, 5, ..., 25 and the last, 28
    assert render.expected_frames(1000, 50) == 1101


def _mp4_frames(path: Path) -> list[np.ndarray]:
    import imageio.v2 as imageio

    with imageio.get_reader(path) as r:
        return [np.asarray(f) for f in r]


@pytest.fixture(scope="module")
def fresh_checkpoint(tmp_path_factory) -> Path:
    """A train.cli-style run folder holding an untrained 44-D policy (no env, no training needed)."""
    from train import checkpoint as ckpt
    from train import trpo

    run_dir = tmp_path_factory.mktemp("run")
    shape = SimpleNamespace(num_envs=2, observation_size=44, action_size=4, episode_length=TINY_T)
    config = trpo.TRPOConfig()
    state = trpo.init_state(shape, config, num_runs=2, seed=3)
    ckpt.save(run_dir / "checkpoints", 0, state, trpo._meta(shape, config, 2, 3), {})
    (run_dir / "args.json").write_text(json.dumps({"objects": ["donut"], "contacts": True, "noise": False,
                                                   "preset": "tiny"}))
    return run_dir


MP4 = importlib.util.find_spec("imageio_ffmpeg") is not None


@pytest.fixture(scope="module")
def renders(gl, fresh_checkpoint, tmp_path_factory) -> dict:
    """The two renders of this module, in one interpreter: the CT policy without a checkpoint at every frame (an
    MP4 where imageio + imageio-ffmpeg are installed, pip install -e '.[render]' as CI, else a GIF), and the
    checkpoint's policy at stride 2 (a GIF)."""
    d = tmp_path_factory.mktemp("renders")
    ct, policy = d / ("ct.mp4" if MP4 else "ct.gif"), d / "policy.gif"
    size = ["--width", "160", "--height", "120"]
    infos = _render(gl, ["--policy", "ct", "--object", "donut", "--preset", "tiny", "--pregrasp", "0", *size,
                         "--out", str(ct)],
                    ["--checkpoint", str(fresh_checkpoint), "--run", "1", "--pregrasp", "2", "--stride", "2", *size,
                     "--out", str(policy)])
    return {"ct": (ct, infos[0]), "policy": (policy, infos[1])}


@pytest.mark.slow
def test_ct_video_has_every_frame(renders):
    """The CT policy without a checkpoint, every frame (the GIF writer is also pinned by the policy render)."""
    out, info = renders["ct"]
    frames = _mp4_frames(out) if MP4 else _gif_frames(out)
    assert len(frames) == info["frames"] == render.expected_frames(TINY_T, TINY_DROP) == 29
    assert frames[0].shape == (120, 160, 3)
    assert all(f.std() > 1 for f in frames)                      # not blank
    assert not np.array_equal(frames[1], frames[-1])              # the scene moves
    assert info["policy"] == "ct" and info["states"] == 29 and isinstance(info["env_success"], bool)
    assert 0.0 <= info["c_resim_drop_displacement_m"] < 10.0
    assert out.stat().st_size > 1000


@pytest.mark.slow
def test_policy_from_checkpoint_with_stride(renders):
    out, info = renders["policy"]
    assert len(_gif_frames(out)) == info["frames"] == render.expected_frames(TINY_T, TINY_DROP, stride=2) == 15
    assert info["policy"] == "trpo" and info["run"] == 1 and info["contacts"] and info["preset"] == "tiny"
    assert info["object"] == "donut" and info["pregrasp_index"].startswith("test #2")
