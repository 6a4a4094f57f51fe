#!/usr/bin/env bash
# The GPU-machine measurements of docs/performance.md that need the most device
# time, one part per argument, each logged to $OUT (default runs/gpu-suite):
#
#   benchmarks/gpu_suite.sh acm        # ACM bridge worker scaling on every core
#   benchmarks/gpu_suite.sh batches    # GEMS Volley/SimpleAdversary 1024x16, ant_sumo 300x8
#   benchmarks/gpu_suite.sh pong1      # one seed of GEMS Pong at 7e6, the defaults (700 generations)
#   benchmarks/gpu_suite.sh pong1w     # the same with whole-episode epochs (117 generations)
#   benchmarks/gpu_suite.sh pong1c     # the defaults with --epochs-per-chunk 35 given (a GPU's default now)
#   benchmarks/gpu_suite.sh pong1c5    # the defaults in chunks of 5 generations (the CPU's default)
#   benchmarks/gpu_suite.sh pong1u     # the defaults with --scan-unroll 4
#   benchmarks/gpu_suite.sh pong1r     # the defaults with --opponent-rows carry (GPU default: gather)
#   benchmarks/gpu_suite.sh pong1g     # the defaults with while loops in CUDA graphs
#   benchmarks/gpu_suite.sh pong1rg    # --opponent-rows carry with while loops in CUDA graphs
#   benchmarks/gpu_suite.sh psro       # PSRO's payoff row at 64-700 filled slots, 10 seeds, per call plan
#   benchmarks/gpu_suite.sh sac        # GEMS+SAC against SAC's updates alone and the anchor
#   benchmarks/gpu_suite.sh pong10w    # FSP, GC+FSP, GEMS x 10 seeds of Pong, the authors' code's schedule
#   benchmarks/gpu_suite.sh pong10w6   # all six methods x 10 seeds of Pong, the authors' code's schedule
#   benchmarks/gpu_suite.sh volley10w6 # all six methods x 10 seeds of Volley, the authors' code's schedule
#   benchmarks/gpu_suite.sh volley10wabl # GEMS and its six ablations x 10 seeds of Volley, the same schedule
#   benchmarks/gpu_suite.sh pong10wabl # GEMS and its six ablations x 10 seeds of Pong, the authors' code's schedule
#   benchmarks/gpu_suite.sh sa5        # all six methods x 5 seeds of SimpleAdversary at the paper's 3.5e6
#   benchmarks/gpu_suite.sh sa5psi     # GEMS with psi drawn afresh each generation against sa5's baselines
#   benchmarks/gpu_suite.sh sa5abl     # GEMS and its six ablations x 5 seeds of SimpleAdversary at 3.5e6
#   benchmarks/gpu_suite.sh ant5       # all six methods x 5 seeds of Ant sumo at the paper's 7e6, Table 8's PPO
#   benchmarks/gpu_suite.sh ant5ring   # the six and GEMS's No-OP ablation on a ring of radius RING_R (1.5)
#   benchmarks/gpu_suite.sh antring    # one PPO ego against the zero-action ant, rings of 1.5, 2, 2.5
#   benchmarks/gpu_suite.sh det        # two runs of one GEMS command, with and without deterministic XLA ops
#   benchmarks/gpu_suite.sh pong6      # six methods x 10 seeds of Pong, 3 at a time (wall time)
#   benchmarks/gpu_suite.sh pool20     # FSP, GC+FSP, GEMS x 10 seeds on a pool of 20 envs
#   benchmarks/gpu_suite.sh pool20m50  # GEMS with 50 scenarios against pool20's baselines
#   benchmarks/gpu_suite.sh pool20ring # pool20 with a library ring of RING (default 16) checkpoints
#   benchmarks/gpu_suite.sh sacrr      # FSP, GC+FSP, GEMS on SAC (ratio 1) and PPO, 1e6 steps x 5 seeds
#   benchmarks/gpu_suite.sh sac10w     # FSP, GC+FSP, GEMS on SAC (ratio 1/8) x 10 seeds x 7e6, the authors' code's schedule
#   benchmarks/gpu_suite.sh volleysac10w # FSP, GC+FSP, SPDL+FSP, GEMS on SAC (1/8) x 10 seeds x 7e6 of Volley, the same schedule
#   benchmarks/gpu_suite.sh acm5       # ACM, all six methods x 5 seeds x 3e5 steps, 60 s games (the CPU table's budget)
#   benchmarks/gpu_suite.sh acm5abl    # GEMS's six ablations x 5 seeds against acm5's six (paper Table 2): after acm5
#   benchmarks/gpu_suite.sh volley10   # Volley, 4 methods x 10 seeds x 7e6, the defaults (1e4-step generations)
#   benchmarks/gpu_suite.sh volley10w  # the same with whole-episode generations, a checkpoint every 1e4 steps
#   benchmarks/gpu_suite.sh pong1 sac pong6
#
# Run from the repository root with the package importable (pip install -e . or
# PYTHONPATH=$PWD). Each part prints its table and JSON line as its script does.
# PART_TIMEOUT=S stops each benchmark command after S seconds (default: none).
set -uo pipefail
out=${OUT:-runs/gpu-suite}
cores=$(nproc)
limit=${PART_TIMEOUT:-0}

