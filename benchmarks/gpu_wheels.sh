# Run HERE (not on the GPU machine): fetch the wheels the GPU image lacks into .whl/, and split warp-lang
# (150 MB, over one device call's 64 MiB) into parts under .warp_parts/ (both git-ignored).
#   bash benchmarks/gpu_wheels.sh            # small wheels + warp parts
# warp-lang travels as its installed tree (without its CPU compiler bin/warp-clang.so, 69 MB, its examples and
# tests: the GPU runs NVRTC), tar + xz -9: about 80 MB, in two parts. On the GPU machine, one call per part, back
# to back (a warm machine is given back after ~30 s idle; /tmp stays while it is warm, the carried tree does not):
#   carry [".whl", ".warp_parts/1"]:               bash benchmarks/gpu_warp.sh 1 [&& a stage that needs no warp]
#   carry [".warp_parts/2", ".warp_kcache"]:       bash benchmarks/gpu_warp.sh 2 && bash benchmarks/gpu_session.sh warp
# .warp_kcache (MuJoCo Warp's kernels compiled for sm_90 HERE, so that the GPU does not spend ~160 s compiling them):
#   python benchmarks/warp_kernel_cache.py   (all five objects, cubin + PTX; git-ignored; docs/physics.md)
# Without it the chain runs as before and warp compiles on first use.
# (2026-12-17: the zip repack was 116 MB in four parts; xz of the tree halves the calls.)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python}
dl() { $PY -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 --platform manylinux1_x86_64 --platform any -d "$@"; }
mkdir -p .whl
dl .whl mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0 trimesh brax==0.14.2 jaxopt ml-collections \
  tensorboardX tqdm glfw
# Built under /tmp first; the old .warp_parts is replaced only once the new parts are complete.
rm -rf /tmp/warp_repack && mkdir -p /tmp/warp_repack/x /tmp/warp_repack/parts/1 /tmp/warp_repack/parts/2
dl /tmp/warp_repack warp-lang==1.20.1
W=$(ls /tmp/warp_repack/warp_lang-*.whl)
T=/tmp/warp_repack/warp_site.tar.xz
( cd /tmp/warp_repack/x && unzip -q "$W" && tar --exclude=warp/bin/warp-clang.so --exclude=warp/examples \
    --exclude=warp/tests -cf - warp warp_lang-*.dist-info | xz -9 -T0 > "$T" )
# Uneven halves: part 1 travels beside .whl (19 MB), part 2 beside the kernel cache (1.3 MB), each with the
# tracked tree (8 MB) under the 64 MiB a call carries (2026-12-18: even halves put call 1 over it).
head -c 34000000 "$T" > /tmp/warp_repack/part.0 && tail -c +34000001 "$T" > /tmp/warp_repack/part.1
mv /tmp/warp_repack/part.0 /tmp/warp_repack/parts/1/ && mv /tmp/warp_repack/part.1 /tmp/warp_repack/parts/2/
echo 2 > /tmp/warp_repack/parts/2/NPARTS
sha256sum "$T" | cut -d' ' -f1 > /tmp/warp_repack/parts/2/SHA256
rm -rf .warp_parts.old && { [ ! -d .warp_parts ] || mv .warp_parts .warp_parts.old; } \
  && mv /tmp/warp_repack/parts .warp_parts && rm -rf .warp_parts.old
du -sh .whl .warp_parts/*
