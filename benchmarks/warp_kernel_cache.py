"""Build MuJoCo Warp's CUDA kernel cache on this CPU machine (no GPU, no driver) for the lent sm_90 GPU.

    python benchmarks/warp_kernel_cache.py                       # all five objects -> .warp_kcache/
    python benchmarks/warp_kernel_cache.py --objects drill --formats cubin --out /tmp/kc

How: every object's warp env (reset, then a two-step episode whose last step runs the drop test, contact forces
on) runs on warp's CPU device while warp's launch and module-load functions are wrapped, recording each module
and the block size that launch would have on CUDA (warp runs CPU launches at block size 1, and the block size
is part of a module's hash). Each recorded (module, block size) is then compiled by NVRTC for sm_90, as a
cubin and as PTX, under the name and folder warp's CUDA load looks up (``Module._compile``, the step
``Module.load`` runs on a cache miss). A simulated sm_90 device (driver 13.0, as on the lent machines) then asks
warp's own lookup (``Module._get_compile_output_name`` / ``_get_compile_arch``) where it would read each
module, and every answer must exist. Output: ``OUT/kcache.tar.xz`` (members ``<warp version>/wp_*/...``, to
unpack into ``$WARP_CACHE_PATH``; benchmarks/gpu_warp.sh does) and ``OUT/MANIFEST.json``. Call chain, proofs
and what only a GPU can confirm: docs/physics.md, "Warp's kernel cache, built off the GPU".
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tarfile
import tempfile
import threading
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORMATS = ("cubin", "ptx")
# The lent machines' driver (580.x) reports CUDA 13.0 (device KINDS notes); warp 1.20.1 ships NVRTC 13.4, so
# warp's automatic choice there is a cubin (PTX only when the driver is at least as new as NVRTC).
GPU_DRIVER = (13, 0)


def parse_args(argv: list[str] | None):
    from mjx_grasp import objects as objects_lib
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["all"], help=f"objects, or 'all' ({' '.join(objects_lib.OBJECTS)})")
    p.add_argument("--out", default=str(ROOT / ".warp_kcache"), help="output folder (replaced only when complete)")
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability (H100 / H200: 90)")
    p.add_argument("--formats", nargs="+", default=list(FORMATS), help="cubin and/or ptx")
    p.add_argument("--batch", type=int, default=4, help="scenes in the recording run (kernels do not depend on it)")
    p.add_argument("--jobs", type=int, default=1, help="NVRTC compiles at once (threads)")
    p.add_argument("--seed-cpu-cache", default=os.path.expanduser("~/.cache/warp"),
                   help="copy this warp CPU cache first so the recording run need not recompile CPU kernels")
    a = p.parse_args(argv)
    a.objects = list(objects_lib.OBJECTS) if a.objects == ["all"] else a.objects

    def bad(msg: str):
        print(f"warp_kernel_cache: {msg}", file=sys.stderr)
        raise SystemExit(2)
    unknown = [o for o in a.objects if o not in objects_lib.OBJECTS]
    if unknown:
        bad(f"unknown object {unknown[0]!r}: expected 'all' or some of {' '.join(objects_lib.OBJECTS)}")
    if len(set(a.objects)) != len(a.objects):
        bad(f"objects listed twice: {' '.join(a.objects)}")
    if [f for f in a.formats if f not in FORMATS] or len(set(a.formats)) != len(a.formats):
        bad(f"--formats takes cubin and/or ptx once each, got {' '.join(a.formats)}")
    if a.batch < 1 or a.jobs < 1:
        bad("--batch and --jobs must be >= 1")
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        bad(f"--out {out} exists and is not a folder")
    return a


class LoadRecorder:
    """Wraps warp's ``_resolve_launch_block_dim`` and ``Module.load`` to record, for every module loaded on the CPU,
    the block size that load would have on a CUDA device.

    A launch resolves its block size and then loads the kernel's module (``launch``, ``Launch``, ``launch_tiled``,
    the JAX FFI's module preload): the resolve records the CUDA value with the two calling frames, and the next
    load from one of those frames takes it. A load with no such resolve (none in the env's step so far; counted
    as ``unpaired``) takes its explicit block size, or the module's default."""

    def __init__(self):
        import warp._src.context as ctx
        self.ctx = ctx
        self.loads: dict = {}      # Module -> set of CUDA block sizes
        self.unpaired = 0
        self._tls = threading.local()
        self._orig_resolve = ctx._resolve_launch_block_dim
        self._orig_load = ctx.Module.load
        self._patched: list = []

    def _cuda_block_dim(self, block_dim):
        # warp's CUDA resolution (context._resolve_launch_block_dim, device not CPU): None or <= 0 -> 256.
        if isinstance(block_dim, self.ctx._ResolvedBlockDim):
            return None    # already resolved for the CPU: the CUDA value is lost (fallback at the load)
        return 256 if block_dim is None or block_dim <= 0 else int(block_dim)

    def __enter__(self):
        rec, orig_resolve, orig_load = self, self._orig_resolve, self._orig_load

        def resolve(device, block_dim, *args, **kwargs):
            out = orig_resolve(device, block_dim, *args, **kwargs)
            if device.is_cpu:
                f1 = sys._getframe(1)
                pending = getattr(rec._tls, "pending", None)
                # launch_tiled resolves, then calls launch with the CPU value (1), which resolves again: keep the
                # outer request (its frame is still on the stack) and let the inner frames take it too.
                if pending is not None and block_dim == pending[2] and _has_ancestor(f1, pending[0][0]):
                    rec._tls.pending = ((*pending[0], f1, f1.f_back), pending[1], pending[2])
                else:
                    rec._tls.pending = ((f1, f1.f_back), rec._cuda_block_dim(block_dim), out)
            return out

        def load(module, device, block_dim=None, *args, **kwargs):
            dev = rec.ctx.runtime.get_device(device)
            if dev.is_cpu:
                pending = getattr(rec._tls, "pending", None)
                rec._tls.pending = None
                caller = sys._getframe(1)
                cuda = None
                if pending is not None and any(caller is f for f in pending[0]):
                    cuda = pending[1]
                else:
                    rec.unpaired += 1
                    cuda = block_dim if block_dim not in (None, 1) else None
                if cuda is None:
                    cuda = int(module.options["block_dim"])
                rec.loads.setdefault(module, set()).add(cuda)
            return orig_load(module, device, block_dim, *args, **kwargs)

        # Every module that imported the resolver by name (warp's JAX FFI does) gets the wrapper too.
        for name, mod in list(sys.modules.items()):
            if mod is not None and getattr(mod, "_resolve_launch_block_dim", None) is orig_resolve:
                self._patched.append(mod)
                mod._resolve_launch_block_dim = resolve
        self.ctx.Module.load = load
        return self

    def __exit__(self, *exc):
        for mod in self._patched:
            mod._resolve_launch_block_dim = self._orig_resolve
        self.ctx.Module.load = self._orig_load
        return False