part_acm() {
  local workers="0,1,2"
  for w in 4 8 16 32 64; do [ "$w" -le "$cores" ] && workers="$workers,$w"; done
  # 16 envs a worker (the scaling with every count, against the plain loop in as
  # many processes), then 64 a worker at 1 and every core; --direct also steps
  # the bridge without JAX. About 2 minutes on 16 cores (docs/benchmarks.md).
  timeout "$limit" python benchmarks/acm_bridge.py --envs $((16 * cores)) --steps 20 --workers "$workers" --repeats 1 --direct
  timeout "$limit" python benchmarks/acm_bridge.py --envs $((64 * cores)) --steps 10 --workers "1,$cores" --repeats 1 --direct
}

part_batches() {
  timeout "$limit" python benchmarks/train_throughput.py --env volley --algos gems --sizes 1024x16 --hidden 256 --repeats 2
  timeout "$limit" python benchmarks/train_throughput.py --env simple_adversary --algos gems --sizes 1024x16 --hidden 256 --repeats 2
  timeout "$limit" python benchmarks/train_throughput.py --env ant_sumo --algos gems --sizes 300x8 --hidden 128 --repeats 2
}

pong1() {
  # A full 7e6-step GEMS Pong run with the paper's network (the defaults); the
  # "done:" line gives its seconds of training after compilation.
  timeout "$limit" python train.py --env pong --steps 7000000 --snapshot-every 0 "$@"
}

part_pong1() { pong1 --out "$out/pong1"; }
part_pong1w() { pong1 --epoch-steps 0 --epochs-per-chunk 20 --out "$out/pong1-whole"; }
# 20 compiled calls of 35 generations (a GPU's default for this run), against 140 of 5: what the
# calls' dispatch and metrics transfers cost at 700 generations.
part_pong1c() { pong1 --epochs-per-chunk 35 --out "$out/pong1-chunk35"; }
# 140 calls of 5 generations, the chunk a CPU takes by default.
part_pong1c5() { pong1 --epochs-per-chunk 5 --out "$out/pong1-chunk5"; }

# The same run with each env's opponent parameters carried through a rollout and
# refreshed in a loop for the envs that take a new scenario (the CPU's default;
# the loop's trip count is read back to the host at every step on a GPU).
part_pong1r() { pong1 --opponent-rows carry --out "$out/pong1-carry"; }

# The same run with the rollout and PPO scans unrolled 4 iterations a loop trip
# (--scan-unroll: the same computation, fewer loop trips).
part_pong1u() { pong1 --scan-unroll 4 --out "$out/pong1-unroll4"; }

# The same run with XLA's command buffers (CUDA graphs) extended to while loops
# and conditionals: a scan's trips then run from the GPU's graph without the
# host launching each body and reading back each loop test (openxla/xla#19528
# added the WHILE and CONDITIONAL types).
part_pong1g() {
  XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL" \
    pong1 --out "$out/pong1-graphs"
}

# Carried opponent rows with the same graphs: the refresh loop's trip count is
# then read on the GPU, not by the host at every env step.
part_pong1rg() {
  XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL" \
    pong1 --opponent-rows carry --out "$out/pong1-carry-graphs"
}

# PSRO's evaluation after a generation (its newest checkpoint against every
# filled slot, 30 games each) in calls of 64 slots, against calls growing to
# 128, 256 and the whole library: the same games in fewer sequential episodes.
part_psro() {
  timeout "$limit" python benchmarks/psro_eval.py --seeds 10 --sizes 64 128 256 512 700 \
    --plans 64 64:128 64:256 64:1024
}

