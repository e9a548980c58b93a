"""Which levers matter (issue 17): the contact-flow demo model under each parameterization and
sampler step count, on the same 30 held-out clips per embodiment as results_v3 (carry evaluation,
validated object tracker, agent-masked PSNR/SSIM, 95% bootstrap CIs over clips).

Rows: v2 (`tiny_pca`, velocity prediction; git history before the v3 commit, or its training run's
final/), v3 (`tiny_pca_sample`, sample prediction: the committed demo_contactflow) and the residual
variant (`tiny_pca_sample_residual`), each trained 3,000 steps on the same data, latents, init and
config; each imagined with 1, 3 and 20 Euler steps.

usage: python levers_v3.py V2_FINAL V3_DIR RESIDUAL_FINAL PANDA_HELDOUT KUKA_HELDOUT OUT.json
"""

import json
import sys

import torch

from contactflow.demo.carry import carry_clips, carry_table, evaluate_carry, json_ready
from contactflow.model.world_model import ContactFlowWorldModel

torch.set_num_threads(1)
v2, v3, xr, panda, kuka, out = sys.argv[1:7]
models = {"v2 velocity": v2, "v3 sample": v3, "sample + residual": xr}
loaded = {k: ContactFlowWorldModel.from_pretrained(p) for k, p in models.items()}
results, md = {}, []
for label, path in (("panda", panda), ("kuka_wsg50", kuka)):
    clips = carry_clips(path, 64, 64, max_clips=30)
    rows = {}
    for steps in (1, 3, 20):
        r = evaluate_carry(loaded, clips, steps=steps, vae_reference=False, progress=False)
        r.pop("videos")
        for name, s in r["summary"].items():
            if name == "copy frame 0" and steps != 1:
                continue
            rows[name if name == "copy frame 0" else f"{name}, {steps} step{'s' if steps > 1 else ''}"] = s
    results[label] = {"summary": rows, "models": models, "clips": len(clips)}
    md.append(f"### {label} ({len(clips)} held-out clips)\n\n" + carry_table({"summary": rows}) + "\n")
    print(md[-1], flush=True)
json.dump(json_ready(results), open(out, "w"), indent=1)
open(out.replace(".json", ".md"), "w").write("\n".join(md))
