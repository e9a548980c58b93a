"""The propose-imagine-verify-act loop (paper Sec. 4, Q2).

A policy proposes K end-effector trajectories; each is turned into its *anticipated* contact flow
(the same geometry as extraction, `contactflow.extract.anticipate`); the world model imagines all
K rollouts from one first frame (sharing its latent and text embedding); a judge accepts or
rejects each; the accepted candidate with the highest judge confidence is executed. If no
candidate is accepted after ``max_rounds`` rounds, nothing is executed: not acting is the safe
outcome of a failed verification.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.verify.judges import Judge, JudgeContext, Verdict
from contactflow.verify.types import PlannedTrajectory


@dataclass
class Observation:
    """What the loop sees of the scene before acting.

    Attributes:
        first_frame: (H, W, 3) uint8 image of the static exocentric camera.
        instruction: the task text.
        fps: frame rate of imagined rollouts.
        judge_context: masks for geometric judges (unused by VLM judges).
        state: anything the policy needs (simulator handle, proprioception ...).
    """

    first_frame: np.ndarray
    instruction: str
    fps: float
    judge_context: JudgeContext | None = None
    state: dict = field(default_factory=dict)


class Policy(Protocol):
    name: str

    def propose(self, observation: Observation, num: int, rng: np.random.Generator) -> list[PlannedTrajectory]: ...


class Imaginer(Protocol):
    def imagine_batch(self, first_frame: np.ndarray, flows: Sequence[ContactFlow], prompt: str | None,
                      seed: int) -> list[np.ndarray]: ...


@dataclass
class ExecutionResult:
    """What happened when a trajectory ran (on the robot or in the simulator)."""

    success: bool | None
    video: np.ndarray | None = None
    info: dict = field(default_factory=dict)


class Executor(Protocol):
    def execute(self, trajectory: PlannedTrajectory) -> ExecutionResult: ...


@dataclass
class VerifyConfig:
    """Loop settings.

    Attributes:
        num_candidates: trajectories proposed (and imagined together) per round.
        max_rounds: rounds of proposals before giving up without acting.
        min_confidence: a verdict must be a success with at least this confidence to be accepted.
        seed: base seed (round r uses ``seed + r`` for proposals and imagination).
        shuffle: present the proposals to the world model and the judge in a random order
            (seeded by ``seed + r``), so that nothing downstream can depend on the policy's order.
        tie_break: ``"random"`` (seeded) or ``"first"`` among accepted candidates of equal
            confidence.
    """

    num_candidates: int = 4
    max_rounds: int = 1
    min_confidence: float = 0.5
    seed: int = 0
    shuffle: bool = True
    tie_break: str = "random"

    def __post_init__(self):
        if self.num_candidates < 1 or self.max_rounds < 1:
            raise ValidationError("VerifyConfig", "num_candidates >= 1 and max_rounds >= 1",
                                  f"{self.num_candidates}, {self.max_rounds}")
        if self.tie_break not in ("random", "first"):
            raise ValidationError("VerifyConfig.tie_break", "'random' or 'first'", repr(self.tie_break))


@dataclass
class Candidate:
    round: int
    trajectory: PlannedTrajectory
    flow: ContactFlow
    imagined: np.ndarray
    verdict: Verdict
    min_confidence: float = 0.0

    @property
    def accepted(self) -> bool:
        return bool(self.verdict.success and self.verdict.confidence >= self.min_confidence)


@dataclass
class VerifyOutcome:
    candidates: list[Candidate]
    chosen: int | None
    execution: ExecutionResult | None

    def summary(self) -> dict:
        return {
            "candidates": len(self.candidates),
            "accepted": int(sum(c.accepted for c in self.candidates)),
            "chosen": self.chosen,
            "executed": self.execution is not None,
            "execution_success": None if self.execution is None else self.execution.success,
            "verdicts": [{"round": c.round, "success": c.verdict.success, "confidence": c.verdict.confidence,
                          "accepted": c.accepted, "reason": c.verdict.reason, "finish_step": c.verdict.finish_step}
                         for c in self.candidates],
        }


def propose_imagine_verify_act(
    observation: Observation,
    policy: Policy,
    anticipate: Callable[[PlannedTrajectory], ContactFlow],
    world_model: Imaginer,
    judge: Judge,
    executor: Executor | None = None,
    config: VerifyConfig | None = None,
) -> VerifyOutcome:
    """Run the loop once for one scene; see the module docstring."""
    config = config or VerifyConfig()
    candidates: list[Candidate] = []
    for rnd in range(config.max_rounds):
        rng = np.random.default_rng(config.seed + rnd)
        trajectories = list(policy.propose(observation, config.num_candidates, rng))
        if not trajectories:
            continue
        if config.shuffle:
            trajectories = [trajectories[i] for i in rng.permutation(len(trajectories))]
        flows = [anticipate(t) for t in trajectories]
        # all K candidates of the scene in one batched call
        videos = world_model.imagine_batch(observation.first_frame, flows, observation.instruction,
                                           config.seed + rnd)
        if len(videos) != len(flows):
            raise ValidationError("world_model.imagine_batch", f"{len(flows)} videos", f"{len(videos)}")
        for traj, flow, video in zip(trajectories, flows, videos):
            verdict = judge.judge(video, observation.instruction, observation.fps, observation.judge_context)
            candidates.append(Candidate(rnd, traj, flow, video, verdict, config.min_confidence))
        accepted = [i for i, c in enumerate(candidates) if c.round == rnd and c.accepted]
        if accepted:
            chosen = choose_best(accepted, [c.verdict.confidence for c in candidates], config.tie_break, rng)
            execution = executor.execute(candidates[chosen].trajectory) if executor is not None else None
            return VerifyOutcome(candidates, chosen, execution)
    return VerifyOutcome(candidates, None, None)


def choose_best(accepted: Sequence[int], confidences: Sequence[float], tie_break: str = "random",
                rng: np.random.Generator | None = None) -> int:
    """The accepted index with the highest confidence; ties broken at random (``rng``) or by order."""
    best = max(confidences[i] for i in accepted)
    tied = [i for i in accepted if confidences[i] >= best - 1e-12]
    if tie_break == "first" or len(tied) == 1:
        return tied[0]
    rng = rng if rng is not None else np.random.default_rng()
    return int(tied[int(rng.integers(len(tied)))])


def verifier_confusion(predicted: Sequence[bool], actual: Sequence[bool]) -> dict:
    """How well a verifier's accept/reject matches the real outcome of each candidate.

    Returns counts (tp, fp, tn, fn) and precision (success rate of what would be executed),
    recall, accuracy, and the success rate without verification (the base rate) for comparison.
    """
    p = np.asarray(predicted, bool)
    a = np.asarray(actual, bool)
    if p.shape != a.shape or p.ndim != 1 or p.size == 0:
        raise ValidationError("predicted/actual", "two non-empty sequences of equal length",
                              f"{p.shape} and {a.shape}")
    tp, fp = int((p & a).sum()), int((p & ~a).sum())
    tn, fn = int((~p & ~a).sum()), int((~p & a).sum())
    return {
        "tp": tp, "fp": fp, "tn": tn, "fn": fn,
        "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / (tp + fn) if tp + fn else None,
        "accuracy": (tp + tn) / p.size,
        "base_success_rate": float(a.mean()),
    }
