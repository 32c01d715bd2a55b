"""mjx-grasp: BarrettHand grasp acquisition from contact forces in batched MuJoCo MJX.

Public interface (docs/paper.md, "Public interface"): ``OBJECTS``, ``make_env``, and the modules ``objects``,
``pregrasps``, ``hand``, ``scene``, ``contacts``, ``reward``, ``noise``, ``env``. Asset generation lives in
``mjx_grasp.gen``, which none of these import.

The package's names load on first use (PEP 562), so that ``from mjx_grasp import io`` (the learner's checkpoint
writer) and ``from mjx_grasp import acting`` (its rollout helper) load neither MuJoCo nor MJX.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "OBJECTS": "mjx_grasp.objects",
    "EnvConfig": "mjx_grasp.env",
    "GraspEnv": "mjx_grasp.env",
    "PRESETS": "mjx_grasp.env",
    "make_config": "mjx_grasp.env",
    "make_env": "mjx_grasp.env",
    "WARP_IMPORT_MESSAGES": "mjx_grasp.mjx_import",
    "SceneConfig": "mjx_grasp.scene",
    "RewardConfig": "mjx_grasp.reward",
    "WarpSizes": "mjx_grasp.backend",
}
_SUBMODULES = ("acting", "objects", "pregrasps", "hand", "scene", "contacts", "reward", "noise", "env", "backend",
               "baselines", "brax_env", "broadphase", "io", "math", "paper", "gen")

__all__ = ["OBJECTS", "EnvConfig", "GraspEnv", "PRESETS", "RewardConfig", "SceneConfig", "WARP_IMPORT_MESSAGES",
           "WarpSizes", "make_config", "make_env", "pregrasps"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"mjx_grasp.{name}")
    else:
        raise AttributeError(f"module 'mjx_grasp' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBMODULES))