def _has_ancestor(frame, target, depth: int = 8) -> bool:
    """Whether ``target`` is ``frame`` or one of its ``depth`` nearest callers."""
    for _ in range(depth):
        if frame is None:
            return False
        if frame is target:
            return True
        frame = frame.f_back
    return False


def record_object(name: str, batch: int) -> None:
    """Run one object's warp env on the CPU: reset, then two control steps (the second runs the drop test)."""
    import jax
    import jax.numpy as jnp
    from mjx_grasp import make_env
    env = make_env((name,), contacts=True, preset="tiny", num_envs=batch, impl="warp", episode_steps=2,
                   drop_duration=0.01)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    close = jnp.ones((env.num_envs, env.action_size), jnp.float32)
    for _ in range(2):
        state = step(state, close)
    if not bool(jnp.all(state.done == 1)):
        raise RuntimeError(f"{name}: the two-step episode did not reach its drop test")


def simulated_cuda_device(arch: int, driver: tuple[int, int]):
    """A warp ``Device`` as warp's init builds one for a CUDA GPU of compute capability ``arch`` under a driver of
    CUDA version ``driver``: only what the cache lookup reads (ordinal, arch, cubin support, driver/toolkit)."""
    import warp._src.context as ctx
    rt = ctx.runtime
    d = object.__new__(ctx.Device)
    d.runtime = types.SimpleNamespace(driver_version=driver, toolkit_version=rt.toolkit_version)
    d.alias, d.ordinal, d.arch = f"cuda:0 (simulated sm_{arch})", 0, arch
    d.is_cubin_supported = arch in rt.nvrtc_supported_archs
    return d


