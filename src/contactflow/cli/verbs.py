"""The verbs of the `contactflow` command and their one-line help, in the order `--help` lists them.

Verb ``v`` lives in ``contactflow.cli.<v with - as _>``, which defines ``register(subparsers)``
adding its parser with ``help=VERBS[v]``. Only the module of the verb being run is imported
(``contactflow.cli.main``), so a verb's imports cost nothing to the others.
"""

VERBS = {
    "info": "summarize a contact flow file, a dataset or an episode",
    "render": "render a contact flow file as an mp4 (and optionally a GIF / rerun .rrd)",
    "simulate": "simulate pick-and-place episodes with ground-truth contact (pybullet)",
    "extract": "extract contact flow, agent masks and QC records from a robot dataset",
    "train": "train a contact-flow-conditioned Wan world model",
    "imagine": "imagine a rollout from a first frame and a contact flow",
    "evaluate": "score predicted videos against ground truth",
    "benchmark": "the paper-style table: imagine a held-out dataset with world models and score it",
    "verify": "propose-imagine-verify-act on simulated scenes",
    "demo": "simulate, extract, imagine, evaluate: the whole pipeline with a report",
    "demo-model": "rebuild the committed demo models (data, VAE, package, evaluate)",
    "preview": "documentation pictures of a simulated frame",
    "study": "extraction studies on simulator datasets (docs/extract.md)",
}


def verb_module(verb: str) -> str:
    """The module that implements ``verb``."""
    return f"contactflow.cli.{verb.replace('-', '_')}"
