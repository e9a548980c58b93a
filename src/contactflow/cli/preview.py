"""`contactflow preview contact|object-pose OUT.png`: the documentation pictures of a simulated
frame (docs/sim.md, docs/object_pose.md)."""

from __future__ import annotations

import imageio.v3 as iio

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.extract.object_pose.preview import refinement_picture
from contactflow.sim import SimConfig, simulate_episode
from contactflow.sim.preview import contact_frame, contact_picture


def register(subparsers) -> None:
    p = subparsers.add_parser("preview", help=VERBS["preview"], description=__doc__)
    sub = p.add_subparsers(dest="picture", metavar="PICTURE", required=True)
    c = sub.add_parser("contact", help="a frame with its ground-truth contact patch drawn on it (docs/sim.md)")
    c.add_argument("out")
    c.add_argument("--embodiment", default="panda")
    c.add_argument("--object", default="duck")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--width", type=int, default=320)
    c.add_argument("--height", type=int, default=240)
    c.set_defaults(func=run_contact)
    o = sub.add_parser("object-pose", help="the staged object-pose refinement (docs/object_pose.md)")
    o.add_argument("out")
    o.add_argument("--object", default="duck")
    o.add_argument("--seed", type=int, default=0)
    o.add_argument("--zoom", type=int, default=3)
    o.set_defaults(func=run_object_pose)


def run_contact(args) -> int:
    C.seed("--seed", args.seed)
    cfg = SimConfig(embodiment=args.embodiment, objects=(args.object,), width=args.width, height=args.height,
                    force_failure_mode="none", distractors=(1, 1))
    ep = simulate_episode(cfg, args.seed)
    t = contact_frame(ep)
    iio.imwrite(args.out, contact_picture(ep, t))
    counts = ep.ground_truth["contact_patch"].counts
    print(f"{args.out}: frame {t} ({ep.metadata['phase'][t]}), {int(counts[t])} patch points, success={ep.success}")
    return 0


def run_object_pose(args) -> int:
    C.seed("--seed", args.seed)
    C.int_in("--zoom", args.zoom, 1, 16)
    ep = simulate_episode(SimConfig(objects=(args.object,), width=320, height=240, num_frames=2, distractors=(0, 0),
                                    failure_rate=0.0), seed=args.seed)
    picture, lines = refinement_picture(ep, args.seed, args.zoom)
    for line in lines:
        print(line)
    iio.imwrite(args.out, picture)
    return 0
