"""The control footprint jitter of training (contactflow.model.augment)."""

import pytest
import torch

from contactflow.core.errors import ValidationError
from contactflow.model.augment import MIN_KEEP, jitter_footprint
from contactflow.model.configuration_train import TrainConfig


def _control(B=64, T=5, H=16, W=16):
    c = torch.zeros(B, 7, T, H, W)
    c[:, :, 1:4, 5:11, 4:12] = torch.rand(B, 7, 3, 6, 8) + 0.1  # a 6x8 footprint in frames 1-3, none elsewhere
    return c


def test_cut_keeps_a_half_plane_and_grow_adds_a_shifted_rim():
    torch.manual_seed(0)
    c = _control()
    out = jitter_footprint(c, 1.0)
    before = c.ne(0).any(1).sum(dim=(2, 3)).float()  # (B, T) footprint pixels per frame
    after = out.ne(0).any(1).sum(dim=(2, 3)).float()
    assert (after[:, [0, 4]] == 0).all()  # frames without contact stay empty
    cut, grown = after[:, 1] < before[:, 1], after[:, 1] > before[:, 1]
    assert cut.sum() >= 15 and grown.sum() >= 15  # both kinds are drawn
    assert (after[cut, 1] >= MIN_KEEP * before[cut, 1] - 8).all()  # a cut keeps about half or more
    for b in torch.nonzero(cut).flatten().tolist():  # kept pixels are unchanged, removed ones are zero
        kept = out[b].ne(0)
        assert torch.equal(out[b][kept], c[b][kept])
        assert torch.equal(after[b, 1:4], after[b, 1].expand(3))  # the same cut in every frame
    for b in torch.nonzero(grown).flatten().tolist():  # a grow keeps the footprint, adds at most a 4 px smear
        assert torch.equal(out[b][c[b].ne(0)], c[b][c[b].ne(0)])
        assert after[b, 1] - before[b, 1] <= 4 * (6 + 8) + 16
        ys, xs = torch.nonzero(out[b, 6, 1]).unbind(1)
        assert ys.min() >= 5 - 4 and ys.max() <= 10 + 4 and xs.min() >= 4 - 4 and xs.max() <= 11 + 4


def test_shift_has_no_wrap_around():
    from contactflow.model.augment import _shifted
    x = torch.arange(16.0).reshape(1, 1, 4, 4)
    assert torch.equal(_shifted(x, 1, 0)[0, 0, 0], torch.zeros(4))
    assert torch.equal(_shifted(x, 1, 0)[0, 0, 1:], x[0, 0, :3])
    assert torch.equal(_shifted(x, 0, -2)[0, 0, :, :2], x[0, 0, :, 2:])
    assert torch.equal(_shifted(x, 0, -2)[0, 0, :, 2:], torch.zeros(4, 2))


def test_probability_zero_and_bad_input():
    c = _control(B=4)
    assert jitter_footprint(c, 0.0) is c
    torch.manual_seed(1)
    many = _control(B=200)
    changed = (jitter_footprint(many, 0.5) != many).flatten(1).any(1).float().mean()
    assert 0.35 < changed < 0.65  # about half of the clips are jittered
    with pytest.raises(ValidationError, match="B, 7"):
        jitter_footprint(c[:, :6], 0.5)
    with pytest.raises(ValidationError, match="control_augment"):
        TrainConfig(control_augment=1.5)
