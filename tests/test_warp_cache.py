"""benchmarks/warp_kernel_cache.py: the kernel cache built off the GPU is the one warp's CUDA load reads.

Pinned on one tiny kernel (not MuJoCo Warp's, which take minutes): a CPU launch is recorded at the block size the
same launch has on CUDA (the block size is part of the module hash), through ``wp.launch`` and
``wp.launch_tiled``; the NVRTC sm_90 build lands on the folder and file warp's own lookup gives for an sm_90
device, a cubin under the lent machines' driver (older than warp's NVRTC) and PTX under a newer one. Plus the
builder's exit 2 on bad input.
"""

import sys
from pathlib import Path

import pytest

from mjx_grasp import backend

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import warp_kernel_cache as wkc  # noqa: E402

if not backend.warp_available():
    pytest.skip("warp-lang is not installed (pip install -e '.[warp]')", allow_module_level=True)

import warp as wp  # noqa: E402

wp.config.quiet = True
wp.init()
if 90 not in wp._src.context.runtime.nvrtc_supported_archs:
    pytest.skip("this warp has no NVRTC for sm_90", allow_module_level=True)


@wp.kernel
def _scale(x: wp.array(dtype=float)):
    i = wp.tid()
    x[i] = 2.0 * x[i]


@wp.kernel
def _tile_sum(x: wp.array(dtype=float), out: wp.array(dtype=float)):
    t = wp.tile_load(x, shape=8)
    wp.tile_store(out, wp.tile_sum(t))


@pytest.mark.parametrize("bad", [["--objects", "sofa"], ["--objects", "drill", "drill"], ["--formats", "elf"]])
def test_bad_input_exits_2_with_one_line(bad, capsys):
    with pytest.raises(SystemExit) as e:
        wkc.main(bad)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("warp_kernel_cache: ") and "\n" not in err, err


def test_recorded_block_size_and_lookup_match_the_build(tmp_path):
    x = wp.zeros(8, dtype=float, device="cpu")
    out = wp.zeros(1, dtype=float, device="cpu")
    with wkc.LoadRecorder() as rec:
        wp.launch(_scale, dim=8, inputs=[x], device="cpu", block_dim=64)
        wp.launch_tiled(_tile_sum, dim=1, inputs=[x, out], device="cpu", block_dim=32)
        wp.launch(_scale, dim=8, inputs=[x], device="cpu")
    module = _scale.module
    assert _tile_sum.module is module
    # CPU launches ran at block size 1; recorded: what CUDA would load (default 256).
    assert rec.loads[module] == {64, 32, 256} and rec.unpaired == 0
    assert module.get_module_identifier(64) != module.get_module_identifier(1)
    for fmt, driver in (("cubin", wkc.GPU_DRIVER), ("ptx", wp._src.context.runtime.toolkit_version)):
        folder = wkc.compile_variant(module, 64, 90, fmt, tmp_path)
        looked_folder, looked_file = wkc.gpu_lookup(module, 64, 90, driver)
        assert folder.name == looked_folder and looked_file == f"{looked_folder}.sm90.{fmt}"
        assert (folder / looked_file).is_file() and (folder / f"{looked_folder}.meta").is_file()
    assert (folder / looked_file).read_text(errors="ignore").lstrip().startswith("//")  # PTX text
