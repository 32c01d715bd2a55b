"""Import structure: the env side loads stored assets without generation code, and the project's modules import
each other in one direction (no cycle; the runtime never imports the learner, the learner core no env or CLI).

The import graph is read from the source with `ast`: every ``import`` anywhere in a module (functions included,
since a call runs them), except (a) under ``if __name__ == "__main__":`` (that code runs as the program
``__main__``, never when the module is imported) and (b) the named compatibility functions in
``COMPAT_REEXPORTS``, which forward an old public name to the generation package on first call.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("mjx_grasp", "train")
MESH_LIBRARIES = ("trimesh", "scipy", "coacd")
# module -> functions that only forward to mjx_grasp.gen (kept so that train/, the README and notebooks keep working)
COMPAT_REEXPORTS = {"mjx_grasp.objects": {"from_mesh"}, "mjx_grasp.pregrasps": {"generate", "handmade"}}
LEARNER_CORE = ("train.trpo", "train.trpo.algorithm", "train.trpo.config", "train.trpo.loop", "train.networks",
                "train.normalize", "train.cg")
# The env side's modules the learner may reach (jax / flax / stdlib only): its checkpoint writer and its rollout.
LEARNER_MAY_USE = {"mjx_grasp", "mjx_grasp.io", "mjx_grasp.acting"}


def _run(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300,
                         env={"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


# Records every `import` statement executed by a module of ours that names a mesh library, cached or not
# (builtins.__import__ runs for each statement; sys.modules alone cannot tell who imported what).
_SPY = f"""
import builtins, json, sys
_real, _ours = builtins.__import__, []
def _spy(name, globals=None, locals=None, fromlist=(), level=0):
    who = (globals or {{}}).get("__name__", "")
    if level == 0 and who.split(".")[0] == "mjx_grasp" and name.split(".")[0] in {MESH_LIBRARIES!r}:
        _ours.append([who, name])
    return _real(name, globals, locals, fromlist, level)
