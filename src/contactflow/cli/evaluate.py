"""``contactflow evaluate``: score predicted clips against ground truth (agent-masked metrics, FID, FVD)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import ContactFlowError, ValidationError
from contactflow.core.io import load_flow
from contactflow.core.viz import overlay
from contactflow.metrics import weights as W
from contactflow.metrics.evaluate import (
    FRAME_METRICS,
    METRICS,
    NETWORK_METRICS,
    EvalConfig,
    evaluate_clips,
    load_clip_dirs,
    load_extractors,
    parse_metrics,
)
from contactflow.report import ClipEntry, write_report
from contactflow.report.html import SimpleTable

METRIC_WEIGHTS = {"lpips": ("torchvision_alexnet", "lpips_alex_lin"), "fid": ("inception_fid",),
                  "fvd": ("i3d_torchscript",), "dreamsim": ("dreamsim_ensemble",)}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate", help=VERBS["evaluate"],
        description="Score predicted clips against ground truth, paired by name. PSNR/SSIM/LPIPS/DreamSim are "
                    "computed on the valid region = NOT the agent mask (when --masks is given); FID and FVD on full "
                    "frames. Without --metrics, PSNR and SSIM always run and each network metric runs when its "
                    "weights are in the weights directory ($CONTACTFLOW_WEIGHTS, default "
                    "~/.cache/contactflow/weights); the skipped ones are listed with the reason.")
    p.add_argument("--pred", required=True, type=Path, help="folder of predicted clips (mp4 files or frame folders)")
    p.add_argument("--gt", required=True, type=Path, help="folder of ground-truth clips, same names as --pred")
    p.add_argument("--masks", type=Path, default=None,
                   help="folder of agent masks, same names (<name>.agentmask.npz as extraction and `contactflow "
                        "imagine` write them, mask videos, or folders of PNGs; nonzero = agent)")
    p.add_argument("--resize", action="store_true",
                   help="when a prediction is smaller/larger than its ground truth, cut the ground truth and mask to "
                        "the prediction's size as the model's processor does (cover + center crop); said in the output")
    p.add_argument("--metrics", default=None,
                   help="comma-separated subset of psnr,ssim,lpips,dreamsim,fid,fvd (default: psnr,ssim + every "
                        "network metric whose weights are present); a listed metric with missing weights is an error")
    p.add_argument("--out", required=True, type=Path, help="JSON report path (per-frame, per-clip values, means)")
    p.add_argument("--csv", type=Path, default=None, help="also write per-frame values as CSV here")
    p.add_argument("--html", type=Path, default=None, help="also write an HTML report (index.html + assets) here")
    p.add_argument("--flows", type=Path, default=None,
                   help="folder of <name>.cflow.safetensors contact flows to overlay in the HTML report")
    p.add_argument("--weights", type=Path, default=None, help="weights directory (overrides $CONTACTFLOW_WEIGHTS)")
    p.add_argument("--download-weights", action="store_true",
                   help="download the requested metrics' missing weights from their source first (needs network)")
    p.add_argument("--bootstrap", type=int, default=0, help="bootstrap resamples for FID/FVD confidence intervals")
    p.add_argument("--fvd-frames", type=int, default=16, help="FVD window length (StyleGAN-V protocol: 16)")
    p.add_argument("--fvd-windows", choices=("first", "tile"), default="first",
                   help="one FVD window per clip (first) or all non-overlapping windows (tile)")
    p.add_argument("--no-fvd-all", action="store_true", help="skip the all-frames FVD variant")
    p.add_argument("--fps", type=float, default=8.0, help="frame rate of videos written into the HTML report")
    p.add_argument("--device", default="cpu", help="torch device for the networks")
    p.add_argument("--json", action="store_true", help="print the JSON summary to stdout instead of the table")
    p.set_defaults(func=run)


def _download(metrics: list[str], root) -> None:
    for metric in metrics:
        for name in METRIC_WEIGHTS.get(metric, ()):
            spec = W.get_spec(name)
            if W.is_available(spec, root):
                continue
            if spec.is_folder:  # an archive to unpack by hand; the metric is then skipped or refused
                print(f"cannot download {name} automatically: fetch {spec.url} and unpack it into "
                      f"{W.expected_path(spec, root)}", file=sys.stderr)
                continue
            print(f"downloading {name} from {spec.url}", file=sys.stderr)
            W.download(spec, root)


def _overlay_videos(names, pred, flows_dir: Path):
    out = {}
    for name in names:
        path = flows_dir / f"{name}.cflow.safetensors"
        if path.is_file():
            out[name] = overlay(pred[name], load_flow(path), mode="flow")
    return out


def run(args: argparse.Namespace) -> int:
    C.int_in("--bootstrap", args.bootstrap, 0, 100_000)
    C.int_in("--fvd-frames", args.fvd_frames, 1, 10_000)
    C.finite("--fps", args.fps, 0.1, 1000.0)
    if args.out.is_dir():
        raise ValidationError("--out", "a JSON file path", f"{args.out} is a folder")
    requested = parse_metrics(args.metrics)
    wanted = list(METRICS) if requested is None else requested
    if args.download_weights:
        _download([m for m in wanted if m in NETWORK_METRICS], args.weights)
    pred, gt, masks, paths = load_clip_dirs(args.pred, args.gt, args.masks, resize=args.resize)
    resized = {name: p["resized"] for name, p in paths.items() if "resized" in p}
    for name, how in resized.items():
        print(f"resized {name}: {how}", file=sys.stderr)
    extractors, missing = load_extractors([m for m in wanted if m in NETWORK_METRICS], args.weights, args.device)
    if requested is not None and missing:
        metric, why = next(iter(missing.items()))
        raise ContactFlowError(f"metric '{metric}' was requested but cannot run: {why}")
    metrics = [m for m in wanted if m not in missing]
    config = EvalConfig(fvd_frames=args.fvd_frames, fvd_windows=args.fvd_windows,
                        fvd_all_frames=not args.no_fvd_all, bootstrap=args.bootstrap, device=args.device)
    result = evaluate_clips(pred, gt, masks, metrics, extractors, config, skipped=missing, progress=not args.json)
    result.config["resized"] = resized
    result.write_json(args.out)
    if args.csv:
        result.write_csv(args.csv)
    if args.html:
        _write_html(args, result, pred, gt, paths)
    if args.json:
        print(json.dumps({"out": str(args.out), "mean": result.mean, "metrics": result.metrics,
                          "distribution": {k: v.to_dict() for k, v in result.distribution.items()},
                          "skipped": result.skipped, "clips": len(result.clips), "masked": result.masked}, indent=2))
    else:
        print(result.table_text())
        written = [str(args.out)] + [str(p) for p in (args.csv, args.html) if p]
        print(f"evaluated {len(result.clips)} clips ({'agent-masked' if result.masked else 'full frames'}); "
              f"wrote {', '.join(written)}")
    return 0


def _write_html(args, result, pred, gt, paths) -> None:
    overlays = _overlay_videos(sorted(pred), pred, args.flows) if args.flows else {}
    cols = [m for m in result.metrics if m in FRAME_METRICS]
    rows = [[c.name, str(c.num_frames)] + [f"{c.mean[m]:.4g}" for m in cols] for c in result.clips]
    rows.append(["mean", ""] + [f"{result.mean[m]:.4g}" for m in cols])
    tables = [SimpleTable("Per-clip scores", ["clip", "frames"] + [m.upper() for m in cols], rows,
                          "masked: valid region = NOT agent mask" if result.masked else "full frames (no masks)")]
    if result.distribution:
        tables.append(SimpleTable("Distribution metrics (full frames)", ["metric", "value", "N pred", "N gt", "items",
                                                                         "clip length"],
                                  [[k, f"{s.value:.2f}", str(s.frechet.n_a), str(s.frechet.n_b), s.items,
                                    str(s.clip_length)] for k, s in result.distribution.items()]))
    clips = []
    for c in result.clips:
        videos = {}
        for label, role, frames in (("ground truth", "gt", gt[c.name]), ("prediction", "pred", pred[c.name])):
            src = paths[c.name][role]
            videos[label] = src if src.suffix.lower() == ".mp4" else frames
        if c.name in overlays:
            videos["contact flow (on prediction)"] = overlays[c.name]
        caption = ", ".join(f"{m.upper()} {c.mean[m]:.4g}" for m in cols)
        clips.append(ClipEntry(c.name, videos, c.per_frame, caption, fps=args.fps))
    notes = [f"pred: {args.pred}  gt: {args.gt}  masks: {args.masks or 'none'}"]
    notes += [f"skipped {m}: {why}" for m, why in result.skipped.items()]
    if not overlays:
        notes.append("no contact-flow overlay (pass --flows DIR with <name>.cflow.safetensors)")
    write_report(args.html, "contactflow evaluate", tables, clips, notes=notes)
