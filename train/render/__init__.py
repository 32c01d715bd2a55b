"""``python -m train.render``: a video of one grasp episode, policy steps and drop test, with the link forces drawn.

The library, by job: `gl` (offscreen OpenGL backend), `policy` (checkpoint loading), `replay` (the recorded MJX
episode, through `train.acting.generate_unroll`), `drop_c` (the drop test re-simulated in C MuJoCo), `draw`
(frames, arrows, captions, video files); the command is `cli` (``python -m train.render``, through __main__),
which this package does not import. What each step does, the frame count, the arrows and the OpenGL setup:
docs/render.md.

    python -m train.render --checkpoint runs/drill-C --object drill --pregrasp 3 --out drill.mp4
    python -m train.render --policy ct --object donut --pregrasp 0 --preset tiny --out ct.gif   # no checkpoint
"""

from train.render.draw import (LINK_COLOURS, MAX_FRAMES, PHASE_COLOURS, expected_frames, frame_indices,
                               render_frames, write_video)
from train.render.drop_c import c_link_forces, simulate_drop
from train.render.gl import GL_BACKENDS, ensure_gl, gl_backend, gl_works
from train.render.policy import checkpoint_path, load_policy
from train.render.replay import drop_stash, make_rollout, policy_frames

__all__ = ["GL_BACKENDS", "LINK_COLOURS", "MAX_FRAMES", "PHASE_COLOURS", "c_link_forces", "checkpoint_path",
           "drop_stash", "ensure_gl", "expected_frames", "frame_indices", "gl_backend", "gl_works", "load_policy",
           "make_rollout", "policy_frames", "render_frames", "simulate_drop", "write_video"]
