"""The propose-imagine-verify-act loop and its judges, with hand-made videos."""

import json

import numpy as np
import pytest

from contactflow.core.errors import ContactFlowError, ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.verify import (
    ColorTrackJudge,
    ExecutionResult,
    JudgeContext,
    Observation,
    OpenAICompatibleJudge,
    PlannedTrajectory,
    VerifyConfig,
    propose_imagine_verify_act,
    verifier_confusion,
)
from contactflow.verify.judges import parse_verdict, sample_frames

H, W, T = 32, 48, 9
TARGET = np.zeros((H, W), bool)
TARGET[8:24, 32:46] = True  # target region on the right


def square_video(end_col: int, vanish: bool = False) -> np.ndarray:
    """A red 6x6 square sliding from column 4 to ``end_col`` on a grey background."""
    video = np.full((T, H, W, 3), 90, np.uint8)
    for t, c in enumerate(np.linspace(4, end_col, T).round().astype(int)):
        if vanish and t >= T - 3:
            continue
        video[t, 13:19, c:c + 6] = (220, 30, 30)
    return video


def context() -> JudgeContext:
    om = np.zeros((H, W), bool)
    om[13:19, 4:10] = True
    return JudgeContext(object_mask=om, target_mask=TARGET)


def trajectory(tag: int) -> PlannedTrajectory:
    poses = np.repeat(np.eye(4)[None], 5, 0)
    return PlannedTrajectory(poses, np.zeros(5), fps=8.0, embodiment="panda", metadata={"end_col": tag})


def test_color_track_judge_accepts_object_that_ends_in_target():
    verdict = ColorTrackJudge().judge(square_video(36), "put the cube in the tray", 8.0, context())
    assert verdict.success and verdict.confidence > 0.7
    assert verdict.finish_step is not None and verdict.finish_step < T


def test_color_track_judge_rejects_object_that_stays_outside():
    verdict = ColorTrackJudge().judge(square_video(18), "put the cube in the tray", 8.0, context())
    assert not verdict.success and verdict.confidence < 0.1


def test_color_track_judge_rejects_vanished_object():
    verdict = ColorTrackJudge().judge(square_video(36, vanish=True), "put the cube in the tray", 8.0, context())
    assert not verdict.success


def test_color_track_judge_requires_masks():
    with pytest.raises(ValidationError, match="context"):
        ColorTrackJudge().judge(square_video(36), "x", 8.0, None)


def test_parse_verdict_strips_think_and_fences_and_maps_step():
    text = '<think>the cube is in</think>```json\n{"success": 1, "finish_step": 2, "reason": "in tray"}\n```'
    v = parse_verdict(text, frame_indices=np.array([0, 4, 8]))
    assert v.success and v.finish_step == 8 and v.reason == "in tray"


def test_parse_verdict_rejects_answers_without_json():
    with pytest.raises(ContactFlowError, match="no JSON"):
        parse_verdict("I think it worked")


def test_sample_frames_takes_linspace_indices():
    frames, idx = sample_frames(square_video(36), 3)
    assert idx.tolist() == [0, 4, 8] and frames.shape == (3, H, W, 3)


def test_openai_compatible_judge_sends_frames_and_takes_majority():
    answers = iter(['{"success": 1}', "not json", '{"success": 0}', '{"success": 1, "finish_step": 1}'])
    sent = []

    def transport(url, headers, payload):
        sent.append((url, payload))
        return {"choices": [{"message": {"content": next(answers)}}]}

    judge = OpenAICompatibleJudge("qwen-vl", "http://localhost:9/v1", num_frames=4, votes=3, transport=transport)
    v = judge.judge(square_video(36), "put the cube in the tray", 8.0)
    assert len(sent) == 4  # one malformed answer was re-prompted once
    assert sent[0][0] == "http://localhost:9/v1/chat/completions"
    images = [c for c in sent[0][1]["messages"][0]["content"] if c["type"] == "image_url"]
    assert len(images) == 4 and images[0]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    assert v.success and v.confidence == pytest.approx(2 / 3)
    json.dumps(sent[0][1])  # the payload is plain JSON


class EndColumnPolicy:
    name = "test-policy"

    def __init__(self, cols):
        self.cols = cols

    def propose(self, observation, num, rng):
        return [trajectory(c) for c in self.cols[:num]]


class SquareImaginer:
    """Imagines the square ending where the trajectory's metadata says (stands in for the model)."""

    def __init__(self):
        self.calls = 0

    def imagine_batch(self, first_frame, flows, prompt, seed):
        self.calls += 1
        return [square_video(f.metadata["end_col"]) for f in flows]


def anticipate(traj):
    return ContactFlow.empty(traj.num_frames, traj.fps, metadata={"end_col": traj.metadata["end_col"]})


class RecordingExecutor:
    def __init__(self):
        self.executed = []

    def execute(self, trajectory):
        self.executed.append(trajectory.metadata["end_col"])
        return ExecutionResult(success=trajectory.metadata["end_col"] >= 32)


def observation():
    return Observation(square_video(4)[0], "put the cube in the tray", 8.0, judge_context=context())


def test_loop_executes_only_a_verified_candidate():
    imaginer, executor = SquareImaginer(), RecordingExecutor()
    outcome = propose_imagine_verify_act(observation(), EndColumnPolicy([10, 36, 20, 38]), anticipate, imaginer,
                                         ColorTrackJudge(), executor, VerifyConfig(num_candidates=4))
    assert imaginer.calls == 1  # all candidates imagined in one batch
    accepted = {c.trajectory.metadata["end_col"] for c in outcome.candidates if c.accepted}
    assert accepted == {36, 38}
    assert executor.executed in ([36], [38]) and outcome.execution.success
    assert outcome.summary()["accepted"] == 2


