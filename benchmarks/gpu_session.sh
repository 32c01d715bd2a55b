# All GPU measurements of one session, in few device calls (device time is scarce):
#   bash benchmarks/gpu_session.sh speed       # issue 7: env throughput vs C rollout + physics ablations (~9 min)
#   bash benchmarks/gpu_session.sh baselines   # issue 4: CT + physics-score pass, all five objects
#   bash benchmarks/gpu_session.sh main        # short of device time: baselines, then throughput
#   bash benchmarks/gpu_session.sh short       # least device time: score pass, then throughput
#   LIMIT=300 OBJS="donut bottle" bash benchmarks/gpu_session.sh score   # issue 21: the score pass alone
#   bash benchmarks/gpu_session.sh table2      # issue 6: Table II at the GPU size the budget allows
#   bash benchmarks/gpu_session.sh table2all [ENVS] [TRAIN_S]   # issue 6: Table II, all five objects, one call
#   bash benchmarks/gpu_session.sh trainspeed [ENVS] [ITERS]     # issue 7: a paper-preset iteration's split
#   bash benchmarks/gpu_session.sh physics       # issue 17: MJX-JAX, every object, + warp drill/tape, same card
#   bash benchmarks/gpu_session.sh learner [BUDGET_S]   # issue 18: learner variants (VARIANTS), paper preset, warp
#   LIMIT=280 bash benchmarks/gpu_session.sh small   # issues 23, 21: adapter cost, the tape's cull
#   LIMIT=150 bash benchmarks/gpu_session.sh adapter  # issue 23: the brax adapter's throughput alone
#   bash benchmarks/gpu_session.sh ppo            # issue 23: brax PPO vs TRPO (BUDGET_S each), adapter cost
#   bash benchmarks/gpu_session.sh warptrain [ENVS]  # issue 17: 100-iteration paper-preset drill run on warp
#   LIMIT=570 bash benchmarks/gpu_session.sh warpall  # issue 17: warp throughput, every object, then the drill's paper run
#   bash benchmarks/gpu_session.sh cull          # issue 7: the tight broad phase on tape + donut (K=32: another K), profile
# On the lent machine, with .whl carried (see README). Logs and JSON go to $OUT, packed into $OUT/session.tgz.
set -o pipefail
# SKIP_SETUP=1 (with the venv active, no GPU) runs a stage on this machine, e.g. the CPU smoke run of table2all:
#   SKIP_SETUP=1 OUT=/tmp/t2 OBJS=donut T2_PRESET=tiny T2_EXTRA="--ct-max-train 4 --max-test 16" \
#     bash benchmarks/gpu_session.sh table2all 8 20
if [ "${SKIP_SETUP:-0}" = 1 ]; then mkdir -p "$OUT"; else
  . benchmarks/gpu_setup.sh
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
fi; nproc
# Warp modules in its kernel cache before the stage (benchmarks/warp_kernel_cache.py carries a prebuilt one): the
# count after it says how many the GPU had to compile itself (0: the carried cache served every load).
warp_binaries() { find ${WARP_CACHE_PATH:-/tmp/warp_cache} \( -name '*.sm90.cubin' -o -name '*.sm90.ptx' \) 2>/dev/null | wc -l; }
WARP_N0=$(warp_binaries)
w() { grep -v "^Module \|Failed to import\|^Warp \|CUDA Toolkit\|Devices:\|\"cuda:0\"\|\"cpu\"\|Kernel cache\|root/.cache\|/tmp/warp_cache" | tee -a "$OUT/$1"; }
OBJS=${OBJS:-donut bottle hammer drill tape}
# Issue 23: the brax adapter's throughput against the native env (drill, 4,096 scenes), cut at $1 s.
adapter_cost() {
  timeout $1 python3 benchmarks/adapter_throughput.py --objects drill --batch-sizes 4096 --steps 20 --repeats 2 \
    --episode-preset short --out $OUT/adapter_throughput.json 2>&1 | w adapter_throughput.log
}
# Physics score of every test pre-grasp (31 noisy closings of the paper's 10 s episode + drop test, as stored), one process an object, in the
# background beside anything already started; waits for all, then brings the scored pre-grasp files back.
score_pass() {
  for o in $OBJS; do
    ( t0=$SECONDS; timeout $1 python3 -m mjx_grasp.baselines --objects $o --split test --preset paper \
        --num-trials 31 --compute-scores --score-split test --skip-ct --batch 8192 \
        --out $OUT/baselines/score_$o; echo "wall_s score $o $((SECONDS - t0))" ) > $OUT/score_$o.log 2>&1 &
  done
  wait
  mkdir -p $OUT/pregrasps; cp assets/pregrasps/*.npz $OUT/pregrasps/
  grep -h "wall_s\|done in\|| " $OUT/score_*.log $OUT/ct_*.log 2>/dev/null | grep -v -i warp | tail -n 40
}
# Env throughput of all objects at 65,536 scenes + C rollout, until $1 s after the script started.
throughput_rest() {
  unset XLA_PYTHON_CLIENT_PREALLOCATE
  local rem=$(($1 - SECONDS)); echo "throughput with ${rem} s left"
  [ $rem -gt 40 ] && timeout $rem python3 benchmarks/throughput.py --objects drill tape donut bottle hammer \
    --batch-sizes 65536 --steps 20 --repeats 2 --out $OUT/throughput.json 2>&1 | w throughput.log
}
# Table II for all five objects: five processes (one an object) share the GPU; each trains the object's -C and
# C policies as two runs of one program (train.experiments' paired columns: one compile, not two) for $2
# wall-clock seconds (compile included; --train-time-limit) with $1 envs a policy, tests both on every test
# pre-grasp, then runs the CT grid (cached in the run folder's ct/, so a continued call does not redo it).
# History (2026-12-13, H100): ten processes (object x column) compiling at once took 185-221 s, on a fresh
# machine 331-374 s, for the first iteration; then 15-20 s an iteration at 1,024 envs.
# Calls add up: the runs live in $T2_DIR (default runs/table2all, git-ignored), which stays on a warm machine
# between calls, as does the XLA compilation cache (.jax_cache): the same command again on the warm machine
# continues every training from its checkpoint without recompiling. A copy of the runs (checkpoints, CT caches,
# tables) comes back in the archive under table2/; T2_RESUME=DIR (such a copy, carried in the working tree)
# seeds an empty $T2_DIR on a fresh machine, T2_CACHE=FILE (a jax_cache.tgz that came back, carried) seeds
# the compilation cache (same GPU kind and jax only: XLA keys its entries by both), T2_CT=DIR the CT caches.
table2_all() {
  local dir=${T2_DIR:-runs/table2all}
  mkdir -p $dir
  if [ -n "${T2_RESUME:-}" ] && [ -z "$(ls -A $dir)" ]; then cp -r "$T2_RESUME"/. $dir/ && echo "seeded from $T2_RESUME"; fi
  if [ -n "${T2_CACHE:-}" ] && [ -f "$T2_CACHE" ]; then tar xzf "$T2_CACHE" && echo "compile cache from $T2_CACHE"; fi
  # T2_CT=DIR of <object>.json CT caches that came back (e.g. results/archive/table2/gpu-2026-12-13-h100-call2/ct): each
  # is used only if its key (settings, pre-grasp and scene hashes, platform, mujoco) still matches.
  for o in $OBJS; do
    if [ -n "${T2_CT:-}" ] && [ -f "$T2_CT/$o.json" ] && [ ! -f "$dir/$o/ct/$o.json" ]; then
      mkdir -p $dir/$o/ct && cp "$T2_CT/$o.json" $dir/$o/ct/ && echo "CT cache of $o from $T2_CT"; fi
  done
  echo "runs in $dir: $(ls $dir | tr '\n' ' ')"
  for o in $OBJS; do
    ( t0=$SECONDS; timeout $3 python3 -m train.experiments --table 2 --objects $o --preset ${T2_PRESET:-short} \
        --num-envs $1 --iterations 400 --train-time-limit $2 --max-kl 0.01 --checkpoint-every 10 \
        ${T2_EXTRA:-} --out $dir/$o; echo "wall_s $o $((SECONDS - t0))" ) > $OUT/table2_$o.log 2>&1 &
  done
  wait
  grep -h -v -i warp $OUT/table2_*.log | grep "wall_s\\|iteration(s)\\|: [0-9.]* \\[\\|CT \\|rror" | tail -n 60
  # This call's objects only: a folder of the older per-column layout (drillC/, drill-C/) would make merge refuse
  # two trainings of one cell.
  local done_dirs=$(for o in $OBJS; do [ -f $dir/$o/table2.json ] && echo $dir/$o; done)
  [ -n "$done_dirs" ] && python3 -m train.experiments --table 2 --merge $done_dirs --out $OUT/table2_merged \
    2>&1 | grep -v -i warp | tail -n 30
  mkdir -p $OUT/table2 && cp -r $dir/. $OUT/table2/
  # The compilation cache comes back when it fits one returned file (16 MiB); its size is printed either way.
  du -sh .jax_cache 2>/dev/null
  tar czf /tmp/jax_cache.tgz .jax_cache 2>/dev/null && [ $(stat -c %s /tmp/jax_cache.tgz) -lt 15000000 ] \
    && mv /tmp/jax_cache.tgz $OUT/ || ls -la /tmp/jax_cache.tgz 2>/dev/null
}
case "${1:-speed}" in
warp)
  # Issue 17: MJX's warp implementation (MuJoCo Warp) against MJX-JAX and C rollout, every object, contact forces
  # on. Needs warp-lang in /tmp/site (benchmarks/gpu_warp.sh). Warp's kernels compile on first use (~160 s on a
  # fresh H100) into WARP_CACHE_PATH, which stays on a warm machine.
  export WARP_CACHE_PATH=/tmp/warp_cache XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
  timeout 330 python3 benchmarks/throughput.py --objects drill --impls warp --batch-sizes 65536 131072 \
    --steps 20 --repeats 2 --out $OUT/throughput_warp_drill.json 2>&1 | w throughput_warp.log
  timeout $((470 - SECONDS)) python3 benchmarks/throughput.py --objects hammer donut bottle tape --impls warp \
    --batch-sizes 65536 --steps 20 --repeats 2 --out $OUT/throughput_warp.json 2>&1 | w throughput_warp.log
  timeout $((575 - SECONDS)) python3 benchmarks/throughput.py --objects drill --impls jax --batch-sizes 65536 \
    --steps 20 --repeats 2 --no-c --out $OUT/throughput_jax.json 2>&1 | w throughput_jax.log
  ;;
physics)
  # Issue 17, the same-card comparison: MJX-JAX on every object, then MJX-warp on the drill and the tape (the
  # baseline of last session's warp table, rerun on this card), 65,536 scenes, contact forces on. Needs warp-lang
  # in /tmp/site (benchmarks/gpu_warp.sh); warp's kernels compile on first use (~160 s) into WARP_CACHE_PATH.
  export WARP_CACHE_PATH=/tmp/warp_cache XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
  timeout $((${LIMIT:-560} - 200 - SECONDS)) python3 benchmarks/throughput.py --objects drill hammer donut bottle tape \
    --impls jax --batch-sizes 65536 --steps 20 --repeats 2 --no-c --out $OUT/throughput_jax.json 2>&1 | w throughput_jax.log
  timeout $((${LIMIT:-560} - SECONDS)) python3 benchmarks/throughput.py --objects drill tape --impls warp \
    --batch-sizes 65536 --steps 20 --repeats 2 --no-c --out $OUT/throughput_warp.json 2>&1 | w throughput_warp.log
  ;;
small)
  # Least device time (issues 23 and 21): the brax adapter's throughput against the native env, then the tape's
  # cull (K = 48) against every pair on the rebuilt tape (paper episode, all test pre-grasps), until LIMIT s.
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
  adapter_cost $((${LIMIT:-280} * 2 / 5 - SECONDS))
  timeout $((${LIMIT:-280} - SECONDS)) python3 benchmarks/cull_fidelity.py --objects tape --max-pairs 48 --preset paper \
    --torques 1 --jitter 1e-6 --out $OUT/cull_tape_test_paper.json 2>&1 | w cull_tape.log
  ;;
adapter)
  # Issue 23's smallest call: the brax adapter's throughput against the native env (drill, 4,096 scenes), LIMIT s.
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
  adapter_cost $((${LIMIT:-150} - SECONDS))
  ;;
ppo)
  # Issue 23: brax's PPO on the adapter against our TRPO, drill, paper episode, the same training seconds each
  # (BUDGET_S, compile included; PVT_EXTRA: more flags of ppo_vs_trpo.py), then the adapter's throughput against
  # the native env, until LIMIT s.
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
  timeout $((${LIMIT:-575} - 90 - SECONDS)) python3 benchmarks/ppo_vs_trpo.py --object drill --preset paper \
    --budget-s ${BUDGET_S:-120} --eval-every-s $((${BUDGET_S:-120} / 3)) ${PVT_EXTRA:-} --out $OUT/ppo_vs_trpo 2>&1 | w ppo_vs_trpo.log
  adapter_cost $((${LIMIT:-575} - SECONDS))
  ;;
learner)
  # Issue 18: learner variants on the drill, paper preset, for the same training seconds each (default: today's
  # settings, i.e. baselines' fit at max_kl 0.01, against the `learner` preset); physics IMPL (default warp).
  export WARP_CACHE_PATH=/tmp/warp_cache XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
  timeout $((${LIMIT:-585} - SECONDS)) python3 benchmarks/learner_variants.py --impl ${IMPL:-warp} --budget-s ${2:-120} \
    --variants ${VARIANTS:-baselines_kl0.01 learner} --out $OUT/learner_variants 2>&1 | w learner_variants.log
  ;;
warptrain)
  # Issue 17: a paper-preset TRPO iteration of the drill split (rollout / update) on warp, then training for the
  # rest of the call: the wall-clock of a 100-iteration paper-preset run (or how far it got).
  export WARP_CACHE_PATH=/tmp/warp_cache XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
  timeout $((580 - SECONDS)) python3 benchmarks/train_speed.py --impl warp --objects drill --preset paper \
    --num-envs ${2:-4096} --repeats 1 --iterations 100 --time-limit $((520 - SECONDS)) \
    --out $OUT/train_speed_warp.json 2>&1 | w train_speed_warp.log
  ;;
warpall)
  # Issue 17's targets in one call on a warm machine with warp in /tmp/site (benchmarks/gpu_warp.sh): MJX-warp
  # throughput of every object at 65,536 scenes against C rollout on the host's cores, then the paper-preset
  # training of the drill through the main command (GPU defaults: 4,096 envs, 100 iterations, baselines' TRPO,
  # evaluation on the test split at the end), timed, for the rest of the call (LIMIT s).
  export WARP_CACHE_PATH=/tmp/warp_cache XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
  timeout $((${LIMIT:-570} * 2 / 5 - SECONDS)) python3 benchmarks/throughput.py --objects drill hammer donut bottle tape \
    --impls warp --batch-sizes 65536 --steps 20 --repeats 2 --out $OUT/throughput_warp.json 2>&1 | w throughput_warp.log
  t0=$SECONDS
  timeout $((${LIMIT:-570} - SECONDS)) python3 -m train.trpo --objects drill --impl warp --no-progress \
    --time-limit $((${LIMIT:-570} - 75 - SECONDS)) --out $OUT/train_drill_warp 2>&1 | w train_drill_warp.log
  echo "wall_s train.trpo drill warp $((SECONDS - t0))" | tee -a $OUT/train_drill_warp.log
  ;;
speed)
  # Env throughput of all five objects + the C rollout (the table of issue 7), then what the tape's shared mesh
  # buys on the GPU (meshcopies = the old twelve mesh assets), the drill's stage split, a larger batch.
  timeout 240 python3 benchmarks/throughput.py --objects all --batch-sizes 65536 --steps 20 --repeats 2 \
    --out $OUT/throughput.json 2>&1 | w throughput.log
  timeout 110 python3 benchmarks/physics_ablation.py --objects tape --batch 32768 --steps 20 --repeats 3 \
    --variants default meshcopies --out $OUT/ablation_tape.json 2>&1 | w ablation_tape.log
  timeout 80 python3 benchmarks/physics_ablation.py --objects drill --batch 32768 --steps 20 --repeats 3 \
    --variants default stages --out $OUT/ablation.json 2>&1 | w ablation.log
  timeout 70 python3 benchmarks/throughput.py --objects drill --batch-sizes 131072 --steps 20 --repeats 2 \
    --no-c --out $OUT/throughput_batch.json 2>&1 | w throughput_batch.log
  ;;
cull)
  # Issue 7's lever of the seventh session: broadphase.py's tight cull (SceneConfig.max_pairs) on the two objects
  # with large collision groups (tape 108 pairs, donut 90), the full scene rerun beside it as the baseline; then
  # the profile (stage split) of the raw step for the tape and the drill, with and without the cull.
  # (2026-12-14: K=32 for both; the default since is the validated K of each object, K=-1.)
  timeout 300 python3 benchmarks/throughput.py --objects tape donut --batch-sizes 65536 --steps 20 --repeats 2 \
    --no-c --max-pairs 0 --out $OUT/throughput_full.json 2>&1 | w throughput_full.log
  timeout 200 python3 benchmarks/throughput.py --objects tape donut --batch-sizes 65536 --steps 20 --repeats 2 \
    --no-c --max-pairs ${K:--1} --out $OUT/throughput_cull.json 2>&1 | w throughput_cull.log
  timeout $((570 - SECONDS)) python3 benchmarks/physics_ablation.py --objects tape drill --batch 32768 --steps 20 \
    --repeats 3 --variants allpairs stages --out $OUT/ablation.json 2>&1 | w ablation.log
  ;;
trainspeed)
  # Issue 7's training targets: one paper-preset TRPO iteration of the drill split into rollout / preparation /
  # policy update / value fit, compile times, then a short training towards a train success rate.
  timeout ${LIMIT:-540} python3 benchmarks/train_speed.py --objects drill --preset paper --num-envs ${2:-4096} \
    --repeats ${REPEATS:-2} --iterations ${3:-10} --target 0.5 --out $OUT/train_speed.json 2>&1 | w train_speed.log
  ;;
baselines)
  # One process per object, concurrently: their compiles (host CPU) overlap the others' GPU time.
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  for o in donut bottle hammer drill tape; do
    ( t0=$SECONDS; timeout 540 python3 -m mjx_grasp.baselines --objects $o --split test --preset paper \
        --num-trials 31 --compute-scores --score-split test --batch 8192 --out $OUT/baselines/$o
      echo "wall_s $o $((SECONDS - t0))" ) > $OUT/baselines_$o.log 2>&1 &
  done
  wait
  grep -h -v -i warp $OUT/baselines_*.log | tail -n 60
  mkdir -p $OUT/pregrasps; cp assets/pregrasps/*.npz $OUT/pregrasps/
  ;;
table2)
  # Table II for one object at the size one call allows (short preset: 1 s of control + the drop test), the
  # -C and C policies paired in one program.
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  obj=${2:-drill}; iters=${3:-40}
  t0=$SECONDS; timeout 560 python3 -m train.experiments --table 2 --objects $obj --preset short \
      --num-envs 2048 --iterations $iters --max-kl 0.01 --out $OUT/table2/$obj 2>&1 | grep -v -i warp \
      | tee $OUT/table2_$obj.log | tail -n 80
  echo "wall_s $((SECONDS - t0))"
  ;;
table2all)
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  table2_all ${2:-1024} ${3:-330} $((560 - SECONDS))   # the whole call ends inside its 600 s
  ;;
main)
  # The one-call version when device time is short: baselines pass (issue 4), then env throughput (issue 7).
  # CT (the paper's episode) runs beside the score pass: ten processes, compiles overlapping GPU time.
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  for o in $OBJS; do
    ( t0=$SECONDS; timeout 400 python3 -m mjx_grasp.baselines --objects $o --split test --preset paper \
        --batch 8192 --out $OUT/baselines/ct_$o; echo "wall_s ct $o $((SECONDS - t0))" ) > $OUT/ct_$o.log 2>&1 &
  done
  score_pass 400
  throughput_rest 585
  ;;
score)
  # Issue 21: the physics-score pass alone (P>0.5 on the test split, 31 noisy trials, paper episode) for OBJS,
  # each process cut at LIMIT s; the scored pre-grasp files come back under pregrasps/.
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  score_pass ${LIMIT:-300}
  ;;
short)
  # Least device time: the physics-score pass (issue 4), then throughput (issue 7) in what is left.
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  score_pass 240
  throughput_rest ${LIMIT:-420}
  ;;
throughput)
  # Smallest useful call (about 4 min): env throughput of three objects at 65,536 scenes + C rollout, 16 cores.
  timeout ${LIMIT:-200} python3 benchmarks/throughput.py --objects drill tape donut --batch-sizes 65536 \
    --steps 20 --repeats 2 --out $OUT/throughput.json 2>&1 | w throughput.log
  ;;
*) echo "unknown stage $1"; exit 2;;
esac
echo "warp kernel binaries: $WARP_N0 before the stage, $(warp_binaries) after (compiled on this machine: the difference)" | tee -a "$OUT/warp_cache.log"
# At most 8 files come back from $OUT (device README, Limits): everything travels as one archive.
# The compilation cache (table2all) stays a file of its own.
( cd "$OUT" && tar czf /tmp/session.tgz --exclude=./jax_cache.tgz . && find "$OUT" -mindepth 1 ! -name jax_cache.tgz -delete \
  && mv /tmp/session.tgz "$OUT/session.tgz" )
ls -la "$OUT"
true