# SAC at the paper's settings: sequential updates/s of GEMS+SAC on Pong, of our
# update alone and of the minimal anchor, 1 and 10 seeds, on this card.
part_sac() {
  timeout "$limit" python benchmarks/sac_throughput.py --seeds 1 10 --updates 5000
  for s in 1 10; do timeout "$limit" python benchmarks/anchors/bench_sac.py "$s" 5000 256; done
}

# The whole six-method reproduction at the defaults, compiling, checkpoints and
# round robins included: its wall time is the last JSON line's total. Resumable
# (a second call continues; the wall time then counts that call only).
part_pong6() {
  timeout "$limit" python benchmarks/reproduce.py --env pong --seeds 10 --interim-marks 5 \
    --interim-games 50 --jobs "${JOBS:-3}" --out "$out/pong6"
}

# The schedule's pool of 20 envs (most episodes begin and end in the generation
# that issued them) with 500-step rollouts (PPO's batch stays 1e4), 10 seeds.
part_pool20() {
  timeout "$limit" python benchmarks/reproduce.py --env pong --methods fsp gc_fsp gems \
    --seeds 10 --interim-marks 5 --interim-games 50 --jobs "${JOBS:-1}" --out "$out/pool20" \
    --train-args "--pool-envs 20 --rollout-len 500"
}

# GEMS with a population of 50 (half its scenarios scored a generation, against
# a sixth with 200, on the CPU) in the round robin of pool20's FSP and GC+FSP
# agents (linked, not retrained): run after pool20.
part_pool20m50() {
  local base="$out/pool20" dir="$out/pool20-m50"
  [ -f "$base/fsp/agent.msgpack" ] && [ -f "$base/gc_fsp/agent.msgpack" ] ||
    { echo "pool20m50: run pool20 first (no finished $base/fsp, $base/gc_fsp)" >&2; return 1; }
  mkdir -p "$dir"
  for m in fsp gc_fsp; do ln -sfn "$(cd "$base/$m" && pwd)" "$dir/$m"; done
  timeout "$limit" python benchmarks/reproduce.py --env pong --methods fsp gc_fsp gems \
    --seeds 10 --scenarios 50 --interim-marks 5 --interim-games 50 --out "$dir" \
    --train-args "--pool-envs 20 --rollout-len 500"
}

# pool20 with every method's library a ring of the RING newest checkpoints (16:
# the window that put GEMS first on the CPU at 1e6 steps; 110 keeps its share of
# a 7e6-step run's 701), in a folder of its own.
part_pool20ring() {
  local ring=${RING:-16}
  timeout "$limit" python benchmarks/reproduce.py --env pong --methods fsp gc_fsp gems \
    --seeds 10 --library-capacity "$ring" --interim-marks 5 --interim-games 50 \
    --jobs "${JOBS:-1}" --out "$out/pool20-ring$ring" --train-args "--pool-envs 20 --rollout-len 500"
}

# Volley at the paper's budget and seeds (7e6 trained env steps x 10), PPO, the
# four methods that take either schedule (PSRO and MAESTRO read one checkpoint a
# generation): the defaults (a generation every 1e4 steps on a pool of 200), and
# whole-episode generations with a checkpoint every 1e4 steps (the authors'
# code's schedule, docs/training.md). Each in a folder of its own; resumable.
volley10() {
  timeout "$limit" python benchmarks/reproduce.py --env volley --methods gems spdl_fsp gc_fsp fsp \
    --seeds 10 --interim-marks 4 --interim-games 50 --jobs "${JOBS:-2}" "$@"
}
part_volley10() { volley10 --out "$out/volley10"; }
part_volley10w() {
  volley10 --out "$out/volley10w" --train-args "--epoch-steps 0 --checkpoint-steps 10000"
}

# Ant sumo's six methods and GEMS's No-OP ablation (GenOpt scripts of zero actions:
# standing opponents) x 5 seeds at the paper's 7e6 on a ring of radius RING_R
# (default 1.5; the game's default is 2.5), where a PPO ego trained against a
# standing ant learns to push it out and FSP and GEMS at 2e6 steps do not
# (docs/results.md, "Can the push be learned at all?"). Resumable.
part_ant5ring() {
  local r=${RING_R:-1.5}
  timeout "$limit" python benchmarks/reproduce.py --env ant_sumo --seeds 5 --interim-marks 4 \
    --methods fsp psro gc_fsp spdl_fsp maestro gems gems_noop \
    --interim-games 50 --jobs "${JOBS:-3}" --out "$out/ant5ring$r" \
    --train-args "--env-options ring_radius=$r"
}

