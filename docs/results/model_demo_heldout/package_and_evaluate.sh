#!/bin/bash
# Package the three demo models with the stage-5 decoder (same encoder: latents and models stay valid) and score them.
# (Run in session 3 as `python -m contactflow.model.demo package|evaluate`; the same code is now `contactflow demo-model`.)
set -e
cd /work/main && . .venv/bin/activate
M=/work/demo3/models
for pair in "run_cf:demo_contactflow" "run_nocf:demo_no_control" "run_sil:demo_silhouette"; do
  run=${pair%%:*}; name=${pair##*:}
  contactflow demo-model package --final /work/demo2/$run/final --dest $M/$name --vae-from /work/demo3/vae5 \
    --file /work/demo2/$run/train_log.jsonl --file /work/demo2/$run/train_config.json
  cp src/contactflow/assets/models/$name/vae_log_*.jsonl $M/$name/
  cp /work/demo3/vae5/vae_log.jsonl $M/$name/vae_log_5_decoder_region_weighted.jsonl
done
contactflow demo-model evaluate --model "contact flow=$M/demo_contactflow" \
  --model "robot silhouette=$M/demo_silhouette" --model "no contact flow=$M/demo_no_control" \
  --heldout /work/demo/sim_heldout --out /work/demo3/eval --steps 20 --decode direct --decode first_frame_residual \
  --decode first_frame_composite --strips 3 --vae-reference
