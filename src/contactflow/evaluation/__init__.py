"""Evaluation of world-model checkpoints on held-out data: ``paper_table`` (``contactflow
benchmark``: predictions scored with every metric of ``contactflow.metrics`` into the paper-style
table)."""