# Is a GPU run reproducible? GEMS on SimpleAdversary (5 seeds x 5e5 steps; DET_STEPS
# sets the steps) trained twice with XLA's defaults and twice with --deterministic
# (XLA's deterministic GPU ops); a pair is reproducible when its two agent.msgpack
# files are the same bytes (on a CPU they are).
part_det() {
  local mode i extra
  for mode in default deterministic; do
    extra=""
    [ "$mode" = deterministic ] && extra="--deterministic"
    for i in 1 2; do
      timeout "$limit" python train.py --env simple_adversary $extra \
        --steps "${DET_STEPS:-500000}" --num-seeds 5 --snapshot-every 0 --final-games 0 --no-tensorboard \
        --no-curves --out "$out/det/$mode-$i" | grep "done:"
    done
    if cmp -s "$out/det/$mode-1/agent.msgpack" "$out/det/$mode-2/agent.msgpack"; then
      echo "det: $mode: the two runs' agents are the same bytes"
    else
      echo "det: $mode: the two runs' agents differ"
    fi
  done
}

# One PPO ego trained against the zero-action ant alone (every scenario's opponent
# GenOpt with zero actions) for 7e6 steps, on rings of radius 1.5, 2 and 2.5,
# three at once (RINGS picks them): how far from the edge the push stops being
# learned. Each process gets a share of the card's memory: JAX's default takes 75%
# of it in the first process, and the others run out.
part_antring() {
  local r rings=${RINGS:-1.5 2.0 2.5}
  for r in $rings; do
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 timeout "$limit" python train.py --env ant_sumo --algo gems_noop --genopt-prob 1.0 \
      --steps 7000000 --snapshot-every 0 --no-tensorboard --env-options "ring_radius=$r" \
      --out "$out/antring/r$r" > "$out/antring-r$r.log" 2>&1 &
  done
  wait
  for r in $rings; do echo "== ring $r"; tail -9 "$out/antring-r$r.log"; done
}

# Pong at the paper's budget and seeds on the authors' code's schedule, all six
# methods (pong10w's three and the other three), in a folder of its own.
part_pong10w6() {
  timeout "$limit" python benchmarks/reproduce.py --env pong --seeds 10 --interim-marks 4 \
    --interim-games 50 --jobs "${JOBS:-3}" --out "$out/pong10w6" \
    --train-args "--epoch-steps 0 --checkpoint-steps 10000"
}

# GEMS and its six ablations (paper 5.3) on Volley at the paper's budget and seeds
# and the authors' code's schedule, where GEMS leads the six methods: which of its
# parts the lead needs. Their own round robin. Resumable.
part_volley10wabl() {
  timeout "$limit" python benchmarks/reproduce.py --env volley --methods gems --ablations \
    --seeds 10 --interim-marks 4 --interim-games 50 --jobs "${JOBS:-4}" --out "$out/volley10wabl" \
    --train-args "--epoch-steps 0 --checkpoint-steps 10000"
}

# The same on Pong (the paper's second ablation game here, its section 5.3), at
# the schedule of Pong's six-method table above (pong10w6). Resumable.
part_pong10wabl() {
  timeout "$limit" python benchmarks/reproduce.py --env pong --methods gems --ablations \
    --seeds 10 --interim-marks 4 --interim-games 50 --jobs "${JOBS:-4}" --out "$out/pong10wabl" \
    --train-args "--epoch-steps 0 --checkpoint-steps 10000"
}

# Volley at the paper's budget and seeds on the authors' code's schedule, all six
# methods (volley10w's four, PSRO and MAESTRO), in a folder of its own.
part_volley10w6() {
  timeout "$limit" python benchmarks/reproduce.py --env volley --seeds 10 --interim-marks 4 \
    --interim-games 50 --jobs "${JOBS:-3}" --out "$out/volley10w6" \
    --train-args "--epoch-steps 0 --checkpoint-steps 10000"
}

# SimpleAdversary at the paper's budget (3.5e6 steps) and seeds (5), all six
# methods at the defaults (a 5,000-step generation is one episode a scenario).
part_sa5() {
  timeout "$limit" python benchmarks/reproduce.py --env simple_adversary --seeds 5 --interim-marks 4 \
    --interim-games 50 --jobs "${JOBS:-3}" --out "$out/sa5"
}

