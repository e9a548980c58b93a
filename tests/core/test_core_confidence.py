"""Confidence modulation (paper Sec. 3.1): density and motion-alignment cues."""

import numpy as np
import pytest

from contactflow.core.confidence import ConfidenceParams, confidence_factors, modulate_confidence
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow

STEP = np.array([0.002, 0.0, 0.0])  # 2 mm per frame along +x


def patch_frames(T=3, w=0.6, extra=None):
    """A 5x5 grid (5 mm spacing) moving +x; ``extra(t)`` may append (k, 7) rows per frame."""
    gx, gy = np.meshgrid(np.arange(5) * 0.005, np.arange(5) * 0.005)
    frames = []
    for t in range(T):
        pos = np.column_stack([gx.ravel() + t * STEP[0], gy.ravel(), np.full(25, 1.0)])
        d = np.tile(STEP if t < T - 1 else np.zeros(3), (25, 1))
        f = np.column_stack([pos, d, np.full(25, w)])
        if extra is not None:
            f = np.vstack([f, extra(t)])
        frames.append(f)
    return frames


def test_coherent_patch_keeps_or_gains_weight_and_stays_in_unit_interval():
    flow = ContactFlow.from_frames(patch_frames(w=0.6), 8.0)
    out = modulate_confidence(flow)
    assert np.all(out.weights >= flow.weights - 1e-7)
    assert np.all((out.weights >= 0) & (out.weights <= 1))
    f = confidence_factors(flow)
    moving = np.linalg.norm(flow.displacements, axis=1) > 0
    np.testing.assert_allclose(f["mean_cosine"][moving], 1.0)
    # moving points agree with all neighbours: gain capped by max_gain, then by 1
    np.testing.assert_allclose(out.weights[moving], min(1.0, 0.6 * 1.5), rtol=1e-6)


def test_isolated_single_frame_point_drops_to_the_floor():
    far = lambda t: np.array([[0.5, 0.5, 1.0, *STEP, 0.8]]) if t == 1 else np.zeros((0, 7))  # noqa: E731
    flow = ContactFlow.from_frames(patch_frames(extra=far), 8.0)
    out = modulate_confidence(flow)
    i = flow.num_points - 25 - 1  # last row of frame 1
    assert flow.points[i, 0] == 0.5
    assert out.weights[i] == pytest.approx(0.8 * ConfidenceParams().floor)
    assert confidence_factors(flow)["neighbors"][i] == 0


def test_sparse_point_with_few_neighbours_loses_weight():
    lone = lambda t: np.array([[0.5 + t * STEP[0], 0.5, 1.0, *STEP, 0.8]])  # noqa: E731  tracked, alone
    flow = ContactFlow.from_frames(patch_frames(extra=lone), 8.0)
    out = modulate_confidence(flow)
    lone_rows = np.isclose(flow.points[:, 1], 0.5)
    f = confidence_factors(flow)
    assert np.all(f["neighbors"][lone_rows] < ConfidenceParams().min_neighbors)
    assert np.all(out.weights[lone_rows] < 0.8)


def test_point_moving_against_a_coherent_patch_loses_weight():
    direction = np.array([-0.3, 0.8, 0.5])  # cosine -0.3 with the patch's +x
    odd = lambda t: np.array([[0.0101, 0.0099, 1.0, *(direction / np.linalg.norm(direction) * 0.002), 0.6]])  # noqa: E731
    flow = ContactFlow.from_frames(patch_frames(T=2, extra=odd), 8.0)
    out = modulate_confidence(flow)
    i = 25  # frame 0's odd point
    assert out.weights[i] < 0.6
    # its neighbours, moving coherently, still gain
    patch = np.arange(25)
    assert np.all(out.weights[patch] >= 0.6)