builtins.__import__ = _spy
"""

_LOAD = """
o = objects.load("drill"); p = pregrasps.load("drill")
o.rest_height, objects.mjcf(o), p.object_pose_in_hand(), p.split("test")
"""


@pytest.fixture(scope="module")
def env_side_then_generator() -> dict:
    """One interpreter (MJX's imports cost ~10 s each): `import mjx_grasp.env`, load the drill's object and
    pre-grasps, compile its scene, record; then call the compatibility function ``pregrasps.handmade``, record."""
    return _run(_SPY + "import mjx_grasp.env\nfrom mjx_grasp import objects, pregrasps, scene\n" + _LOAD
                + "scene.build(o)\n"
                + "env_side = {'ours': list(_ours), 'gen': sorted(m for m in sys.modules if m.startswith("
                  "'mjx_grasp.gen')), 'coacd': 'coacd' in sys.modules}\n"
                + "h = pregrasps.handmade(o)\n"
                + "print(json.dumps({'env_side': env_side, 'after': 'mjx_grasp.gen.pregrasp_generator' in "
                  "sys.modules, 'n': len(h)}))")


def test_env_loads_stored_assets_without_generation_code(env_side_then_generator):
    """`import mjx_grasp.env`, load the drill's object and pre-grasps, compile its scene: no module of ours
    imports trimesh, scipy or CoACD, and nothing of mjx_grasp.gen is loaded. (mujoco.mjx itself imports trimesh
    and scipy, for its mesh preprocessing, so sys.modules has them here whatever this project does.)"""
    assert env_side_then_generator["env_side"] == {"ours": [], "gen": [], "coacd": False}


def test_asset_loaders_import_no_mesh_library():
    """The asset modules alone (the package's __init__, which brings in MJX, left out): loading the stored
    object and pre-grasps leaves trimesh, scipy, CoACD and mjx_grasp.gen out of sys.modules altogether."""
    got = _run("import json, sys, types\n"
               f"pkg = types.ModuleType('mjx_grasp'); pkg.__path__ = [{str(REPO / 'mjx_grasp')!r}]\n"
               "sys.modules['mjx_grasp'] = pkg\n"
               "from mjx_grasp import objects, pregrasps\n" + _LOAD
               + f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {MESH_LIBRARIES!r} "
                 "or m.startswith('mjx_grasp.gen'))))")
    assert got == []


def test_generation_code_is_reached_through_the_old_names(env_side_then_generator):
    """The compatibility functions do reach the generator (and so load trimesh only when called): not loaded
    before ``pregrasps.handmade`` (the env-side record above), loaded by it."""
    got = env_side_then_generator
    assert got["env_side"]["gen"] == [] and got["after"] and got["n"] == 10


def test_compat_functions_keep_the_generator_signatures():
    import inspect

    from mjx_grasp import objects, pregrasps
    from mjx_grasp.gen import mesh_import, pregrasp_generator

    assert inspect.signature(objects.from_mesh) == inspect.signature(mesh_import.from_mesh)
    assert inspect.signature(pregrasps.handmade) == inspect.signature(pregrasp_generator.handmade)
    gen = inspect.signature(pregrasp_generator.generate).parameters
    assert list(inspect.signature(pregrasps.generate).parameters) == list(gen)


# ----------------------------------------------------------------------------------------------------------------
# The import graph
# ----------------------------------------------------------------------------------------------------------------


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _is_main_block(node: ast.AST) -> bool:
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Compare)
            and isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__"
            and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in node.test.comparators))


def _imports(module: str, include_main: bool = False, include_compat: bool = False) -> set[str]:
    """Project modules that ``module`` imports (a ``from package import name`` names the submodule if it is one)."""
    tree = ast.parse(MODULES[module].read_text())
    skip = COMPAT_REEXPORTS.get(module, set()) if not include_compat else set()
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES else node.module
                       for a in node.names]
        else:
            targets = []
        for t in targets:
            while t and t not in MODULES:                 # `import a.b.c` of a non-module c: its package
                t = t.rpartition(".")[0]
            if t and t != module:
                found.add(t)
        for child in ast.iter_child_nodes(node):
            if not include_main and _is_main_block(child) and node is tree:
                continue
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) and node is tree and child.name in skip:
                continue
            visit(child)

    visit(tree)
    return found


def _cycle(nodes: list[str]) -> list[str] | None:
    """One import cycle among ``nodes`` (as a path a -> ... -> a), or None."""
    graph = {m: sorted(_imports(m) & set(nodes)) for m in nodes}
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in graph[m]:
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (c := dfs(n)):
                return c
        state[m] = 2
        stack.pop()
        return None

    for m in nodes:
        if m not in state and (c := dfs(m)):
            return c
    return None


def test_graph_reads_imports():
    """The walker itself: known edges are found, __main__ blocks and compatibility functions are skipped."""
    assert {"mjx_grasp.objects", "mjx_grasp.pregrasps", "mjx_grasp.scene", "mjx_grasp.math"} <= _imports(
        "mjx_grasp.env")
    assert "mjx_grasp.gen.objects_cli" not in _imports("mjx_grasp.objects")
    assert "mjx_grasp.gen.objects_cli" in _imports("mjx_grasp.objects", include_main=True)
    assert "mjx_grasp.gen.mesh_import" in _imports("mjx_grasp.objects", include_compat=True)
    assert _cycle(["mjx_grasp.objects", "mjx_grasp.gen.mesh_import"]) is None
    assert "mjx_grasp.gen.scene_check" in _imports("mjx_grasp.baselines")   # a function-level import counts


def test_env_side_import_graph_is_acyclic():
    env_side = [m for m in MODULES if m.split(".")[0] == "mjx_grasp"]
    assert len(env_side) > 20
    assert _cycle(env_side) is None, f"import cycle: {' -> '.join(_cycle(env_side))}"


def test_runtime_imports_no_generation_code_and_no_learner():
    """Runtime modules reach mjx_grasp.gen only through COMPAT_REEXPORTS or a __main__ shim; mjx_grasp never
    imports train; a command-line module (``*_cli``) is imported by nothing but a __main__ block."""
    runtime = [m for m in MODULES if m.split(".")[0] == "mjx_grasp" and not m.startswith("mjx_grasp.gen")
               and not m.endswith("_cli") and m != "mjx_grasp.baselines"]
    for m in runtime:
        assert not {t for t in _imports(m) if t.startswith("mjx_grasp.gen")}, m
    for m in MODULES:
        if m.split(".")[0] == "mjx_grasp":
            assert not {t for t in _imports(m, include_main=True, include_compat=True) if t.startswith("train")}, m
        clis = {t for t in _imports(m) if t.endswith("_cli")}
        assert not clis or m.endswith(("_cli", ".__main__")), f"{m} imports the command line {clis}"


def test_whole_import_graph_is_acyclic_and_learner_core_is_clean():
    """train and mjx_grasp together have no cycle, and the learner's core imports neither mjx_grasp nor the CLI
    (anywhere, __main__ blocks included: `python -m train.trpo` should be a command module of its own)."""
    nodes = list(MODULES)
    assert _cycle(nodes) is None, f"import cycle: {' -> '.join(_cycle(nodes))}"
    for m in LEARNER_CORE:
        bad = {t for t in _imports(m, include_main=True) if t.split(".")[0] == "mjx_grasp" or t == "train.cli"}
        assert not bad, f"{m} imports {sorted(bad)}"


def test_learner_reaches_only_the_stdlib_and_jax_modules_of_mjx_grasp():
    """Everything the learner core imports, transitively (train.acting, checkpoint, ... included), reaches of
    mjx_grasp only LEARNER_MAY_USE, and those import no other module of ours (so no MuJoCo, no env)."""
    seen, todo = set(), list(LEARNER_CORE)
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += sorted(_imports(m, include_main=True))
    reached = {m for m in seen if m.split(".")[0] == "mjx_grasp"}
    assert reached <= LEARNER_MAY_USE, sorted(reached - LEARNER_MAY_USE)
    assert "mjx_grasp.acting" in reached                      # the learner's rollout is the env side's helper
    for m in LEARNER_MAY_USE - {"mjx_grasp"}:
        assert _imports(m, include_main=True) <= {"mjx_grasp"}, m