# GEMS and its six ablations (paper 5.3) at SimpleAdversary's budget and seeds,
# their own round robin with interim marks (the seven at once by default: each a
# small program). Resumable.
part_sa5abl() {
  timeout "$limit" python benchmarks/reproduce.py --env simple_adversary --methods gems --ablations \
    --seeds 5 --interim-marks 4 --interim-games 50 --jobs "${JOBS:-7}" --out "$out/sa5abl"
}

# GEMS with its start parameters drawn afresh each generation (the factor that
# moved it from fifth to third of six at 5e5 steps on the CPU) in the round robin
# of sa5's five baselines (linked, not retrained): run after sa5.
part_sa5psi() {
  local base="$out/sa5" dir="$out/sa5-psifresh" m
  for m in fsp psro gc_fsp spdl_fsp maestro; do
    [ -f "$base/$m/agent.msgpack" ] ||
      { echo "sa5psi: run sa5 first (no finished $base/$m)" >&2; return 1; }
  done
  mkdir -p "$dir"
  for m in fsp psro gc_fsp spdl_fsp maestro; do ln -sfn "$(cd "$base/$m" && pwd)" "$dir/$m"; done
  timeout "$limit" python benchmarks/reproduce.py --env simple_adversary --seeds 5 --interim-marks 4 \
    --interim-games 50 --out "$dir" --train-args "--algo-options evolve_psi=False"
}

# Ant sumo at the paper's budget (7e6 steps), seeds (5) and learner (PPO, Table
# 8's settings, the game's defaults), all six methods. Resumable.
part_ant5() {
  timeout "$limit" python benchmarks/reproduce.py --env ant_sumo --seeds 5 --interim-marks 4 \
    --interim-games 50 --jobs "${JOBS:-3}" --out "$out/ant5"
}

# Pong at the paper's budget and seeds on the authors' code's schedule
# (whole-episode generations, a checkpoint every 1e4 steps), the three methods
# that take it and that Pong's whole-episode runs compared. Resumable.
part_pong10w() {
  timeout "$limit" python benchmarks/reproduce.py --env pong --methods fsp gc_fsp gems \
    --seeds 10 --interim-marks 4 --interim-games 50 --jobs "${JOBS:-3}" --out "$out/pong10w" \
    --train-args "--epoch-steps 0 --checkpoint-steps 10000"
}

# The learner's effect on the ranking: FSP, GC+FSP and GEMS trained with SAC at
# the paper's ratio (one gradient step per env step, Table 8) and with PPO, 1e6
# trained env steps x 5 seeds (a seventh of the budget: SAC's sequential updates
# bound it), each learner's round robin in a folder of its own. Resumable.
# LEARNERS="sac" (or "ppo") runs one of the two.
part_sacrr() {
  for learner in ${LEARNERS:-sac ppo}; do
    timeout "$limit" python benchmarks/reproduce.py --env pong --methods fsp gc_fsp gems \
      --learner "$learner" --seeds 5 --steps 1000000 --interim-marks 2 --interim-games 50 \
      --jobs "${JOBS:-3}" --out "$out/rr1e6-$learner"
  done
}

# FSP, GC+FSP and GEMS on SAC at the paper's budget and seeds (7e6 x 10), on the
# authors' code's schedule (pong10w is the same three on PPO), SAC at Table 8's
# batch (256) and replay (1e6) with one gradient step every 8 env steps
# (SAC_RATIO=0.125): the paper's one a step is about 28 minutes of training a
# method on an H100, beyond a device session. One method at a time (SAC's
# sequential updates run slower side by side), a resume checkpoint every 8
# generations (each holds ten 1e6 replay buffers). Resumable. SAC_FLAGS
# replaces the budget flags (a smaller check).
# SAC_METHODS replaces the methods (all six: "fsp gc_fsp gems psro spdl_fsp
# maestro"; a method whose agent.msgpack is in the folder is not retrained).
# SAC_TRAIN_ONLY=1 trains and plays no round robin: bring the new methods'
# folders back beside the earlier ones and run the same reproduce.py command on
# any machine. It plays only the pairs not in <folder>/pair-cache; leave that out
# to have one backend play every game (another backend's games differ by a game
# or two a pair, the tables by about 0.1 point: docs/results.md).
SAC_FLAGS=${SAC_FLAGS:-"--seeds 10"}
sac10w() {  # GAME FOLDER METHODS...
  local game=$1 folder=$2
  shift 2
  timeout "$limit" python benchmarks/reproduce.py --env "$game" --methods "$@" \
    --learner sac $SAC_FLAGS --interim-marks 4 --interim-games 50 --jobs "${JOBS:-1}" \
    ${SAC_TRAIN_ONLY:+--train-only} \
    --out "$out/$folder" --train-args "--epoch-steps 0 --checkpoint-steps 10000 \
    --epochs-per-chunk 8 --sac.updates-per-step ${SAC_RATIO:-0.125}"
}
part_sac10w() {
  # shellcheck disable=SC2086
  sac10w pong sac10w ${SAC_METHODS:-fsp gc_fsp gems}
}

