"""The CPU demo model: simulator data, and the held-out evaluation against baselines.

The recipe (docs/model.md has the exact commands and the numbers):

1. ``generate_demo_data(out, episodes)``: scripted Panda pick-and-place of a 5 cm cube into a tray
   (``contactflow.sim``), 64x64 exterior camera at a fixed distance/elevation/azimuth (the look-at
   point follows the scene), random cube hue, random cube and tray positions (so the target differs
   per episode), 33 frames at 8 FPS, no scripted failures or distractors.
2. ``contactflow train`` twice with the same TrainConfig, once with ``use_control=False``.
3. ``evaluate_demo``: held-out episodes, agent-masked PSNR/SSIM and the cube's position error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def demo_sim_config(width: int = 64, height: int = 64, num_frames: int = 33):
    """The SimConfig of the demo data (see the module docstring)."""
    from contactflow.sim.config import AppearanceRanges, CameraRanges, SimConfig

    return SimConfig(
        objects=("cube_small",), failure_rate=0.0, width=width, height=height, fps=8.0, num_frames=num_frames,
        camera=CameraRanges(distance=(0.7, 0.7), azimuth_deg=(0.0, 0.0), elevation_deg=(50.0, 50.0),
                            fov_deg=(45.0, 45.0), target_jitter=0.0),
        appearance=AppearanceRanges(randomize_colors=True, object_saturation=(0.9, 1.0), object_value=(0.9, 1.0),
                                    table_gray=(0.6, 0.6), light_azimuth_deg=(45.0, 45.0),
                                    light_elevation_deg=(60.0, 60.0), ambient=(0.6, 0.6), diffuse=(0.45, 0.45),
                                    specular=(0.1, 0.1)),
        distractors=(0, 0))


def generate_demo_data(out: str | Path, episodes: int, first_seed: int = 0, progress: bool = True) -> Path:
    """Simulate ``episodes`` demo episodes (seeds ``first_seed ..``) into a LeRobot dataset at ``out``."""
    from tqdm import tqdm

    from contactflow.data.lerobot import LeRobotWriter
    from contactflow.sim.runner import simulate_episode

    config = demo_sim_config()
    with LeRobotWriter(out, fps=config.fps) as writer:
        for seed in tqdm(range(first_seed, first_seed + episodes), desc="simulate", disable=not progress):
            writer.add_episode(simulate_episode(config, seed))
    return Path(out)


def object_centroid_from_color(frame: np.ndarray, color: np.ndarray, tolerance: float = 60.0,
                               min_pixels: int = 2) -> np.ndarray | None:
    """(row, col) centroid of the pixels within ``tolerance`` (RGB L2) of ``color``, or None."""
    dist = np.linalg.norm(frame.astype(np.float32) - color[None, None].astype(np.float32), axis=-1)
    rows, cols = np.nonzero(dist < tolerance)
    if rows.size < min_pixels:
        return None
    return np.array([rows.mean(), cols.mean()])


def evaluate_demo(models: dict, heldout: str | Path, start: int = 12, num_frames: int = 17, steps: int = 20,
                  seed: int = 0, guidance: float = 1.0, progress: bool = True, keep_videos: int = 0,
                  decodes: tuple[str, ...] = ("direct",), control_sources: dict | None = None,
                  flow_dir: str | Path | None = None, vae_reference: bool = False) -> dict:
    """Score models on held-out episodes against the ground truth (frames 1 .. T-1 of one window).

    Args:
        models: name -> ContactFlowWorldModel (each imagines from the real first frame and the
            ground-truth contact flow); ``"copy frame 0"`` is always added as a baseline.
        heldout: LeRobot dataset of held-out episodes (targets differ from training).
        start: first frame of the window scored in every episode.
        guidance: classifier-free guidance on the control (1 = none; see ``imagine``).
        decodes: ``imagine`` decode modes to score (each model appears once per mode, named
            ``"<name> [<mode>]"``).
        control_sources: model name -> ``ClipDataConfig.control_source`` it was trained with
            (default ``"contact_flow"``); a ``"robot_silhouette"`` model gets the clip's agent
            mask as its control.
        flow_dir: extraction output (``<episode_id>.cflow.safetensors``) whose contact flow the
            models imagine from; None = the simulator's ground-truth contact patch. A clip whose
            episode has no extracted flow is skipped and listed under ``"skipped"``.
        vae_reference: also score ``"VAE round trip"``: the ground-truth clip encoded and decoded
            by the first model's VAE (``direct`` decoding), the upper bound of what any world model
            on that VAE can show.

    Returns:
        ``{"per_model": {name: {"psnr_masked", "ssim_masked", "object_error_px", ...}},
        "per_clip": [...], "videos": {...}}``. PSNR/SSIM are computed outside the ground-truth
        agent mask (robot pixels); the object error is the distance (pixels at the model's
        resolution) between the cube's centroid in the ground truth (segmentation) and in the
        prediction (pixels of the cube's frame-0 color); a frame where the prediction shows no
        such pixels counts the cube as not moved (its frame-0 position).
    """
    import torch
    from tqdm import tqdm

    from contactflow.core.errors import FileFormatError, ValidationError
    from contactflow.metrics.masked import psnr_frames, ssim_frames
    from contactflow.model.dataset import (
        ClipDataConfig,
        ContactFlowClipDataset,
        resize_crop_mask,
        resize_plan,
        silhouette_control,
        vae_fingerprint,
    )

    reference = next(iter(models.values()))  # its preset sizes the clips, its VAE makes the reference row
    first = reference.preset
    data = ContactFlowClipDataset(ClipDataConfig(source=str(heldout), num_frames=num_frames, window_stride=1,
                                                 height=first.height, width=first.width, cache_windows=False,
                                                 flow_dir=None if flow_dir is None else str(flow_dir)))
    indices = [i for i, (_, s) in enumerate(data.windows) if s == start]
    needs_static = any(d != "direct" for d in decodes)  # models that share a VAE share its static reference
    vae_keys = {name: vae_fingerprint(m.vae) for name, m in models.items()} if needs_static else {}
    names = [f"{n} [{d}]" for n in models for d in decodes] + ["copy frame 0"]
    if vae_reference:
        names.append("VAE round trip")
    per_clip, videos, skipped = [], {}, []
    for n_clip, index in enumerate(tqdm(indices, desc="evaluate", disable=not progress)):
        try:
            w = data.window(index)
        except FileFormatError as exc:  # no extracted flow for this episode (extraction skipped it)
            skipped.append({"episode_id": data.windows[index][0], "reason": str(exc)})
            continue
        gt, agent, control = w["rgb"], w["agent_mask"], w["control"]
        stream = w["episode"].camera_stream(data.config.camera)
        cam = stream.camera
        rw, rh, left, top = resize_plan(cam.width, cam.height, first.width, first.height)
        obj_ids = stream.label_ids("object/")
        obj_masks = np.stack([resize_crop_mask(np.isin(stream.segmentation[t], obj_ids), rw, rh, left, top,
                                               first.width, first.height)
                              for t in range(w["start"], w["start"] + num_frames)])
        color = gt[0][obj_masks[0]].mean(axis=0) if obj_masks[0].any() else None
        preds, statics = {}, {}
        sources = control_sources or {}
        for name, m in models.items():
            ctrl = silhouette_control(agent) if sources.get(name) == "robot_silhouette" else control
            latents = m.imagine(gt[0], ctrl, steps=steps, seed=seed, guidance=guidance, return_latents=True)
            static = None
            if needs_static:
                key = vae_keys[name]
                if key not in statics:
                    statics[key] = m.static_reference(gt[0], num_frames)
                static = statics[key]
            for d, frames in m.render_modes(latents, gt[0], tuple(decodes), static).items():
                preds[f"{name} [{d}]"] = frames[0]
        preds["copy frame 0"] = np.repeat(gt[:1], num_frames, axis=0)
        if vae_reference:
            clip = torch.from_numpy(gt.astype(np.float32) / 127.5 - 1.0).permute(3, 0, 1, 2)[None]
            with torch.no_grad():
                preds["VAE round trip"] = reference.render(reference.encode_video(clip.to(reference.device)), gt[0])[0]
        valid = ~agent[1:]
        row = {"episode_id": w["episode_id"], "start": w["start"]}
        p0 = np.argwhere(obj_masks[0]).mean(axis=0) if obj_masks[0].any() else None
        for name, pred in preds.items():
            psnr = psnr_frames(pred[1:], gt[1:], valid)
            ssim = ssim_frames(pred[1:], gt[1:], valid)
            errors = []
            for t in range(1, num_frames):
                if obj_masks[t].sum() < 2 or color is None:
                    continue  # cube hidden (occluded by the gripper) in the ground truth
                truth = np.argwhere(obj_masks[t]).mean(axis=0)
                found = object_centroid_from_color(pred[t], color)
                errors.append(float(np.linalg.norm((found if found is not None else p0) - truth)))
            row[name] = {"psnr_masked": float(np.mean(psnr)), "ssim_masked": float(np.mean(ssim)),
                         "object_error_px": float(np.mean(errors)) if errors else float("nan")}
        per_clip.append(row)
        if n_clip < keep_videos:
            videos[w["episode_id"]] = {"gt": gt, "flow": w["flow"], "camera": w["camera"], **preds}
    if not per_clip:
        raise ValidationError(f"{heldout}: clips starting at frame {start}", "at least one clip with contact flow",
                              f"none of {len(indices)} ({skipped[0]['reason'] if skipped else 'no such window'})")
    summary = {}
    for name in names:
        vals = {k: np.array([r[name][k] for r in per_clip]) for k in ("psnr_masked", "ssim_masked", "object_error_px")}
        summary[name] = {k: float(np.nanmean(v)) for k, v in vals.items()}
        summary[name]["clips"] = len(per_clip)
    return {"per_model": summary, "per_clip": per_clip, "videos": videos, "skipped": skipped,
            "settings": {"start": start, "num_frames": num_frames, "steps": steps, "seed": seed, "guidance": guidance,
                         "heldout": str(heldout), "contact_flow": "ground truth" if flow_dir is None
                         else f"extracted ({flow_dir})"}}


def results_table(result: dict) -> str:
    """The per-model summary as a markdown table."""
    lines = ["| model | PSNR, agent masked (dB) | SSIM, agent masked | cube position error (px, 64x64) |",
             "|---|---|---|---|"]
    for name, r in result["per_model"].items():
        lines.append(f"| {name} | {r['psnr_masked']:.2f} | {r['ssim_masked']:.3f} | {r['object_error_px']:.2f} |")
    return "\n".join(lines)


def wins(result: dict, a: str, b: str, key: str, higher_is_better: bool = True) -> int:
    """In how many clips model ``a`` beats model ``b`` on ``key``."""
    n = 0
    for row in result["per_clip"]:
        x, y = row[a][key], row[b][key]
        if np.isfinite(x) and np.isfinite(y) and ((x > y) if higher_is_better else (x < y)):
            n += 1
    return n


def save_strip(path: str | Path, videos: dict, frames=(0, 4, 8, 12, 16), scale: int = 3) -> Path:
    """A PNG: one row per video (ground truth first), the given frames side by side."""
    from PIL import Image

    rows = [np.concatenate([v[t] for t in frames], axis=1) for v in videos.values()]
    img = Image.fromarray(np.concatenate(rows, axis=0))
    img = img.resize((img.width * scale, img.height * scale), Image.Resampling.NEAREST)
    img.save(path)
    return Path(path)


def main(argv=None) -> int:
    """``python -m contactflow.model.demo generate|evaluate ...`` (the demo's two non-train steps)."""
    import argparse
    import json

    import torch

    from contactflow.model.configuration_contactflow import DECODE_MODES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="simulate demo episodes into a LeRobot dataset")
    g.add_argument("--out", required=True)
    g.add_argument("--episodes", type=int, required=True)
    g.add_argument("--first-seed", type=int, default=0)
    k = sub.add_parser("package", help="copy a trained model into a small committable directory")
    k.add_argument("--final", required=True, help="`contactflow train` output final/")
    k.add_argument("--dest", required=True)
    k.add_argument("--vae-from", help="checkpoint whose (decoder-fine-tuned) VAE replaces the model's")
    k.add_argument("--file", action="append", default=[], help="extra file copied next to the model")
    e = sub.add_parser("evaluate", help="score models on held-out episodes")
    e.add_argument("--model", action="append", required=True, metavar="NAME=DIR")
    e.add_argument("--heldout", required=True)
    e.add_argument("--out", required=True, help="results directory (results.json, results.md, strips)")
    e.add_argument("--steps", type=int, default=20)
    e.add_argument("--guidance", type=float, default=1.0, help="classifier-free guidance on the control")
    e.add_argument("--start", type=int, default=12)
    e.add_argument("--decode", action="append", default=None, choices=DECODE_MODES)
    e.add_argument("--strips", type=int, default=3, help="picture strips of the first n clips")
    e.add_argument("--vae-reference", action="store_true", help="also score the VAE round trip of the truth")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.cmd == "generate":
        generate_demo_data(args.out, args.episodes, args.first_seed)
        return 0
    if args.cmd == "package":
        print(package_model(args.final, args.dest, args.vae_from, tuple(args.file)))
        return 0
    from contactflow.demo.run import checkpoint_control_source
    from contactflow.model.world_model import ContactFlowWorldModel

    models, sources = {}, {}
    for spec in args.model:
        name, path = spec.split("=", 1)
        models[name] = ContactFlowWorldModel.from_pretrained(path)
        sources[name] = checkpoint_control_source(Path(path))
    decodes = tuple(args.decode or ("direct",))
    result = evaluate_demo(models, args.heldout, start=args.start, steps=args.steps, guidance=args.guidance,
                           keep_videos=args.strips,
                           decodes=decodes, control_sources=sources, vae_reference=args.vae_reference)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i, (eid, vids) in enumerate(result.pop("videos").items()):
        shown = {"gt": vids["gt"], **{k: v for k, v in vids.items() if k not in ("gt", "flow", "camera")}}
        save_strip(out / f"strip_{i}_{eid}.png", shown)
    names = list(result["per_model"])
    result["wins"] = {f"{a} vs {b}": {k: wins(result, a, b, k, k != "object_error_px")
                                      for k in ("psnr_masked", "ssim_masked", "object_error_px")}
                      for a in names for b in names if a != b}
    (out / "results.json").write_text(json.dumps(result, indent=2))
    (out / "results.md").write_text(results_table(result) + "\n")
    print(results_table(result))
    return 0



def package_model(final_dir: str | Path, dest: str | Path, vae_from: str | Path | None = None,
                  files: tuple = (), half: bool = True) -> Path:
    """Copy a trained model into a small committable directory.

    Args:
        final_dir: ``contactflow train`` output ``final/``.
        dest: target directory (e.g. ``src/contactflow/assets/models/demo_contactflow``).
        vae_from: a checkpoint whose VAE replaces the model's (the decoder-only fine-tune: the
            encoder, hence the latents the model was trained on, is the same).
        files: extra files copied next to the model (training log, config, command).
        half: store transformer, branch and text encoder in float16 (loaded back as float32).
    """
    import json
    import shutil

    import torch

    from contactflow.model.world_model import ContactFlowWorldModel

    model = ContactFlowWorldModel.from_pretrained(final_dir)
    if vae_from is not None:
        vae = ContactFlowWorldModel.from_pretrained(vae_from).vae
        enc_a, enc_b = model.vae.encoder.state_dict(), vae.encoder.state_dict()
        if not all(torch.equal(enc_a[k], enc_b[k]) for k in enc_a):
            from contactflow.core.errors import ValidationError

            raise ValidationError("vae_from", "a VAE with the same encoder (decoder-only fine-tune)",
                                  f"{vae_from} has another encoder")
        model.vae = vae
    if half:
        for name in ("transformer", "branch", "text_encoder"):
            getattr(model, name).to(torch.float16)
    dest = Path(dest)
    if dest.exists():
        shutil.rmtree(dest)
    meta = json.loads((Path(final_dir) / "contactflow.json").read_text())
    extra = {k: v for k, v in meta.items() if k not in ("format_version", "preset", "components")}
    extra["packaged"] = {"from": str(final_dir), "vae_from": None if vae_from is None else str(vae_from),
                         "stored_dtype": "float16" if half else "float32"}
    model.save_pretrained(dest, extra=extra)
    for f in files:
        shutil.copy(f, dest / Path(f).name)
    return dest


if __name__ == "__main__":
    raise SystemExit(main())
