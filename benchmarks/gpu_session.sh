#!/usr/bin/env bash
# Everything the GPU machine has to produce, in calls of under 10 minutes each.
# On a CUDA machine with JAX (CUDA), flax, optax, chex, orbax and numpy but no package index:
# download the rest as wheels elsewhere (`pip download --no-deps --only-binary=:all:
# --python-version 3.12 -d .gpu-wheels mujoco mujoco-mjx brax ml_collections tqdm ...`, plus
# scikit-learn, hmmlearn, joblib and threadpoolctl for the imitation reference, part 12), install
# them there with `pip install --no-deps --target DIR .gpu-wheels/*.whl`, put DIR and the
# repository on PYTHONPATH, then run  bash benchmarks/gpu_session.sh PART
# PART 1: benchmarks (sim, study, imitation sweep, expert vs brax) -> $OUT/*.json, logs
# PART 2: train the paper expert and pack it -> $OUT/expert.tar.gz (copy to mjxcoach/checkpoints/expert/)
# PART 3: a short version of both (sim + study benchmarks, 150 s of paper-preset training)
# PART 4: the sim and study benchmarks only
# PART 5 [TIMEOUT]: continue the paper expert of part 2 or 6 (cut at its time limit), pack it
# PART 6: all in one call: short sim, study and imitation benchmarks, then 300 s of the expert
# PART 7: the least: the sim benchmark at two large batches, 1,000 study replications (~3 min)
# PART 8: what 2026-12-15 left open: one MJX study at lookahead 1 and 4, and the PPO loop's
#         share of the raw env at 4,096 envs with 16 minibatches, the restart drawn per rollout
#         and (as before rl.ppo.reset_every) per step (~9 min)
# PART 9: the 1,000-cohort imitation sweep (compiled ahead of time, then one timed call, about
#         3.5 min on an H100), then the paper expert with 4 minibatches instead of 16 (~4 min)
# PART 10: the PPO loop's share of the raw env at 16,384 envs (16 and 4 minibatches, ~4 min)
# PART 11: the paper expert with 4 minibatches instead of 16 (quality and steps/s, ~4 min)
# PART 13: the least of 8 and 9 (one MJX study at lookahead 4, the PPO share at 16 minibatches,
#          the 1,000-cohort sweep) (~8.5 min)
# PART 16: part 13's PPO share and MJX study only (4 min); PART 17: the MJX study at lookahead 4
# PART 18: after 13, on the same warm machine: the paper expert with 4 minibatches, the PPO
#          share with the restart drawn per step, one MJX study at lookahead 1 (~8 min)
# PART 19: the PPO share with the restart drawn per rollout and per step, same card (~3 min)
# PART 12: the 8-child evaluation against the scikit-learn + NumPy-loop reference (~3 min)
# PART 20: parts 2 and 19 in one call (the paper expert, then the PPO share pair, ~7 min)
# PART 21: after 20, on the same warm machine: part 12, one MJX study at lookahead 1, the PPO
#          share at 16,384 envs with 16 minibatches (~8 min)
# PART 22 [PPO_PY]: part 12, then the PPO share at 16 minibatches with 4 epochs and with 1
#          (their difference is the SGD's share of an update), then, if PPO_PY (another
#          mjxcoach/rl/ppo.py, e.g. `git show flat-optimizer:mjxcoach/rl/ppo.py > ppo_other.py`
#          here, untracked) is given, the share with it in place, on the same card (~8 min)
# PART 23 [PPO_PY]: the least of 22: part 12, the PPO share, and with PPO_PY in place (~6 min)
# PART 24: the least of 23: part 12 and the PPO share (~5 min)
# PART 25 [PPO_PY [PPO_PY2]]: part 24, the sim benchmark at 4,096 envs (the reference
#          for the share, on the same card), then the share with PPO_PY and with PPO_PY2 in place
#          (tags other, other2), e.g. the flat-optimizer and sgd-unroll branches' ppo.py, as
#          below (~7.5 min)
# PART 26 [PPO_PY]: the least of 25: part 24 and the share with PPO_PY in place (~5.5 min)
# PART 27 [PPO_PY [PPO_PY2]]: part 25 less part 12, for a call after part 12 on the same warm
#          machine (two shorter calls lose less when a machine is taken back mid-call, ~5 min)
# PART 28: part 22 less part 12 (the share with 4 epochs and with 1: the SGD's part of an
#          update), then the sim benchmark at 4,096 envs on the same card (~4.5 min)
# PART 29: after 28, on the same warm machine: the PPO share and the raw env under two XLA
#          flags, each in its own run: Triton for all GEMMs (what MuJoCo Playground's PPO
#          script sets) and the while loops captured in CUDA graphs (~4 min)
# PART 30: 28 and 29 in one call (~8.5 min; one cold start, nothing lost between calls)
# PART 31: the paper expert population (3 shot families x 2 seeds in one program, Fig. 5
#          spawns) -> $OUT/experts.tar.gz (copy its experts/ to mjxcoach/checkpoints/experts/)
# PART 32: the power sweep (100,000 replications x both learner theories) and the analytic vs
#          MJX agreement on 1,024 rounds per learner theory -> $OUT/study_power.json (~5 min;
#          the wheels need pandas and matplotlib and their dependencies besides the usual)
# PART 33: the three CSV loaders on 20 MB and 200 MB files against pandas.read_csv (time and
#          peak memory, CPU only) -> $OUT/loader_scaling.json (~4 min)
# Done on 2026-12-15: part 13 (13:30, H200), part 20 (15:38, H100), part 26 with ppo_both.py
# (20:53, H100: part 12 done; flat-optimizer and sgd-unroll combined 2.7 % slower than main),
# parts 30 and 27 with ppo_value.py and ppo_other.py (23:07, H200: the loop is 80.5 % of the
# simulator benchmark; value-after-rollout merged, flat-optimizer dropped, no XLA flag helps).
# Next GPU session: part 19 on an H100 (expert_vs_brax's raw loop now keeps its state, so its
# raw_env rows should come near the simulator benchmark's), then part 20 (the paper expert with
# the values computed after the rollout; bit-equal on the CPU, so the same quality expected).
set -uo pipefail
export PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/card.txt"
quiet() { grep -v -i "warp"; }

