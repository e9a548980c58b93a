#!/bin/bash
# The demo models v2 (session 5, 2026-12-16), from nothing to the committed checkpoints and their numbers.
# Run on the shared 2-core CPU machine (no GPU), from the repository root with the venv active.
# W is a scratch folder (it was /work/d17); the three trainings ran side by side (~45 min, 1 thread each).
set -e
W=${W:-/tmp/demo_v2}; M=src/contactflow/assets/models; mkdir -p $W
# data: close framing (the cube spans ~8 px of 64x64), Panda only for training; held-out Panda and Kuka-WSG50
contactflow demo-model data --framing close --out $W/train_close --episodes 300 --first-seed 0
contactflow demo-model data --framing close --out $W/heldout_close_panda --episodes 40 --first-seed 1000
contactflow demo-model data --framing close --out $W/heldout_close_kuka_wsg50 --episodes 40 --first-seed 1000 --embodiment kuka_wsg50
contactflow demo-model data --framing close --out $W/sim_heldout --episodes 20 --first-seed 1000
# the codec: 32 principal components of 4-frame 4x4 pixel blocks, fitted by an SVD (seconds)
contactflow demo-model vae --preset tiny_pca --data $W/train_close --out $W/init_pca
# three trainings, differing only in the control (configs: train_config.json next to each model;
# weights=$W/init_pca, data.source=$W/train_close, data.latents_dir=$W/latents_pca, object_weight 5)
contactflow train $M/demo_contactflow/train_config.json --set weights=$W/init_pca --set data.source=$W/train_close \
    --set output_dir=$W/runs/cf --precompute-latents $W/latents_pca --json
for r in no_control:nocf silhouette:sil; do
  contactflow train $M/demo_${r%%:*}/train_config.json --set weights=$W/init_pca --set data.source=$W/train_close \
      --set data.latents_dir=$W/latents_pca --set output_dir=$W/runs/${r##*:} --json
done
for r in cf:demo_contactflow nocf:demo_no_control sil:demo_silhouette; do
  contactflow demo-model package --final $W/runs/${r%%:*}/final --dest $M/${r##*:} \
      --file $W/runs/${r%%:*}/train_log.jsonl --file $W/runs/${r%%:*}/final/train_config.json
done
# held-out numbers (docs/results/model_demo_heldout) and the object-carry table (docs/results/model_carry/results_v2.*)
contactflow demo-model evaluate --model "contact flow=$M/demo_contactflow" --model "robot silhouette=$M/demo_silhouette" \
    --model "no contact flow=$M/demo_no_control" --heldout $W/sim_heldout --out $W/eval_heldout --steps 20 \
    --decode direct --decode first_frame_residual --decode first_frame_composite --vae-reference
contactflow demo-model evaluate-carry --model "contact flow=$M/demo_contactflow" --model "robot silhouette=$M/demo_silhouette" \
    --model "first frame only=$M/demo_no_control" --heldout panda=$W/heldout_close_panda \
    --heldout kuka_wsg50=$W/heldout_close_kuka_wsg50 --out $W/carry --steps 20 --clips 30
