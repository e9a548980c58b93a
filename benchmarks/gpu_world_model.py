"""GPU check of a real-size world-model preset with random weights (no checkpoint needed).

Times one training step (forward + backward + AdamW on the branch, frozen backbone) and one
sampling step (one velocity evaluation; with ``--guidance`` > 1 two) at the preset's clip size
(49x480x832 for ``wan22_ti2v_5b``) and reports the peak GPU memory of each. Latents, the
first-frame latent and text states are random tensors of the right shapes (the VAE and UMT5 are
timed apart with ``--with-vae``). On the CPU, ``--device cpu --tiny`` runs the same code on the
tiny preset as a smoke test.

    python benchmarks/gpu_world_model.py --preset wan22_ti2v_5b --json
    python benchmarks/gpu_world_model.py --preset all --json      # every real preset, one JSON line each
    python benchmarks/gpu_world_model.py --device cpu --tiny

With ``--preset all`` each preset runs at its true size in turn; one that fails (e.g. out of GPU
memory) is reported with its error and the others still run. No GPU figures have been measured
in this repository yet (docs/model.md says so); the CPU smoke test is all that ran here.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def _sync(device):
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _peak_gib(device) -> float | None:
    import torch

    return torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None


def _reset_peak(device):
    import torch

    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


def measure(preset_name: str, device_name: str, frames: int | None, height: int | None, width: int | None,
            dtype_name: str, gradient_checkpointing: bool, guidance: float, repeats: int, with_vae: bool) -> dict:
    import torch

    from contactflow.model.configuration_contactflow import check_clip_size, get_preset
    from contactflow.model.world_model import ContactFlowWorldModel

    device = torch.device(device_name)
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16, "fp32": torch.float32}[dtype_name]
    preset = get_preset(preset_name)
    T, H, W = frames or preset.num_frames, height or preset.height, width or preset.width
    check_clip_size(preset, T, H, W)
    torch.manual_seed(0)
    t0 = time.time()
    model = ContactFlowWorldModel.from_preset(preset, seed=0, device=device)
    for name in ("transformer", "transformer_2"):  # frozen: compute precision; the branch stays fp32 (autocast)
        if getattr(model, name) is not None:
            getattr(model, name).to(dtype)
    build_s = time.time() - t0
    counts = model.parameter_counts().to_dict()
    B = 1
    z, Tl, Hl, Wl = preset.latent_shape(T, H, W)
    latents = torch.randn(B, z, Tl, Hl, Wl, device=device)
    cond = {"z0": latents[:, :, :1].clone()}
    if preset.conditioning in ("i2v", "vace"):
        cond["cond"] = torch.randn_like(latents)
    if preset.conditioning == "vace":
        cond["reactive"] = torch.randn_like(latents)
    control = torch.zeros(B, 7, T, H, W, device=device)
    control[:, :, :, H // 3:H // 3 + 16, W // 3:W // 3 + 16] = 0.5  # a contact patch
    agent = torch.zeros(B, T, H, W, device=device)
    text = torch.randn(B, preset.max_text_len, preset.transformer["text_dim"], device=device, dtype=dtype)
    trainable = [p for n in ("branch", "branch_2") if getattr(model, n) is not None
                 for p in getattr(model, n).parameters()]
    for p in trainable:
        p.requires_grad_(True)
    if gradient_checkpointing:
        for n in ("transformer", "transformer_2", "branch", "branch_2"):
            if getattr(model, n) is not None:
                getattr(model, n).enable_gradient_checkpointing()
    optimizer = torch.optim.AdamW(trainable, lr=1e-5)
    autocast = torch.autocast(device.type, dtype=dtype, enabled=dtype != torch.float32)

    def train_step():
        with autocast:
            loss = model.training_loss(latents, cond, control, agent, text, control_dropout=0.0)["loss"]
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return loss

    @torch.no_grad()
    def sample_step():
        sigma = torch.full((B,), 0.7, device=device)
        with autocast:
            v = model.velocity(latents, sigma, cond, text, control)
            if guidance != 1.0:
                v_u = model.velocity(latents, sigma, cond, text, torch.zeros_like(control))
                v = v_u + guidance * (v - v_u)
        return v

    def timed(fn):
        _reset_peak(device)
        fn()  # warm-up (allocations, kernels, optimizer state)
        _sync(device)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            _sync(device)
            times.append(time.perf_counter() - t)
        return min(times), _peak_gib(device)

    train_s, train_peak = timed(train_step)
    optimizer.state.clear()
    for p in trainable:
        p.grad = None
    sample_s, sample_peak = timed(sample_step)
    result = {"preset": preset.name, "device": str(device), "dtype": dtype_name, "clip": [T, H, W],
              "latent": [z, Tl, Hl, Wl], "tokens": Tl * (Hl // preset.patch[1]) * (Wl // preset.patch[2]),
              "gradient_checkpointing": gradient_checkpointing, "parameters": counts, "build_s": build_s,
              "train_step_s": train_s, "train_peak_gib": train_peak, "sample_step_s": sample_s,
              "sample_peak_gib": sample_peak, "guidance": guidance}
    if with_vae:
        video = torch.rand(B, 3, T, H, W, device=device) * 2 - 1

        def vae_roundtrip():
            with torch.no_grad():
                model.decode_latents(model.encode_video(video))

        result["vae_encode_decode_s"], result["vae_peak_gib"] = timed(vae_roundtrip)
    if device.type == "cuda":
        result["gpu"] = torch.cuda.get_device_name(device)
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="wan22_ti2v_5b", help="a preset name, or 'all' (every real preset)")
    p.add_argument("--device", default="cuda")
    p.add_argument("--tiny", action="store_true", help="use the tiny preset (CPU smoke test)")
    p.add_argument("--frames", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--width", type=int)
    p.add_argument("--dtype", default=None, choices=("bf16", "fp16", "fp32"), help="default: bf16 (cuda), fp32 (cpu)")
    p.add_argument("--no-gradient-checkpointing", action="store_true")
    p.add_argument("--guidance", type=float, default=1.0)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--with-vae", action="store_true", help="also time a VAE encode + decode of the clip")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("gpu_world_model: no CUDA device; run with --device cpu --tiny for the CPU smoke test",
              file=sys.stderr)
        return 2
    if args.device == "cpu":
        torch.set_num_threads(1)
    from contactflow.model.configuration_contactflow import PRESETS

    if args.tiny:
        presets = ["tiny"]
    elif args.preset == "all":
        presets = [name for name, p in PRESETS.items() if p.hf_repo is not None]
    else:
        presets = [args.preset]
    dtype = args.dtype or ("fp32" if args.device == "cpu" else "bf16")
    failed = 0
    for preset in presets:
        try:
            result = measure(preset, args.device, args.frames, args.height, args.width, dtype,
                             not args.no_gradient_checkpointing, args.guidance, args.repeats, args.with_vae)
        except (RuntimeError, MemoryError) as exc:  # e.g. torch.cuda.OutOfMemoryError: report, go on
            if len(presets) == 1:
                raise
            failed += 1
            result = {"preset": preset, "device": args.device, "dtype": dtype, "error": f"{type(exc).__name__}: "
                                                                                       f"{str(exc)[:300]}"}
            if args.device.startswith("cuda"):
                torch.cuda.empty_cache()
        if args.json:
            print(json.dumps(result), flush=True)
        else:
            for k, v in result.items():
                print(f"{k:>24}: {v}")
            print()
    return 1 if failed == len(presets) else 0


if __name__ == "__main__":
    raise SystemExit(main())