sim_bench() {  # TIMEOUT BATCHES; $SIM_ARGS: extra sim_throughput.py arguments
  # shellcheck disable=SC2086
  timeout "$1" python3 benchmarks/sim_throughput.py --batches "$2" ${SIM_ARGS:-} \
    --json --out "$OUT/sim_throughput.json" 2>&1 | quiet | tee "$OUT/sim_log.txt"
}
study_bench() {  # TIMEOUT REPLICATIONS...: analytic studies, the NumPy loop, the agreement
  local limit=$1; shift
  timeout "$limit" python3 benchmarks/study_throughput.py --replications "$@" \
    --mjx-replications 0 --json \
    --out "$OUT/study_throughput.json" 2>&1 | quiet | tee "$OUT/study_log.txt"
}
imitation() {  # TIMEOUT [COHORTS]: the sweep in batched calls (default 1,000 cohorts)
  timeout "$1" python3 benchmarks/imitation_speed.py --no-reference --cohorts "${2:-1000}" \
    --cohort-batch 50 --repeats 1 --json --out "$OUT/imitation_speed.json" 2>&1 | quiet \
    | tee "$OUT/imitation_log.txt"
}
imitation_reference() {  # TIMEOUT: one 8-child cohort, JAX vs the Python-loop reference
  timeout "$1" python3 benchmarks/imitation_speed.py --repeats 1 --json \
    --out "$OUT/imitation_reference.json" 2>&1 | quiet | tee "$OUT/imitation_reference_log.txt"
}
mjx_study() {  # TIMEOUT [LOOKAHEAD...]: one study with MJX rounds (default lookahead 1 and 4)
  local limit=$1; shift
  [ $# -gt 0 ] || set -- 1 4
  timeout "$limit" python3 benchmarks/study_throughput.py --replications 1 --mjx-replications 1 \
    --mjx-lookahead "$@" --agreement 0 --repeats 1 --json \
    --out "$OUT/study_mjx${MJX_TAG:+_$MJX_TAG}.json" 2>&1 | quiet \
    | tee "$OUT/study_mjx${MJX_TAG:+_$MJX_TAG}_log.txt"
}
ppo_share() {  # TIMEOUT MINIBATCHES [ENVS]: ours (and the raw env), 8 updates at ENVS (4,096)
  # $PPO_ARGS: extra expert_vs_brax.py arguments (--skip raw, --set ...), $PPO_TAG: file suffix
  local envs=${3:-4096} tag=$2; [ "${3:-4096}" = 4096 ] || tag="$2_envs_$3"
  tag="$tag${PPO_TAG:+_$PPO_TAG}"
  # shellcheck disable=SC2086
  timeout "$1" python3 benchmarks/expert_vs_brax.py --preset paper --num-envs "$envs" \
    --minibatches "$2" --steps $((envs * 32 * 8)) --eval-serves 64 --skip brax ${PPO_ARGS:-} \
    --json --out "$OUT/ppo_minibatches_$tag.json" 2>&1 | quiet \
    | tee "$OUT/ppo_minibatches_${tag}_log.txt"
}
ppo_flags() {  # TIMEOUT TAG FLAGS: the PPO share (16 minibatches, the raw env too) with FLAGS
  # added to XLA_FLAGS (skipped, saying so, where this XLA does not know them: it would abort)
  local limit=$1 tag=$2 flags="${XLA_FLAGS:-} $3"
  if ! XLA_FLAGS="$flags" python3 -c "import jax; jax.numpy.ones(1).block_until_ready()" \
      >/dev/null 2>&1; then
    echo "ppo_flags $tag: this XLA rejects XLA_FLAGS='$3'; skipped" | tee "$OUT/flags_${tag}_log.txt"
    return 0
  fi
  XLA_FLAGS="$flags" PPO_TAG=$tag ppo_share "$limit" 16
}
xla_flags() {  # the PPO share under Triton GEMMs, then under while loops in CUDA graphs
  ppo_flags 110 triton "--xla_gpu_triton_gemm_any=True"
  ppo_flags 110 cmdbuf_while "--xla_gpu_enable_command_buffer=+WHILE"
}
sim_reference() {  # the sim benchmark at the training batch: the PPO share's reference
  SIM_ARGS="--cpu-steps 200" sim_bench 60 4096
}
sgd_split() {  # the PPO share with 4 epochs and with 1 (their difference: the SGD's part)
  ppo_share 100 16; PPO_TAG=epochs1 PPO_ARGS="--skip raw --epochs 1" ppo_share 80 16
}
share_candidates() {  # [PPO_PY [PPO_PY2]]: main's share, the sim benchmark at 4,096 envs, then
  # the share with each candidate ppo.py in place (tags other, other2), logs packed
  ppo_share 95 16; sim_reference
  ppo_other "${1:-}" 110 other; ppo_other "${2:-}" 110 other2; pack_logs
}
ppo_reset1() {  # the PPO share (16 minibatches) with the restart state drawn at every step
  PPO_TAG=reset1 PPO_ARGS="--skip raw --set rl.ppo.reset_every=1" ppo_share 80 16
}
ppo_other() {  # [PPO_PY] TIMEOUT [TAG]: the PPO share (16 minibatches) with PPO_PY, another
  # mjxcoach/rl/ppo.py, in place (a no-op without PPO_PY); it stays in place, so only other
  # ppo_other calls may follow it
  [ -n "$1" ] || return 0
  cp "$1" mjxcoach/rl/ppo.py && PPO_TAG=${3:-other} PPO_ARGS="--skip raw" ppo_share "$2" 16
}
expert_bench() {  # TIMEOUT: ours vs brax PPO vs the raw envs at the paper's 4,096 envs
  timeout "$1" python3 benchmarks/expert_vs_brax.py --preset paper --num-envs 4096 \
    --minibatches 16 --steps $((4096 * 32 * 8)) --eval-serves 256 --json \
    --out "$OUT/expert_vs_brax.json" 2>&1 | quiet | tee "$OUT/expert_vs_brax_log.txt"
}
train_expert() {  # TIMEOUT [--resume]: --resume continues the run (same warm machine)
  # $EXPERT_TAG names a variant run (runs/expert-paper-TAG, $OUT/expert-TAG.tar.gz) and
  # $EXPERT_ARGS gives it extra train.py arguments (--set key=value ...)
  local run=runs/expert-paper${EXPERT_TAG:+-$EXPERT_TAG} tag=${EXPERT_TAG:+-$EXPERT_TAG}
  [ "${2:-}" = "--resume" ] || rm -rf "$run"
  # shellcheck disable=SC2086
  timeout "$1" python3 train.py expert --preset paper --run-dir "$run" ${EXPERT_ARGS:-} ${2:-} \
    2>&1 | quiet \
    | stdbuf -oL tr '\r' '\n' | grep --line-buffered -v "^$" | tee "$OUT/expert${tag}_log.txt" \
    | tail -n 60
  cp "$run/metrics.jsonl" "$OUT/expert${tag}_metrics.jsonl" 2>/dev/null
  if [ -d "$run/experts" ]; then
    tar -czf "$OUT/experts${tag}.tar.gz" -C "$run" experts eval.json eval_details.json \
      report.md config.json figures
  fi
}
pack_logs() {  # the logs in one archive: at most 8 files come back from $OUT
  (cd "$OUT" && tar -czf logs.tar.gz ./*_log.txt && rm -f ./*_log.txt)
}

case "${1:-1}" in
  1)
    sim_bench 150 4096,65536,262144
    study_bench 150 1 100 1000
    imitation 90 100
    expert_bench 170
    ;;
  2) train_expert 570 ;;
  3) sim_bench 120 4096,65536,262144; study_bench 120 1 1000; train_expert 150 ;;
  4) sim_bench 110 4096,65536,262144; study_bench 110 1 1000 ;;
  5) train_expert "${2:-570}" --resume ;;
  6) sim_bench 95 4096,262144; study_bench 95 1 1000; imitation 75 100; train_expert 280 ;;
  7) sim_bench 90 65536,262144; study_bench 80 1000 ;;
  8) mjx_study 270; ppo_share 100 16
     ppo_reset1 ;;
  9) imitation 240
     EXPERT_TAG=mb4 EXPERT_ARGS="--set rl.ppo.num_minibatches=4" train_expert 230 ;;
  10) ppo_share 150 16 16384; ppo_share 150 4 16384 ;;
  11) EXPERT_TAG=mb4 EXPERT_ARGS="--set rl.ppo.num_minibatches=4" train_expert 220 ;;
  12) imitation_reference 240 ;;
  13) mjx_study 160 4; ppo_share 100 16; imitation 240 ;;
  16) ppo_share 95 16; mjx_study 135 4 ;;
  17) mjx_study 140 4 ;;
  19) ppo_share 100 16
      ppo_reset1 ;;
  20) train_expert 250; ppo_share 100 16
      ppo_reset1 ;;
  21) imitation_reference 200; MJX_TAG=l1 mjx_study 150 1; ppo_share 150 16 16384 ;;
  22) imitation_reference 200; sgd_split; ppo_other "${2:-}" 110; pack_logs ;;
  23) imitation_reference 190; ppo_share 95 16; ppo_other "${2:-}" 110 ;;
  24) imitation_reference 180; ppo_share 95 16 ;;
  25) imitation_reference 180; share_candidates "${2:-}" "${3:-}" ;;
  26) imitation_reference 170; ppo_share 95 16; ppo_other "${2:-}" 110 other; pack_logs ;;
  27) share_candidates "${2:-}" "${3:-}" ;;
  28) sgd_split; sim_reference; pack_logs ;;
  29) xla_flags; pack_logs ;;
  30) sgd_split; sim_reference; xla_flags; pack_logs ;;
  31) train_expert 560 ;;
  32) timeout 400 python3 benchmarks/study_throughput.py --replications 1 1000 \
        --mjx-replications 0 --agreement 1024 --power 100000 --power-chunk 25000 --repeats 2 \
        --json --out "$OUT/study_power.json" 2>&1 | quiet | tee "$OUT/study_power_log.txt" ;;
  33) timeout 500 python3 benchmarks/loader_scaling.py --sizes 20,200 --dir /tmp --json \
        --out "$OUT/loader_scaling.json" 2>&1 | quiet | tee "$OUT/loader_log.txt" ;;
  18) EXPERT_TAG=mb4 EXPERT_ARGS="--set rl.ppo.num_minibatches=4" train_expert 220
      ppo_reset1
      MJX_TAG=l1 mjx_study 150 1 ;;
esac
