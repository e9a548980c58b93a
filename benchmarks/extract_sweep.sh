#!/bin/bash
# Issue 15 noise sweep: each noise alone (default level and a harsher one), oracle_masks, the first 6
# pick episodes per embodiment of the extract_eval.sh sets (docs/extract.md "Noise sweep").
# Usage: OUT=DIR bash benchmarks/extract_sweep.sh EMBODIMENT   (DIR/data from extract_eval.sh); then
#   python -m benchmarks.extract_table DIR/out DIR/sweep
set -e
E=$1; OUT=${OUT:-extract_eval}; mkdir -p $OUT/sweep; cd $OUT
for N in disparity_sigma_px=0.1 disparity_sigma_px=0.3 extrinsic_mm=10,extrinsic_deg=1.0 extrinsic_mm=5,extrinsic_deg=0.5 \
    mask_dilate_px=2,mask_boundary_flip=0.1 mask_dilate_px=3,mask_boundary_flip=0.2 missing_mask_rate=0.05 \
    missing_mask_rate=0.2 time_offset_frames=1; do
  contactflow extract --dataset data/${E}_pick --out sweep/${E}__$N --backends oracle_masks --noise $N --score \
      --limit 6 --workers 1 --no-baselines --json --no-progress > sweep/${E}__$N.json || [ $? -eq 3 ]
done
echo done $E
