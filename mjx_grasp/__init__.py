"""mjx-grasp: BarrettHand grasp acquisition from contact forces in batched MuJoCo MJX.

Public interface (SPEC S10): ``OBJECTS``, ``make_env``, and the modules ``objects``, ``pregrasps``,
``hand``, ``scene``, ``contacts``, ``reward``, ``noise``, ``env``.
"""

from mjx_grasp.objects import OBJECTS
from mjx_grasp import pregrasps
from mjx_grasp.env import EnvConfig, GraspEnv, PRESETS, make_config, make_env

__all__ = ["OBJECTS", "EnvConfig", "GraspEnv", "PRESETS", "make_config", "make_env", "pregrasps"]