# The same on Volley, where PPO puts GEMS first of six on this schedule
# (volley10w6): GEMS and the three curriculum baselines on SAC.
part_volleysac10w() {
  # shellcheck disable=SC2086
  sac10w volley volleysac10w ${SAC_METHODS:-fsp gc_fsp spdl_fsp gems}
}

# ACM's six methods at the paper's seeds (5) and the 2-core CPU table's budget
# (3e5 steps, 60 s games, 32 scenarios x 2 envs: docs/results.md), on the
# machine's cores (JSBSim runs there, one bridge worker a core; one method at a
# time). MAESTRO trains with a buffer of 64 levels (with Table 9's 1,000 it
# never replays at this budget). Resumable: a second call continues. ACM_FLAGS
# replaces the budget flags (a smaller check).
ACM_FLAGS=${ACM_FLAGS:-"--seeds 5 --steps 300000 --scenarios 32 --envs-per-scenario 2 --games 20"}
part_acm5() {
  timeout "$limit" python benchmarks/reproduce.py --env acm --methods fsp gems gc_fsp psro spdl_fsp \
    $ACM_FLAGS --interim-marks 2 --interim-games 20 --train-only --out "$out/acm5" \
    --train-args "--env-options max_time=60" &&
    timeout "$limit" python benchmarks/reproduce.py --env acm --methods fsp gems gc_fsp psro spdl_fsp maestro \
      $ACM_FLAGS --interim-marks 2 --interim-games 20 --out "$out/acm5" \
      --train-args "--env-options max_time=60 --algo-options buffer=64"
}

# GEMS's six ablations, the same budget and seeds, each played against acm5's six
# trained methods and the references only (--field: Table 2's "against the fully
# trained baselines"), in acm5's folder. NoGenetic (MAESTRO's level replay inside
# GEMS) takes MAESTRO's buffer of 64. Run after acm5; resumable.
part_acm5abl() {
  local m
  for m in fsp gems gc_fsp psro spdl_fsp maestro; do
    [ -f "$out/acm5/$m/agent.msgpack" ] ||
      { echo "acm5abl: run acm5 first (no finished $out/acm5/$m)" >&2; return 1; }
  done
  timeout "$limit" python benchmarks/reproduce.py --env acm --methods gems_noregret gems_nocrossover \
    gems_novic gems_nogenopt gems_noop $ACM_FLAGS --interim-marks 0 --train-only --out "$out/acm5" \
    --train-args "--env-options max_time=60" &&
    timeout "$limit" python benchmarks/reproduce.py --env acm --methods gems_nogenetic $ACM_FLAGS \
      --interim-marks 0 --train-only --out "$out/acm5" \
      --train-args "--env-options max_time=60 --algo-options buffer=64" &&
    timeout "$limit" python benchmarks/reproduce.py --env acm --methods gems_noregret gems_nogenetic \
      gems_nocrossover gems_novic gems_nogenopt gems_noop --field fsp psro gc_fsp spdl_fsp maestro gems \
      $ACM_FLAGS --interim-marks 0 --out "$out/acm5" --train-args "--env-options max_time=60"
}

[ "$#" -ge 1 ] || { sed -n "2,/^[^#]/{/^#/p}" "$0"; exit 2; }
mkdir -p "$out"
rc=0
for part in "$@"; do
  if ! declare -F "part_$part" >/dev/null; then
    echo "unknown part: $part (one of: $(declare -F | sed -n 's/^declare -f part_//p' | xargs))" >&2
    exit 2
  fi
  echo "== $part ($(date -u +%H:%M:%S), $cores cores)"
  "part_$part" 2>&1 | tee "$out/$part.log" || rc=1
done
exit $rc
