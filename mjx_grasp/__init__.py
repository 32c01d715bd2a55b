"""mjx-grasp: BarrettHand grasp acquisition from contact forces in batched MuJoCo MJX.

Public interface (SPEC S10): ``OBJECTS``, ``make_env``, and the modules ``objects``, ``pregrasps``,
``hand``, ``scene``, ``contacts``, ``reward``, ``noise``, ``env``.
"""

import contextlib as _contextlib
import io as _io
import logging as _logging
import sys as _sys

# mujoco.mjx tries its optional NVIDIA Warp backend on import and prints "Failed to import warp: ..." and
# "Failed to import mujoco_warp: ..." to stdout when it is not installed; nothing here uses that backend. Only
# those lines are held back (logged at DEBUG, as WARP_IMPORT_MESSAGES): any other output of the import is passed
# on, and an error raised by it propagates as usual.
_WARP_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")
WARP_IMPORT_MESSAGES: list[str] = []


def _import_mjx_quietly() -> None:
    buf = _io.StringIO()
    try:
        with _contextlib.redirect_stdout(buf):
            import mujoco.mjx  # noqa: F401
    finally:
        for line in buf.getvalue().splitlines(keepends=True):
            if line.startswith(_WARP_LINES):
                WARP_IMPORT_MESSAGES.append(line.rstrip("\n"))
                _logging.getLogger(__name__).debug("mujoco.mjx: %s", line.rstrip("\n"))
            else:
                _sys.stdout.write(line)


if "mujoco.mjx" not in _sys.modules:
    _import_mjx_quietly()

from mjx_grasp.objects import OBJECTS  # noqa: E402
from mjx_grasp import pregrasps  # noqa: E402
from mjx_grasp.env import EnvConfig, GraspEnv, PRESETS, make_config, make_env  # noqa: E402

__all__ = ["OBJECTS", "EnvConfig", "GraspEnv", "PRESETS", "make_config", "make_env", "pregrasps"]