def gpu_lookup(module, block_dim: int, arch: int, driver: tuple[int, int]) -> tuple[str, str]:
    """``(folder, file)`` that ``Module.load`` reads on a CUDA device of ``arch`` under ``driver``: warp's own code
    (``get_module_identifier``, ``_get_compile_output_name``), with warp's default PTX arch as its init sets it
    when such a GPU is present (the lowest device arch >= 75 that NVRTC supports: ``arch``)."""
    import warp._src.context as ctx
    dev = simulated_cuda_device(arch, driver)
    saved = ctx.runtime.default_ptx_arch
    ctx.runtime.default_ptx_arch = arch
    try:
        return module.get_module_identifier(block_dim), module._get_compile_output_name(dev, block_dim=block_dim)
    finally:
        ctx.runtime.default_ptx_arch = saved


def compile_variant(module, block_dim: int, arch: int, fmt: str, cache: Path) -> Path:
    """NVRTC-compile ``module`` at ``block_dim`` for sm_``arch`` as ``fmt`` (cubin or ptx) into ``cache``, under the
    folder and file names warp's CUDA load uses (warp skips the compile when both binary and .meta exist)."""
    import warp
    opts = module.resolve_options(warp.config, block_dim=block_dim)
    folder = cache / module.get_module_identifier(block_dim)
    module._compile(None, folder, output_arch=arch, use_ptx=fmt == "ptx", options=opts)
    return folder


def main(argv: list[str] | None = None) -> dict:
    a = parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    build = Path(tempfile.mkdtemp(prefix="warp_kcache_build_"))
    os.environ["WARP_CACHE_PATH"] = str(build)   # before warp initialises
    try:
        return _build(a, build)
    finally:
        shutil.rmtree(build, ignore_errors=True)


