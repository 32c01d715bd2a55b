# Run HERE (not on the GPU machine): fetch the wheels the GPU image lacks into .whl/, and split warp-lang
# (150 MB, over one device call's 64 MiB) into parts under .warp_parts/ (both git-ignored).
#   bash benchmarks/gpu_wheels.sh            # small wheels + warp parts
# On the GPU machine, one call per part, back to back (a warm machine is given back after ~30 s idle; /tmp
# stays while it is warm, the carried tree does not):
#   carry [".whl", ".warp_parts/1"]:  bash benchmarks/gpu_warp.sh 1
#   carry [".warp_parts/2"]:          bash benchmarks/gpu_warp.sh 2
#   carry [".warp_parts/3"]:          bash benchmarks/gpu_warp.sh 3
#   carry [".warp_parts/4"]:          bash benchmarks/gpu_warp.sh 4 && bash benchmarks/gpu_session.sh warp
# warp's CPU compiler (bin/warp-clang.so, 69 MB) is dropped from the repacked wheel: the GPU runs NVRTC.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python}
dl() { $PY -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 --platform manylinux1_x86_64 --platform any -d "$@"; }
mkdir -p .whl
dl .whl mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0 trimesh brax==0.14.2 jaxopt ml-collections \
  tensorboardX tqdm glfw
rm -rf .warp_parts /tmp/warp_repack && mkdir -p /tmp/warp_repack .warp_parts
dl /tmp/warp_repack warp-lang==1.20.1
W=$(ls /tmp/warp_repack/warp_lang-*.whl)
# Repack without the CPU compiler, and with its RECORD line removed so pip's hash check still holds.
( cd /tmp/warp_repack && mkdir x && cd x && unzip -q "$W" && rm -f warp/bin/warp-clang.so \
  && rec=$(ls -d warp_lang-*.dist-info)/RECORD && grep -v "warp/bin/warp-clang.so" "$rec" > r && mv r "$rec" \
  && rm -rf warp/examples && grep -v "^warp/examples/" "$rec" > r && mv r "$rec" && rm "$W" \
  && zip -q -r -9 "../$(basename "$W")" . -x '.*' )
split -n 4 -d -a 1 "/tmp/warp_repack/$(basename "$W")" /tmp/warp_repack/part.
for i in 0 1 2 3; do mkdir -p .warp_parts/$((i + 1)); mv /tmp/warp_repack/part.$i .warp_parts/$((i + 1))/; done
basename "$W" > .warp_parts/4/NAME
sha256sum "/tmp/warp_repack/$(basename "$W")" | cut -d' ' -f1 > .warp_parts/4/SHA256
du -sh .whl .warp_parts/*