def test_loop_does_not_act_when_nothing_verifies():
    executor = RecordingExecutor()
    outcome = propose_imagine_verify_act(observation(), EndColumnPolicy([10, 12]), anticipate, SquareImaginer(),
                                         ColorTrackJudge(), executor, VerifyConfig(num_candidates=2, max_rounds=2))
    assert outcome.chosen is None and outcome.execution is None and executor.executed == []
    assert len(outcome.candidates) == 4  # two rounds of two proposals


def test_verifier_confusion_counts_and_rates():
    c = verifier_confusion([True, True, False, False, True], [True, False, False, True, True])
    assert (c["tp"], c["fp"], c["tn"], c["fn"]) == (2, 1, 1, 1)
    assert c["precision"] == pytest.approx(2 / 3) and c["base_success_rate"] == pytest.approx(0.6)
    with pytest.raises(ValidationError):
        verifier_confusion([True], [True, False])


def test_planned_trajectory_validates_gripper_range():
    with pytest.raises(ValidationError, match="trajectory.gripper"):
        PlannedTrajectory(np.repeat(np.eye(4)[None], 3, 0), np.array([0, 2, 0]), 8.0, "panda")


def test_candidates_are_shuffled_per_scene_seed():
    cols = [10, 12, 14, 16, 18, 20]
    orders = {}
    for seed in range(6):
        out = propose_imagine_verify_act(observation(), EndColumnPolicy(cols), anticipate, SquareImaginer(),
                                         ColorTrackJudge(), None, VerifyConfig(num_candidates=6, seed=seed))
        orders[seed] = [c.trajectory.metadata["end_col"] for c in out.candidates]
        assert sorted(orders[seed]) == cols
    again = propose_imagine_verify_act(observation(), EndColumnPolicy(cols), anticipate, SquareImaginer(),
                                       ColorTrackJudge(), None, VerifyConfig(num_candidates=6, seed=3))
    assert [c.trajectory.metadata["end_col"] for c in again.candidates] == orders[3]  # seeded
    assert len({tuple(o) for o in orders.values()}) > 3  # the order changes with the scene
    plain = propose_imagine_verify_act(observation(), EndColumnPolicy(cols), anticipate, SquareImaginer(),
                                       ColorTrackJudge(), None, VerifyConfig(num_candidates=6, shuffle=False))
    assert [c.trajectory.metadata["end_col"] for c in plain.candidates] == cols


def test_ties_are_broken_at_random_not_by_order():
    from contactflow.verify.loop import choose_best

    conf = [0.9, 0.5, 0.9, 0.9]
    picks = {choose_best([0, 1, 2, 3], conf, "random", np.random.default_rng(s)) for s in range(40)}
    assert picks == {0, 2, 3}
    assert choose_best([0, 1, 2, 3], conf, "first") == 0
    assert choose_best([1, 3], [0.1, 0.6, 0.9, 0.7], "random", np.random.default_rng(0)) == 3
    # the loop executes each of two equally good candidates in some scene
    class TwinPolicy:
        name = "twins"

        def propose(self, observation, num, rng):
            return [PlannedTrajectory(np.repeat(np.eye(4)[None], 5, 0), np.zeros(5), 8.0, "panda",
                                      {"end_col": 38, "id": i}) for i in range(2)]

    executed = set()
    for seed in range(12):
        out = propose_imagine_verify_act(observation(), TwinPolicy(), anticipate, SquareImaginer(), ColorTrackJudge(),
                                         None, VerifyConfig(num_candidates=2, seed=seed, shuffle=False))
        executed.add(out.candidates[out.chosen].trajectory.metadata["id"])
    assert executed == {0, 1}


def test_threshold_rejects_low_confidence_successes():
    out = propose_imagine_verify_act(observation(), EndColumnPolicy([36]), anticipate, SquareImaginer(),
                                     ColorTrackJudge(), None, VerifyConfig(num_candidates=1, min_confidence=1.01))
    assert out.candidates[0].verdict.success and not out.candidates[0].accepted and out.chosen is None


def test_model_imaginer_imagines_all_candidates_in_one_batched_call_per_clip():
    from contactflow.verify.sim import ModelImaginer

    class FakeModel:
        def __init__(self):
            self.calls = []

        def imagine(self, first, clips, steps, seed, decode, guidance):
            self.calls.append((np.asarray(first).shape, len(clips), clips[0].num_frames))
            K, n = len(clips), clips[0].num_frames
            return np.stack([np.full((n, H, W, 3), 10 * (k + 1), np.uint8) for k in range(K)])

    m = FakeModel()
    flows = [ContactFlow.empty(17, 8.0) for _ in range(5)]
    videos = ModelImaginer(m, clip_frames=9, steps=2).imagine_batch(np.zeros((H, W, 3), np.uint8), flows, "", 0)
    assert [c[1] for c in m.calls] == [5, 5]  # two clips, each one call with all K = 5
    assert m.calls[0][0] == (H, W, 3) and m.calls[1][0] == (5, H, W, 3)  # later clips: each candidate's own frame
    assert len(videos) == 5 and videos[0].shape == (17, H, W, 3) and videos[3][-1, 0, 0, 0] == 40
