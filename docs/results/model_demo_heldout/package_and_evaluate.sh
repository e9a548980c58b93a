#!/bin/bash
# The demo models v5 (session 8, 2026-12-24: v4 trained for a third cosine cycle on 900 fresh episodes), from nothing
# to the committed checkpoints and their numbers (the v4 steps first, then the v5 block).
# Run on the shared 2-core CPU machine (no GPU), from the repository root with the venv active.
# W is a scratch folder (it was /work/d17 for data and latents, /work/s6 for the v3 runs); two trainings ran
# side by side (~18 min each, 1 thread each). v2 (session 5) was the same with preset tiny_pca (velocity
# prediction), evaluated with --steps 20; its recipe is this file at commit d361291.
set -e
W=${W:-/tmp/demo_v3}; M=src/contactflow/assets/models; mkdir -p $W
# data: close framing (the cube spans ~8 px of 64x64), Panda only for training; held-out Panda and Kuka-WSG50
contactflow demo-model data --framing close --out $W/train_close --episodes 300 --first-seed 0
contactflow demo-model data --framing close --out $W/heldout_close_panda --episodes 40 --first-seed 1000
contactflow demo-model data --framing close --out $W/heldout_close_kuka_wsg50 --episodes 40 --first-seed 1000 --embodiment kuka_wsg50
contactflow demo-model data --framing close --out $W/sim_heldout --episodes 20 --first-seed 1000
# the codec: 32 principal components of 4-frame 4x4 pixel blocks, fitted by an SVD (seconds); the network
# of preset tiny_pca_sample predicts the clean sample
contactflow demo-model vae --preset tiny_pca_sample --data $W/train_close --out $W/init
# three trainings, differing only in the control (configs: train_config.json next to each model;
# weights=$W/init, data.source=$W/train_close, data.latents_dir=$W/latents_pca, object_weight 5, 3,000 steps)
contactflow train $M/demo_contactflow/train_config.json --set weights=$W/init --set data.source=$W/train_close \
    --set output_dir=$W/runs/cf --precompute-latents $W/latents_pca --json