def test_random_direction_points_among_a_patch_lose_weight():
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(5, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs = dirs[dirs @ [1.0, 0, 0] < 0.5][:3]  # random directions away from +x (cosine < 0.5)
    odd = lambda t: np.column_stack([0.004 + np.arange(len(dirs)) * 0.006, np.full(len(dirs), 0.0125),  # noqa: E731
                                     np.ones(len(dirs)), dirs * 0.002, np.full(len(dirs), 0.6)])
    flow = ContactFlow.from_frames(patch_frames(T=2, extra=odd), 8.0)
    out = modulate_confidence(flow)
    odd_rows = np.arange(25, 25 + len(dirs))
    assert np.all(out.weights[odd_rows] < 0.6)


def test_still_points_are_neutral_for_alignment():
    frames = patch_frames(T=3)
    for f in frames:
        f[:, 3:6] = 0.0
    flow = ContactFlow.from_frames(frames, 8.0)
    f = confidence_factors(flow)
    assert np.all(np.isnan(f["mean_cosine"])) and np.all(f["alignment"] == 1.0)
    np.testing.assert_array_equal(modulate_confidence(flow).weights, flow.weights)


def test_modulation_is_deterministic_and_records_parameters():
    rng = np.random.default_rng(3)
    frames = [np.column_stack([rng.normal(0, 0.02, (300, 3)) + [0, 0, 1], rng.normal(0, 0.002, (300, 3)),
                               rng.uniform(0, 1, 300)]) for _ in range(4)]
    flow = ContactFlow.from_frames(frames, 8.0)
    a, b = modulate_confidence(flow), modulate_confidence(flow)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert a.metadata["confidence_modulation"]["radius"] == 0.02
    np.testing.assert_array_equal(a.points[:, :6], flow.points[:, :6])
    assert np.all((a.weights >= 0) & (a.weights <= 1))


def test_empty_clip_is_returned_unchanged():
    flow = ContactFlow.empty(3, 8.0)
    assert modulate_confidence(flow) is flow


@pytest.mark.parametrize("field, value", [("radius", 0.0), ("window", -1), ("floor", 1.5), ("max_gain", 0.5),
                                          ("min_neighbors", 0), ("max_neighbors", 2)])
def test_invalid_parameters_are_rejected_naming_the_field(field, value):
    with pytest.raises(ValidationError, match=field):
        ConfidenceParams(**{field: value})


def reference_weights(flow, p):
    """Brute-force O(N^2) evaluation of the documented formulas (all neighbours within radius)."""
    pos, d, w = flow.positions.astype(float), flow.displacements.astype(float), flow.weights.astype(float)
    frame = flow.frame_index
    out = np.empty(flow.num_points)
    for i in range(flow.num_points):
        dist = np.linalg.norm(pos - pos[i], axis=1)
        nb = (dist <= p.radius) & (np.abs(frame - frame[i]) <= p.window)
        nb[i] = False
        density = min(1.0, nb.sum() / p.min_neighbors)
        alignment = 1.0
        li = np.linalg.norm(d[i])
        lj = np.linalg.norm(d, axis=1)
        moving = nb & (lj > p.min_motion)
        if li > p.min_motion and w[moving].sum() > 0:
            cos = d[moving] @ d[i] / (lj[moving] * li)
            c = (w[moving] * cos).sum() / w[moving].sum()
            alignment = np.exp(p.sharpness * (c - p.agreement_cosine))
        gain = p.max_gain if density >= 1 else 1.0
        out[i] = np.clip(w[i] * max(p.floor, density * min(alignment, gain)), 0, 1)
    return out


def test_modulation_matches_a_brute_force_evaluation_of_the_formulas():
    rng = np.random.default_rng(11)
    frames = []
    for _ in range(5):
        n = rng.integers(20, 60)
        pos = rng.normal(0, 0.015, (n, 3)) + [0, 0, 1]
        d = rng.normal(0, 0.002, (n, 3)) + [0.002, 0, 0]
        d[: n // 5] = 0.0  # some still points
        frames.append(np.column_stack([pos, d, rng.uniform(0, 1, n)]))
    flow = ContactFlow.from_frames(frames, 8.0)
    params = ConfidenceParams(max_neighbors=1000)  # every neighbour within the radius, as in the reference
    np.testing.assert_allclose(modulate_confidence(flow, params).weights, reference_weights(flow, params),
                               rtol=1e-5, atol=1e-6)


def test_a_point_exactly_at_the_radius_is_a_neighbour():
    # 0.25 m apart, radius 0.25 (both exact in binary): the documented ||p_j - p_i|| <= radius
    frame = np.array([[0.0, 0.0, 1.0, 0, 0, 0, 0.5], [0.25, 0.0, 1.0, 0, 0, 0, 0.5],
                      [0.0, 0.5, 1.0, 0, 0, 0, 0.5]])
    flow = ContactFlow.from_frames([frame], 8.0)
    n = confidence_factors(flow, ConfidenceParams(radius=0.25))["neighbors"]
    np.testing.assert_array_equal(n, [1, 1, 0])
    n_below = confidence_factors(flow, ConfidenceParams(radius=0.2499))["neighbors"]
    np.testing.assert_array_equal(n_below, [0, 0, 0])
