#!/usr/bin/env bash
# The GPU-machine measurements of docs/performance.md that need the most device
# time, one part per argument, each logged to $OUT (default runs/gpu-suite):
#
#   benchmarks/gpu_suite.sh acm        # ACM bridge worker scaling on every core
#   benchmarks/gpu_suite.sh batches    # GEMS Volley/SimpleAdversary 1024x16, ant_sumo 300x8
#   benchmarks/gpu_suite.sh pong1      # one seed of GEMS Pong at 7e6, the paper's network
#   benchmarks/gpu_suite.sh pong1u     # the same with --scan-unroll 4
#   benchmarks/gpu_suite.sh pong1g     # the same with while loops in CUDA graphs
#   benchmarks/gpu_suite.sh acm batches pong1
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
  # The issue-9 reach: a full 7e6-step GEMS Pong run with the paper's network in
  # under 10 s of training after compilation (the "done:" line gives it).
  timeout "$limit" python train.py --env pong --steps 7000000 --library-capacity 128 \
    --epochs-per-chunk 20 --snapshot-every 0 "$@"
}

part_pong1() { pong1 --out "$out/pong1"; }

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

[ "$#" -ge 1 ] || { sed -n 2,12p "$0"; exit 2; }
mkdir -p "$out"
rc=0
for part in "$@"; do
  if ! declare -F "part_$part" >/dev/null; then
    echo "unknown part: $part (acm, batches, pong1, pong1u, pong1g)" >&2
    exit 2
  fi
  echo "== $part ($(date -u +%H:%M:%S), $cores cores)"
  "part_$part" 2>&1 | tee "$out/$part.log" || rc=1
done
exit $rc