for r in no_control:nocf silhouette:sil; do
  contactflow train $M/demo_${r%%:*}/train_config.json --set weights=$W/init --set data.source=$W/train_close \
      --set data.latents_dir=$W/latents_pca --set output_dir=$W/runs/${r##*:} --json
done
# (v3 was these three runs, packaged as below from runs/<r>/final.) v4: a second 3,000-step cosine cycle from
# the v3 weights, fresh optimizer, seed 1 (the three ran side by side, ~28 min)
for r in cf nocf sil; do
  contactflow train $W/runs/$r/final/train_config.json --set weights=$W/runs/$r/final --set seed=1 \
      --set data.source=$W/train_close --set data.latents_dir=$W/latents_pca --set output_dir=$W/runs/${r}2 --json
done
# v5-v7: cosine cycles of 4,000 steps, each from the previous cycle's weights with a fresh optimizer, on 900 fresh
# episodes (12 min to simulate) encoded with the same codec. fresh_cycle N SEED FIRST_EPISODE [--set ...] trains
# cycle N of the three models (runs/<r>N from runs/<r>N-1; data train_vN+2); package_cycle N packages them with the
# loss log of cycles 1..N and their default sampler steps: 1 (the lever table in docs/model.md)
fresh_cycle() {
  local n=$1 seed=$2 first=$3 v=$(($1 + 2)); shift 3
  contactflow demo-model data --framing close --out $W/train_v$v --episodes 900 --first-seed $first
  for r in cf nocf sil; do
    extra="--set data.latents_dir=$W/latents_v$v"; [ $r = cf ] && extra="--precompute-latents $W/latents_v$v"
    contactflow train $W/runs/$r$((n - 1))/final/train_config.json --set weights=$W/runs/$r$((n - 1))/final \
        --set seed=$seed --set data.source=$W/train_v$v --set output_dir=$W/runs/$r$n --set max_steps=4000 "$@" $extra --json
  done
}
package_cycle() {  # package_cycle N [DEST]: DEST defaults to the committed models' folder $M
  local n=$1 dest=${2:-$M} logs
  for r in cf:demo_contactflow nocf:demo_no_control sil:demo_silhouette; do
    logs=$W/runs/${r%%:*}/train_log.jsonl; for i in $(seq 2 $n); do logs="$logs $W/runs/${r%%:*}$i/train_log.jsonl"; done
    cat $logs > $W/train_log.jsonl
    contactflow demo-model package --final $W/runs/${r%%:*}$n/final --dest $dest/${r##*:} --steps 1 \
        --file $W/train_log.jsonl --file $W/runs/${r%%:*}$n/final/train_config.json
  done
}
# v5 (session 8): cycle 3, seed 2, seeds 2000-2899; the three ran side by side (~26 min). Our run started from the
# committed v4 folders (weights=$M/demo_<r>, stored in float16) with --set time_limit_s=5400.
fresh_cycle 3 2 2000
package_cycle 3
# held-out numbers (docs/results/model_demo_heldout) and the object-carry table (docs/results/model_carry/results_v5.*;
# that run also had --model "contact flow v4=<the v4 demo_contactflow>")
contactflow demo-model evaluate --model "contact flow=$M/demo_contactflow" --model "robot silhouette=$M/demo_silhouette" \
    --model "no contact flow=$M/demo_no_control" --heldout $W/sim_heldout --out $W/eval_heldout \
    --decode direct --decode first_frame_residual --decode first_frame_composite --vae-reference
contactflow demo-model evaluate-carry --model "contact flow=$M/demo_contactflow" --model "robot silhouette=$M/demo_silhouette" \
    --model "first frame only=$M/demo_no_control" --heldout panda=$W/heldout_close_panda \
    --heldout kuka_wsg50=$W/heldout_close_kuka_wsg50 --out $W/carry --clips 30
# the lever table (v2 velocity vs v3 sample vs sample + residual latents; 1, 3, 20 steps): docs/results/model_carry/levers_v3.py
# verify, the three models on the same 30 held-out scenes x 6 candidates per embodiment (docs/verify.md)
for e in panda kuka_wsg50; do
  contactflow verify --model "contact flow=demo_contactflow" "robot silhouette=demo_silhouette" \
      "first frame only=demo_no_control" --scenes 30 --embodiment $e --policy-eval --save $W/verify_save \
      --checkpoint $W/vck --out $W/verify_$e.json
done
# v6 (session 9): cycle 4, seed 3, seeds 3000-3899, the cube's pixels weighted x20 instead of x5. The contact-flow
# run is session 8's lever run (beside three x5 fourth cycles, ~40 min); the two baselines ran in session 9 beside a
# contact-flow run with --set object_weight=50 (~25 min; a lever measured and not committed, docs/model.md). Then the
# three measurements above; the v6 carry table (results_v6.*) also had --model "contact flow, object weight 50=<that
# run, packaged>" --model "contact flow v5=<v5 folder>" --model "robot silhouette v5=<v5 folder>"; verify wrote
# docs/results/verify/v6_*.json
fresh_cycle 4 3 3000 --set object_weight=20
package_cycle 4
# v7 (session 9): cycle 5, seed 4, seeds 4000-4899, object weight x20 (inherited from cycle 4's config); the
# contact-flow run first (alone, --set num_threads=2, ~11 min, 0.16 s/step), then the two baselines side by side (~16
# min, one thread each). Then the three measurements above; the v7 carry table (results_v7.*) also had
# --model "contact flow v6=<v6 folder>" --model "robot silhouette v6=<v6 folder>" --model "first frame only v6=<v6
# folder>"; verify wrote docs/results/verify/v7_*.json
fresh_cycle 5 4 4000
package_cycle 5
# rows SUFFIX DIR appends the three --model rows of one generation (labels "contact flow$SUFFIX", ...) to ROWS;
# lever_measure NAME DIR runs the carry table of ROWS, then verify with the three models in DIR on the same 30 x 6
# candidates per embodiment
rows() { ROWS+=(--model "contact flow$1=$2/demo_contactflow" --model "robot silhouette$1=$2/demo_silhouette"
                --model "first frame only$1=$2/demo_no_control"); }
lever_measure() {
  contactflow demo-model evaluate-carry "${ROWS[@]}" --heldout panda=$W/heldout_close_panda \
      --heldout kuka_wsg50=$W/heldout_close_kuka_wsg50 --out $W/carry_$1 --clips 30
  for e in panda kuka_wsg50; do
    contactflow verify --model "contact flow=$2/demo_contactflow" "robot silhouette=$2/demo_silhouette" \
        "first frame only=$2/demo_no_control" --scenes 30 --embodiment $e --policy-eval --out $W/verify_$1_$e.json
  done
}
# cycles 6 and 7 (session 10): a lever measured and NOT committed (v7 stays the release; docs/model.md, "a sixth
# and a seventh cycle"): the same x20 cycle twice more for the three models, seed 5 on seeds 5000-5899, then seed 6
# on seeds 6000-6899 (our runs paired the trainings side by side, cf6+sil6, nocf6+cf7, sil7+nocf7, one thread each,
# ~17 min per pair), packaged outside the repository; then the carry run with the nine rows v9 / v8 / v7
# (docs/results/model_carry/levers_cycles67.*) and verify with the three v9 folders (levers_cycles67_verify.json)
fresh_cycle 6 5 5000
package_cycle 6 $W/v8
fresh_cycle 7 6 6000
package_cycle 7 $W/v9
ROWS=(); rows " v9" $W/v9; rows " v8" $W/v8; rows " v7" $M; lever_measure cycles67 $W/v9
# weight averaging (session 10): a lever measured and NOT committed (docs/model.md, "averaging the weights of the
# last three cycles"): each model's networks averaged over the ends of cycles 5, 6 and 7, then the same two measurements
# (docs/results/model_carry/levers_average.*, levers_average_verify.json)
for r in cf:demo_contactflow nocf:demo_no_control sil:demo_silhouette; do
  contactflow demo-model package --final $W/runs/${r%%:*}7/final --average $W/runs/${r%%:*}6/final \
      --average $W/runs/${r%%:*}5/final --dest $W/averaged/${r##*:} --steps 1
done
ROWS=(); rows ", averaged" $W/averaged; rows " v7" $M; lever_measure averaged $W/averaged
# second samples for the committed v7 models (session 10): 30 fresh held-out clips per embodiment for the carry table
# (docs/results/model_carry/results_v7_fresh.*) and 30 fresh verify scenes (--seed 30: scenes 30-59;
# docs/results/verify/v7_fresh_scenes.json, which also had the v9 and averaged contact-flow folders as --model rows)
for e in panda kuka_wsg50; do
  contactflow demo-model data --framing close --out $W/fresh_close_$e --episodes 40 --first-seed 1040 --embodiment $e
done
contactflow demo-model evaluate-carry --model "contact flow=$M/demo_contactflow" --model "robot silhouette=$M/demo_silhouette" \
    --model "first frame only=$M/demo_no_control" --heldout panda=$W/fresh_close_panda \
    --heldout kuka_wsg50=$W/fresh_close_kuka_wsg50 --out $W/carry_fresh --clips 30
for e in panda kuka_wsg50; do
  contactflow verify --model "contact flow v7=demo_contactflow" --seed 30 --scenes 30 --embodiment $e --policy-eval \
      --out $W/verify_fresh_$e.json
done
# the unseen gripper's offset (session 11): levers measured and NOT committed (docs/model.md, "the imagined cube sits
# low on the unseen gripper"). The probes first (docs/results/model_carry/offset_probes.{py,json,md}; the two Panda sets
# with the grasp point moved -16 mm / +8 mm), then one contact-flow cycle from v7 (runs/cf5 = the v7 contact-flow run,
# float32) like cycle 6 (seed 5), on 900 fresh episodes with the grasp height varied (seeds 7000-7899): without and
# with the footprint jitter (control_augment; the 0.5 run used the 1-2 px grow of commit dfab536, the 0.8 run the
# 1-4 px smear of the current code); ~11 min each alone on two threads; then the carry table of the four
# contact-flow rows beside v7 (levers_contact_geometry.{json,md}) and verify of the last (levers_contact_geometry_verify.json)
for g in -0.016 0.008; do
  contactflow demo-model data --framing close --out $W/heldout_gh${g}_panda --episodes 40 --first-seed 1000 --grasp-height $g $g
done
contactflow demo-model data --framing close --out $W/train_v10gh --episodes 900 --first-seed 7000 --grasp-height -0.016 0.008
for run in "cf6gh 0" "cf6gha 0.5" "cf6gha2 0.8"; do
  set -- $run
  extra="--set data.latents_dir=$W/latents_v10gh"; [ $1 = cf6gh ] && extra="--precompute-latents $W/latents_v10gh"
  contactflow train $W/runs/cf5/final/train_config.json --set weights=$W/runs/cf5/final --set seed=5 \
      --set data.source=$W/train_v10gh --set output_dir=$W/runs/$1 --set max_steps=4000 --set control_augment=$2 \
      $extra --json
  cat $M/demo_contactflow/train_log.jsonl $W/runs/$1/train_log.jsonl > $W/train_log.jsonl
  contactflow demo-model package --final $W/runs/$1/final --dest $W/$1/demo_contactflow --steps 1 \
      --file $W/train_log.jsonl --file $W/runs/$1/final/train_config.json
done
contactflow demo-model evaluate-carry --model "contact flow, grasp height varied + footprint smear 4 px=$W/cf6gha2/demo_contactflow" \
    --model "contact flow, grasp height varied + footprint jitter=$W/cf6gha/demo_contactflow" \
    --model "contact flow, grasp height varied=$W/cf6gh/demo_contactflow" --model "contact flow v8=$W/v8/demo_contactflow" \
    --model "contact flow=$M/demo_contactflow" --heldout panda=$W/heldout_close_panda \
    --heldout kuka_wsg50=$W/heldout_close_kuka_wsg50 --out $W/carry_contact_geometry --clips 30
for e in panda kuka_wsg50; do
  contactflow verify --model "contact flow, grasp height varied + footprint smear 4 px=$W/cf6gha2/demo_contactflow" \
      --scenes 30 --embodiment $e --policy-eval --out $W/verify_contact_geometry_$e.json
done
python docs/results/model_carry/offset_probes.py docs/results/model_carry/offset_probes.json $W/heldout_close_panda \
    $W/heldout_close_kuka_wsg50 $W/heldout_gh-0.016_panda $W/heldout_gh0.008_panda --model "v7=$M/demo_contactflow" \
    --model "grasp height varied + footprint smear 4 px=$W/cf6gha2/demo_contactflow"
# a second jittered cycle (seed 6, same episodes) and its measurements (levers_contact_geometry_2cycles.{json,md}, the
# second model in levers_contact_geometry_verify.json), then the empty-control probe (empty_control_probe.{py,md})
contactflow train $W/runs/cf6gha2/final/train_config.json --set weights=$W/runs/cf6gha2/final --set seed=6 \
    --set output_dir=$W/runs/cf7gha2 --set max_steps=4000 --json
cat $M/demo_contactflow/train_log.jsonl $W/runs/cf6gha2/train_log.jsonl $W/runs/cf7gha2/train_log.jsonl > $W/train_log.jsonl
contactflow demo-model package --final $W/runs/cf7gha2/final --dest $W/cf7gha2/demo_contactflow --steps 1 \
    --file $W/train_log.jsonl --file $W/runs/cf7gha2/final/train_config.json
contactflow demo-model evaluate-carry --model "contact flow, grasp height varied + footprint smear 4 px, 2 cycles=$W/cf7gha2/demo_contactflow" \
    --model "contact flow, grasp height varied + footprint smear 4 px=$W/cf6gha2/demo_contactflow" \
    --model "contact flow v9=$W/v9/demo_contactflow" --model "contact flow=$M/demo_contactflow" \
    --heldout panda=$W/heldout_close_panda --heldout kuka_wsg50=$W/heldout_close_kuka_wsg50 --out $W/carry_2cycles --clips 30
for e in panda kuka_wsg50; do
  contactflow verify --model "contact flow, grasp height varied + footprint smear 4 px, 2 cycles=$W/cf7gha2/demo_contactflow" \
      --scenes 30 --embodiment $e --policy-eval --out $W/verify_2cycles_$e.json
done
python docs/results/model_carry/empty_control_probe.py $W/heldout_close_panda docs/results/model_carry/empty_control_probe.md \
    "v7 (committed)=$M/demo_contactflow" "v9 (two scripted cycles)=$W/v9/demo_contactflow" \
    "grasp height varied + footprint smear, 1 cycle=$W/cf6gha2/demo_contactflow" \
    "the same, 2 cycles=$W/cf7gha2/demo_contactflow" "first frame only v7=$M/demo_no_control"
# the cycle on scripted failures (session 11; levers_failures.{json,md}, the third model in
# levers_contact_geometry_verify.json, the last row of empty_control_probe.md): one dataset with the failures, its
# latents precomputed, control dropout 0, from the two-cycle jittered model
contactflow demo-model data --framing close --out $W/train_v11fail --episodes 600 --first-seed 9000 \
    --grasp-height -0.016 0.008 --failure-rate 0.35
contactflow train $W/runs/cf7gha2/final/train_config.json --set weights=$W/runs/cf7gha2/final --set seed=8 \
    --set data.source=$W/train_v11fail --set output_dir=$W/runs/cf8fail --set max_steps=4000 \
    --set control_dropout=0.0 --precompute-latents $W/latents_v11fail --json
cat $W/train_log.jsonl $W/runs/cf8fail/train_log.jsonl > $W/train_log_fail.jsonl
contactflow demo-model package --final $W/runs/cf8fail/final --dest $W/cf8fail/demo_contactflow --steps 1 \
    --file $W/train_log_fail.jsonl --file $W/runs/cf8fail/final/train_config.json
N="contact flow, 2 jittered cycles + a cycle with scripted failures"
for e in panda kuka_wsg50; do
  contactflow verify --model "$N=$W/cf8fail/demo_contactflow" --scenes 30 --embodiment $e --policy-eval --out $W/verify_fail_$e.json
done
python docs/results/model_carry/empty_control_probe.py $W/heldout_close_panda $W/empty_fail.md "$N=$W/cf8fail/demo_contactflow"
contactflow demo-model evaluate-carry --model "$N=$W/cf8fail/demo_contactflow" \
    --model "contact flow, grasp height varied + footprint smear 4 px, 2 cycles=$W/cf7gha2/demo_contactflow" \
    --model "contact flow=$M/demo_contactflow" --heldout panda=$W/heldout_close_panda \
    --heldout kuka_wsg50=$W/heldout_close_kuka_wsg50 --out $W/carry_fail --clips 30
# v10 (session 12): the silhouette and first-frame-only models through the same three cycles as the contact-flow
# model above (cf6gha2 -> cf7gha2 -> cf8fail), from their v7 runs (runs/sil5, runs/nocf5), side by side on one thread
# each (~26 min per cycle): the grasp-height data with the footprint jitter 0.8 (seed 5), again (seed 6), then the
# failure data without control dropout (seed 8). control_augment only acts on a model with a control (silhouette:
# its rendered mask is jittered like a footprint; first frame only: no control, nothing to jitter)
for r in sil nocf; do
  contactflow train $W/runs/${r}5/final/train_config.json --set weights=$W/runs/${r}5/final --set seed=5 \
      --set data.source=$W/train_v10gh --set data.latents_dir=$W/latents_v10gh --set output_dir=$W/runs/${r}6gha2 \
      --set max_steps=4000 --set control_augment=0.8 --json
  contactflow train $W/runs/${r}6gha2/final/train_config.json --set weights=$W/runs/${r}6gha2/final --set seed=6 \
      --set output_dir=$W/runs/${r}7gha2 --set max_steps=4000 --json
  contactflow train $W/runs/${r}7gha2/final/train_config.json --set weights=$W/runs/${r}7gha2/final --set seed=8 \
      --set data.source=$W/train_v11fail --set data.latents_dir=$W/latents_v11fail --set output_dir=$W/runs/${r}8fail \
      --set max_steps=4000 --set control_dropout=0.0 --json
done
# package the generation (loss logs of all eight cycles) into $W/v10, then the carry table beside v7
# (results_v10.*) and verify with the three v10 models and v7's contact-flow model on the same 30 x 6 candidates per
# embodiment (the anticipation of session 12: a hand closed away from the object never carries it; docs/verify.md)
cp -r $M $W/v7
for r in cf:demo_contactflow nocf:demo_no_control sil:demo_silhouette; do
  k=${r%%:*}; name=${r##*:}
  cat $W/v7/$name/train_log.jsonl $W/runs/${k}6gha2/train_log.jsonl $W/runs/${k}7gha2/train_log.jsonl \
      $W/runs/${k}8fail/train_log.jsonl > $W/train_log.jsonl
  contactflow demo-model package --final $W/runs/${k}8fail/final --dest $W/v10/$name --steps 1 \
      --file $W/train_log.jsonl --file $W/runs/${k}8fail/final/train_config.json
done
ROWS=(); rows "" $W/v10; rows " v7" $W/v7
contactflow demo-model evaluate-carry "${ROWS[@]}" --heldout panda=$W/heldout_close_panda \
    --heldout kuka_wsg50=$W/heldout_close_kuka_wsg50 --out $W/carry_v10 --clips 30
for e in panda kuka_wsg50; do
  contactflow verify --model "contact flow=$W/v10/demo_contactflow" "robot silhouette=$W/v10/demo_silhouette" \
      "first frame only=$W/v10/demo_no_control" "contact flow v7=$W/v7/demo_contactflow" --scenes 30 --embodiment $e \
      --policy-eval --save $W/verify_v10_save --checkpoint $W/vck_v10 --out $W/verify_v10_$e.json
done
contactflow demo-model evaluate --model "contact flow=$W/v10/demo_contactflow" --model "robot silhouette=$W/v10/demo_silhouette" \
    --model "no contact flow=$W/v10/demo_no_control" --heldout $W/sim_heldout --out $W/eval_heldout_v10 \
    --decode direct --decode first_frame_residual --decode first_frame_composite --vae-reference
# second samples for v10 (after copying $W/v10 into $M): the 30 fresh carry clips of v7's second sample
# (results_v10_fresh.*) and 30 fresh verify scenes with v7's contact-flow model beside (v10_fresh_scenes.json holds
# the summaries, policy evaluations and acceptances per kind of the two files verify wrote)
ROWS=(); rows "" $M
contactflow demo-model evaluate-carry "${ROWS[@]}" --heldout panda=$W/fresh_close_panda \
    --heldout kuka_wsg50=$W/fresh_close_kuka_wsg50 --out $W/carry_v10_fresh --clips 30
for e in panda kuka_wsg50; do
  contactflow verify --model "contact flow=$M/demo_contactflow" "contact flow v7=$W/v7/demo_contactflow" --seed 30 \
      --scenes 30 --embodiment $e --policy-eval --out $W/verify_v10_fresh_$e.json
done
# session 13: results_v10.* and results_v10_fresh.* rewritten by the two evaluate-carry lines above, run with the
# committed models ($M for the v10 rows, $W/v7 for the v7 rows), to add the "By the first frame" split
# (first_frame_object_fraction per clip); every summary and per-clip score is unchanged
ROWS=(); rows "" $M; rows " v7" $W/v7
contactflow demo-model evaluate-carry "${ROWS[@]}" --heldout panda=$W/heldout_close_panda \
    --heldout kuka_wsg50=$W/heldout_close_kuka_wsg50 --out $W/carry_v10 --clips 30
# session 13, the reference-frame lever (docs/results/model_carry/levers_reference_frame.{json,md}; contact flow only,
# fine-tuned from v10's final weights on the failure data, ~0.3-0.45 s/step here): one cycle without / with the
# reference frame; a second at window stride 1 (its own latents); a third with the cube painted out of 30% of the
# first frames. Then the carry tables on both samples and the sensitivity probe
for r in noref:false ref:true; do
  n=${r%%:*}; v=${r##*:}
  contactflow train $W/runs/cf8fail/final/train_config.json --set weights=$W/runs/cf8fail/final --set seed=9 \
      --set output_dir=$W/runs/cf9$n --set max_steps=3000 --set reference_frame=$v --json
done
contactflow train $W/runs/cf9ref/final/train_config.json --set weights=$W/runs/cf9ref/final --set seed=10 \
    --set output_dir=$W/runs/cf10ref --set max_steps=4000 --set data.window_stride=1 \
    --precompute-latents $W/latents_v11fail_s1 --set reference_frame=true --json
contactflow train $W/runs/cf9noref/final/train_config.json --set weights=$W/runs/cf9noref/final --set seed=10 \
    --set output_dir=$W/runs/cf10noref --set max_steps=4000 --set data.window_stride=1 \
    --set data.latents_dir=$W/latents_v11fail_s1 --json
contactflow train $W/runs/cf10ref/final/train_config.json --set weights=$W/runs/cf10ref/final --set seed=11 \
    --set output_dir=$W/runs/cf11refdrop --set max_steps=3000 --set reference_frame=true \
    --set first_frame_object_dropout=0.3 --json
REF=(--model "contact flow v10=$M/demo_contactflow"
     --model "v10 + 1 cycle=$W/runs/cf9noref/final" --model "v10 + 1 cycle, reference frame=$W/runs/cf9ref/final"
     --model "v10 + 2 cycles=$W/runs/cf10noref/final" --model "v10 + 2 cycles, reference frame=$W/runs/cf10ref/final"
     --model "v10 + 3 cycles, reference frame, object hidden in 30% of first frames=$W/runs/cf11refdrop/final")
for s in heldout fresh; do
  contactflow demo-model evaluate-carry "${REF[@]}" --steps 1 --heldout panda=$W/${s}_close_panda \
      --heldout kuka_wsg50=$W/${s}_close_kuka_wsg50 --out $W/carry_reference_$s --clips 30
  for r in cf9ref cf10ref cf11refdrop; do
    python docs/results/model_carry/reference_sensitivity.py $W/runs/$r/final $W/${s}_close_panda
  done
done
# the fourth cycle of the reference-frame line (levers_reference_frame.md, "Fourth cycle"), its carry tables beside
# v10 on both samples, and its sensitivity probe
contactflow train $W/runs/cf11refdrop/final/train_config.json --set weights=$W/runs/cf11refdrop/final --set seed=12 \
    --set output_dir=$W/runs/cf12refdrop --set max_steps=2500 --set learning_rate=0.0002 --set reference_frame=true \
    --set first_frame_object_dropout=0.15 --json
REF4=(--model "contact flow v10=$M/demo_contactflow" --model "v10 + 2 cycles, reference frame=$W/runs/cf10ref/final"
      --model "v10 + 3 cycles, reference frame, object hidden in 30% of first frames=$W/runs/cf11refdrop/final"
      --model "v10 + 4 cycles, reference frame, object hidden in 15% of first frames, lr 2e-4=$W/runs/cf12refdrop/final")
for s in heldout fresh; do
  contactflow demo-model evaluate-carry "${REF4[@]}" --steps 1 --heldout panda=$W/${s}_close_panda \
      --heldout kuka_wsg50=$W/${s}_close_kuka_wsg50 --out $W/carry_reference4_$s --clips 30
  python docs/results/model_carry/reference_sensitivity.py $W/runs/cf12refdrop/final $W/${s}_close_panda
done
# session 14, the v11 models: the silhouette and first-frame-only lineages through the same four reference-frame
# cycles as the contact-flow probe above (cf9ref .. cf12refdrop: seeds 9-12; 3,000 steps at window stride 4, then
# 4,000 at stride 1 on $W/latents_v11fail_s1, 3,000 with the cube painted out of 30% of the first frames, 2,500 with
# 15% at lr 2e-4; the two side by side, one thread each, ~0.3-0.6 s/step), packaged with the loss log of all twelve
# cycles into $W/v11 (measured, NOT adopted: verify got worse; $M stays v10), then verify of the three v11 models and v10's contact-flow model on the
# same 30 x 6 candidates per embodiment, the carry tables of both samples beside v10 (results_v11{,_fresh}.*), and
# the held-out evaluation (docs/results/model_carry/results_v11_demo_heldout.md)
for k in sil nocf; do
  C="--set num_threads=1 --set time_limit_s=4000 --json"
  contactflow train $W/runs/${k}8fail/final/train_config.json --set weights=$W/runs/${k}8fail/final --set seed=9 \
      --set output_dir=$W/runs/${k}9ref --set max_steps=3000 --set reference_frame=true $C
  contactflow train $W/runs/${k}9ref/final/train_config.json --set weights=$W/runs/${k}9ref/final --set seed=10 \
      --set output_dir=$W/runs/${k}10ref --set max_steps=4000 --set data.window_stride=1 \
      --set data.latents_dir=$W/latents_v11fail_s1 --set reference_frame=true $C
  contactflow train $W/runs/${k}10ref/final/train_config.json --set weights=$W/runs/${k}10ref/final --set seed=11 \
      --set output_dir=$W/runs/${k}11refdrop --set max_steps=3000 --set reference_frame=true \
      --set first_frame_object_dropout=0.3 $C
  contactflow train $W/runs/${k}11refdrop/final/train_config.json --set weights=$W/runs/${k}11refdrop/final --set seed=12 \
      --set output_dir=$W/runs/${k}12refdrop --set max_steps=2500 --set learning_rate=0.0002 --set reference_frame=true \
      --set first_frame_object_dropout=0.15 $C
done
# $W/v10 is the v10 block's packaging above (the committed v10 models)
for r in cf:demo_contactflow nocf:demo_no_control sil:demo_silhouette; do
  k=${r%%:*}; name=${r##*:}
  cat $W/v10/$name/train_log.jsonl $W/runs/${k}9ref/train_log.jsonl $W/runs/${k}10ref/train_log.jsonl \
      $W/runs/${k}11refdrop/train_log.jsonl $W/runs/${k}12refdrop/train_log.jsonl > $W/train_log.jsonl
  contactflow demo-model package --final $W/runs/${k}12refdrop/final --dest $W/v11/$name --steps 1 \
      --file $W/train_log.jsonl --file $W/runs/${k}12refdrop/final/train_config.json
done
for e in panda kuka_wsg50; do
  contactflow verify --model "contact flow=$W/v11/demo_contactflow" "robot silhouette=$W/v11/demo_silhouette" \
      "first frame only=$W/v11/demo_no_control" "contact flow v10=$W/v10/demo_contactflow" --scenes 30 --embodiment $e \
      --policy-eval --save $W/verify_v11_save --checkpoint $W/vck_v11 --out $W/verify_v11_$e.json
done
ROWS=(); rows "" $W/v11; rows " v10" $W/v10
for s in heldout: fresh:_fresh; do
  contactflow demo-model evaluate-carry "${ROWS[@]}" --heldout panda=$W/${s%%:*}_close_panda \
      --heldout kuka_wsg50=$W/${s%%:*}_close_kuka_wsg50 --out $W/carry_v11${s##*:} --clips 30
done
contactflow demo-model evaluate --model "contact flow=$W/v11/demo_contactflow" --model "robot silhouette=$W/v11/demo_silhouette" \
    --model "no contact flow=$W/v11/demo_no_control" --heldout $W/sim_heldout --out $W/eval_heldout_v11 \
    --decode direct --decode first_frame_residual --decode first_frame_composite --vae-reference