def _build(a: argparse.Namespace, build: Path) -> dict:
    try:
        import warp
    except ImportError as e:
        print(f"warp_kernel_cache: needs warp-lang (pip install -e '.[warp]'): {e}", file=sys.stderr)
        raise SystemExit(2) from None
    warp.config.quiet = True
    warp.init()
    rt = warp._src.context.runtime
    if not rt.nvrtc_supported_archs or a.arch not in rt.nvrtc_supported_archs:
        print(f"warp_kernel_cache: warp's NVRTC cannot build sm_{a.arch} (supports {sorted(rt.nvrtc_supported_archs)})",
              file=sys.stderr)
        raise SystemExit(2)
    cpu_cache = Path(warp.config.kernel_cache_dir)      # the recording run's CPU kernels
    seed = Path(a.seed_cpu_cache) / warp.config.version
    if seed.is_dir() and cpu_cache.is_relative_to(build):   # (warp initialised earlier keeps its own cache)
        shutil.copytree(seed, cpu_cache, dirs_exist_ok=True)
    cache = build / "cuda" / warp.config.version         # the CUDA build, alone: what is packed

    t0 = time.perf_counter()
    per_object = {}
    with LoadRecorder() as rec:
        for name in a.objects:
            t = time.perf_counter()
            before = {m: set(s) for m, s in rec.loads.items()}
            record_object(name, a.batch)
            new = sum(len(s - before.get(m, set())) for m, s in rec.loads.items())
            per_object[name] = {"variants_added": new, "record_s": round(time.perf_counter() - t, 1)}
            print(f"recorded {name}: {new} new module variants ({per_object[name]['record_s']:.0f} s)", flush=True)
    record_s = time.perf_counter() - t0
    variants = sorted(((m, bd) for m, s in rec.loads.items() for bd in s), key=lambda x: (x[0].name, x[1]))

    # NVRTC for the GPU, into the names warp's CUDA load looks up.
    t1 = time.perf_counter()
    jobs = [(m, bd, f) for m, bd in variants for f in a.formats]

    def compile_one(job):
        compile_variant(job[0], job[1], a.arch, job[2], cache)
    if a.jobs > 1:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(a.jobs) as ex:
            list(ex.map(compile_one, jobs))
    else:
        for j in jobs:
            compile_one(j)
    compile_s = time.perf_counter() - t1

    # Where a sm_90 GPU would look, by warp's code, for each driver case: cubin (driver older than NVRTC, the lent
    # machines) and PTX (driver at least as new). Every answer must be a built file.
    cases = {"cubin": GPU_DRIVER, "ptx": rt.toolkit_version}
    members, rows, missing = [], [], []
    for m, bd in variants:
        folder = None
        for fmt in a.formats:
            folder, fname = gpu_lookup(m, bd, a.arch, cases[fmt])
            if not fname.endswith("." + fmt):
                missing.append(f"{folder}/{fname} (expected a .{fmt} for driver {cases[fmt]})")
            for f in (fname, f"{folder}.meta"):
                if not (cache / folder / f).is_file():
                    missing.append(f"{folder}/{f}")
                elif f not in {Path(x).name for x in members if Path(x).parent.name == folder}:
                    members.append(f"{folder}/{f}")
        size = sum((cache / x).stat().st_size for x in members if x.startswith(folder + "/"))
        rows.append({"module": m.name, "block_dim": bd, "folder": folder, "bytes": size})
    if missing:
        print(f"warp_kernel_cache: {len(missing)} looked-up files were not built, e.g. {missing[0]}", file=sys.stderr)
        raise SystemExit(1)

    # Pack, then replace OUT only once complete.
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}_new_", dir=out.parent))   # beside OUT: renamed into place
    tar_path = tmp / "kcache.tar.xz"
    with tarfile.open(tar_path, "w:xz", preset=9) as tar:
        for x in sorted(members):
            tar.add(cache / x, arcname=f"{warp.config.version}/{x}")
    from importlib import metadata

    import jax
    import mujoco
    manifest = {
        "warp": warp.config.version, "nvrtc": list(rt.toolkit_version), "arch": a.arch, "formats": a.formats,
        "objects": a.objects, "mujoco": mujoco.__version__, "mujoco_mjx": metadata.version("mujoco-mjx"),
        "jax_here": jax.__version__,
        "modules": len({r["module"] for r in rows}), "variants": len(rows), "files": len(members),
        "unpaired_loads": rec.unpaired, "bytes_uncompressed": sum((cache / x).stat().st_size for x in members),
        "bytes_xz": tar_path.stat().st_size, "record_s": round(record_s, 1), "compile_s": round(compile_s, 1),
        "machine": f"{platform.machine()} {os.cpu_count()}-core CPU, no GPU", "per_object": per_object,
        "variant_list": rows,
    }
    (tmp / "MANIFEST.json").write_text(json.dumps(manifest, indent=1) + "\n")
    (tmp / "MODULES").write_text(f"{len(members)} files, {len(rows)} module variants\n")
    old = out.with_name(out.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if out.exists():
        out.rename(old)
    tmp.rename(out)
    shutil.rmtree(old, ignore_errors=True)

    print(f"\n| module | block_dim | KiB ({'+'.join(a.formats)}, meta) |\n|---|---|---|")
    for r in rows:
        print(f"| {r['module']} | {r['block_dim']} | {r['bytes'] / 1024:.0f} |")
    print(f"\n{manifest['variants']} module variants ({manifest['modules']} modules) of {' '.join(a.objects)}, "
          f"sm_{a.arch} {'+'.join(a.formats)}: {manifest['bytes_uncompressed'] / 2**20:.1f} MiB, "
          f"{manifest['bytes_xz'] / 2**20:.1f} MiB as {out / 'kcache.tar.xz'}; recording {record_s:.0f} s, "
          f"NVRTC {compile_s:.0f} s on {manifest['machine']}; unpaired loads {rec.unpaired}")
    return manifest


if __name__ == "__main__":
    main()
