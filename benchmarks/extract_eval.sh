#!/bin/bash
# Issue 15 evaluation set at N = 30 per embodiment and task type (docs/extract.md "Results" commands, --limit 30)
# Usage: OUT=DIR bash benchmarks/extract_eval.sh EMBODIMENT   (panda, kuka_wsg50, sim_hand); then
#   python -m benchmarks.extract_table --rescore-kinematics DIR/out DIR/data; python -m benchmarks.extract_table DIR/out
# Extract exits 3 when episodes are skipped (they are scored as misses); the summary JSON is kept either way.
set -e
E=$1; OUT=${OUT:-extract_eval}; mkdir -p $OUT/data $OUT/out; cd $OUT; C=contactflow
for T in pick push near_miss; do
  [ -d data/${E}_$T ] || $C simulate --out data/${E}_$T --episodes 30 --embodiment $E --failure-rate 0 --varied --task $T \
      --object-scale 0.6 1.1 --objects lego jenga cube_small duck mug sphere_small 'toys/*' --seed 100
  $C extract --dataset data/${E}_$T --out out/${E}_${T}_noisy_masks --backends oracle_masks --noise default \
      --score --limit 30 --workers 1 --json --no-progress > out/${E}_${T}_noisy_masks.json || [ $? -eq 3 ]
  # the simulated hand: the human pipeline on its recorded mesh (oracle_hand_mesh); baselines also without
  # noise; no geometric set (nothing estimates a hand mesh here)
  B=--no-baselines; [ $E = sim_hand ] && B=
  $C extract --dataset data/${E}_$T --out out/${E}_${T}_clean_masks --noise none $B \
      --score --limit 30 --workers 1 --json --no-progress > out/${E}_${T}_clean_masks.json || [ $? -eq 3 ]
  [ $E = sim_hand ] && continue
  $C extract --dataset data/${E}_$T --out out/${E}_${T}_noisy_geometric --backends geometric --noise default \
      --no-baselines --score --limit 30 --workers 1 --json --no-progress > out/${E}_${T}_noisy_geometric.json || [ $? -eq 3 ]
done
echo done $E
