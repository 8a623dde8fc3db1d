#!/usr/bin/env bash
# Everything the GPU machine has to produce, in two calls of under 10 minutes each.
# On this machine first: ../shared/gpu/download_wheels.sh .gpu-wheels (+ hmmlearn for the
# imitation reference), then run `device` with carry [".gpu-wheels"] and the command
#   source .gpu-wheels/install_wheels.sh .gpu-wheels && bash benchmarks/gpu_session.sh PART
# PART 1: benchmarks (sim, study, imitation sweep) -> $OUT/*.json, logs
# PART 2: train the paper expert and pack it -> $OUT/expert.tar.gz (copy to checkpoints/expert/)
# PART 3: a short version of both (sim + study benchmarks, 150 s of paper-preset training)
# PART 4: the sim and study benchmarks only
set -uo pipefail
export PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/card.txt"
quiet() { grep -v -i "warp"; }
case "${1:-1}" in
  1)
    timeout 240 python3 benchmarks/sim_throughput.py --batches 1024,4096,16384,65536,262144 \
      --json --out "$OUT/sim_throughput.json" 2>&1 | quiet | tee "$OUT/sim_log.txt"
    timeout 200 python3 benchmarks/study_throughput.py --replications 1 100 1000 --json \
      --out "$OUT/study_throughput.json" 2>&1 | quiet | tee "$OUT/study_log.txt"
    timeout 120 python3 benchmarks/imitation_speed.py --no-reference --cohorts 1000 \
      --cohort-batch 50 --json 2>&1 | quiet | tee "$OUT/imitation_log.txt"
    ;;
  2)
    rm -rf runs/expert-paper
    timeout 570 python3 train.py expert --preset paper --run-dir runs/expert-paper 2>&1 | quiet \
      | tee "$OUT/expert_log.txt"
    # an interrupted run continues with: python3 train.py expert --preset paper --resume \
    #   --run-dir runs/expert-paper (same warm machine)
    if [ -d runs/expert-paper/expert ]; then
      tar -czf "$OUT/expert.tar.gz" -C runs/expert-paper expert eval.json eval_details.json \
        report.md figures
    fi
    ;;
  3)
    # everything at once in about 7 minutes, for a lease with little device time left
    timeout 120 python3 benchmarks/sim_throughput.py --batches 4096,65536,262144 \
      --json --out "$OUT/sim_throughput.json" 2>&1 | quiet | tee "$OUT/sim_log.txt"
    timeout 120 python3 benchmarks/study_throughput.py --replications 1 1000 --json \
      --out "$OUT/study_throughput.json" 2>&1 | quiet | tee "$OUT/study_log.txt"
    rm -rf runs/expert-paper
    timeout 150 python3 train.py expert --preset paper --run-dir runs/expert-paper 2>&1 | quiet \
      | tr '\r' '\n' | grep -v "^$" | tail -n 40 | tee "$OUT/expert_log.txt"
    cp runs/expert-paper/metrics.jsonl "$OUT/expert_metrics.jsonl" 2>/dev/null
    if [ -d runs/expert-paper/expert ]; then
      tar -czf "$OUT/expert.tar.gz" -C runs/expert-paper expert eval.json eval_details.json \
        report.md figures
    fi
    ;;
  4)
    # only the two benchmarks (about 4 minutes)
    timeout 110 python3 benchmarks/sim_throughput.py --batches 4096,65536,262144 \
      --json --out "$OUT/sim_throughput.json" 2>&1 | quiet | tee "$OUT/sim_log.txt"
    timeout 110 python3 benchmarks/study_throughput.py --replications 1 1000 --json \
      --out "$OUT/study_throughput.json" 2>&1 | quiet | tee "$OUT/study_log.txt"
    ;;
esac
