#!/usr/bin/env bash
# The keypoint detector trained with fewer steps than the pipeline's 2,500, on the same frames and settings,
# against the pipeline's own detector: bench keypoints' probes on the held-out demos of each chain.
#   docs/experiments/scripts/detector_budget.sh RUN OUT [ITERATIONS...]
# RUN: a finished `./visirl pipeline` folder (runs/pipeline); OUT: a new folder for the detectors and figures.
# Trains one detector per ITERATIONS (default 1250) for the image chain (RUN/data) and the points chain
# (RUN/points/data), 2 threads each, one after the other (run nothing else beside it: it times them).
set -euo pipefail
run=${1:?RUN: a pipeline folder}; out=${2:?OUT: a folder for the results}; shift 2
iters=("${@:-1250}")
here=$(cd "$(dirname "$0")/../../.." && pwd)
mkdir -p "$out"
for chain in image points; do
  root=$run; [ "$chain" = points ] && root=$run/points
  for n in "${iters[@]}"; do
    ckpt=$out/${chain}_kp$n.safetensors
    start=$(date +%s)
    "$here/visirl" train keypoints --data "$root/data/explore" "$root/data/demos" --out "$ckpt" --no-resume \
      --iterations "$n" --image-size 96 --num-keypoints 10 --threads 2 --seed 0 > "$out/${chain}_kp$n.log" 2>&1
    echo "$chain $n iterations: $(( $(date +%s) - start )) s" | tee -a "$out/times.txt"
    "$here/visirl" bench keypoints --checkpoint "$ckpt" --probe-data "$root/data/explore" "$root/data/demos" \
      --test-data "$root/data/heldout_demos" --json "$out/${chain}_kp${n}_bench.json" > "$out/${chain}_kp$n.bench" 2>&1
  done
  "$here/visirl" bench keypoints --checkpoint "$root/models/keypoints.safetensors" \
    --probe-data "$root/data/explore" "$root/data/demos" --test-data "$root/data/heldout_demos" \
    --json "$out/${chain}_kp2500_bench.json" > "$out/${chain}_kp2500.bench" 2>&1
done
