import torch
from torchvision.ops import nms

from airdet.model.nms import DROPPED, first_per_group, nms_within_rows
from airdet.model.rpn import SupportGuidedRPN, anchor_grid


def make_rpn(**kw):
    args = dict(in_channels=8, anchor_sizes=(32, 64), aspect_ratios=(0.5, 1.0, 2.0), stride=16, fg_iou=0.7,
                bg_iou=0.3, batch_size_per_image=64, positive_fraction=0.5, pre_nms_top_n={"train": 200, "test": 100},
                post_nms_top_n={"train": 50, "test": 10}, nms_thresh=0.7)
    args.update(kw)
    return SupportGuidedRPN(**args)


def test_anchor_grid_is_location_major():
    base = torch.tensor([[-8.0, -8, 8, 8], [-16, -16, 16, 16]])
    a = anchor_grid(base, stride=16, height=2, width=3)
    assert a.shape == (2 * 3 * 2, 4)
    torch.testing.assert_close(a[2], torch.tensor([8.0, -8, 24, 8]))  # location (0, 1), first anchor
    torch.testing.assert_close(a[7], torch.tensor([-16.0, 0, 16, 32]))  # location (1, 0), second anchor


def test_first_per_group_keeps_the_first_rows_of_each_group_in_order():
    groups = torch.tensor([1, 0, 1, 2, 0, 1, 1])
    assert first_per_group(groups, 3, cap=2).tolist() == [True, True, True, True, True, False, False]
    assert first_per_group(groups, 3, cap=0).tolist() == [False] * 7


def test_nms_within_rows_equals_torchvision_nms_row_by_row():
    torch.manual_seed(0)
    xy = torch.rand(3, 40, 2) * 50
    boxes = torch.cat([xy, xy + 5 + torch.rand(3, 40, 2) * 20], dim=2)
    scores = torch.rand(3, 40)
    scores[1, :5] = DROPPED  # dropped boxes neither survive nor suppress
    kept = nms_within_rows(boxes, scores, 0.5)
    for r in range(3):
        valid = (scores[r] > -1e30).nonzero().squeeze(1)
        want = valid[nms(boxes[r, valid], scores[r, valid], 0.5)]
        assert sorted(kept[r].nonzero().squeeze(1).tolist()) == sorted(want.tolist())


def test_proposals_per_branch_respect_top_n_and_image():
    torch.manual_seed(0)
    rpn = make_rpn().eval()
    feats = torch.randn(3, 8, 6, 8)
    sizes = torch.tensor([[96, 128], [90, 100], [96, 128]])
    proposals, losses = rpn(feats, sizes)
    assert losses == {}
    assert len(proposals) == 3
    for p, (h, w) in zip(proposals, sizes.tolist()):
        assert 0 < len(p) <= 10
        assert (p[:, 0] >= 0).all() and (p[:, 2] <= w).all() and (p[:, 3] <= h).all()


def test_negative_branch_anchors_are_all_background():
    torch.manual_seed(0)
    rpn = make_rpn().train()
    anchors = anchor_grid(rpn.base_anchors, 16, 6, 8)
    labels, _ = rpn.anchor_targets(anchors, [torch.tensor([[10.0, 10, 60, 70]]), torch.zeros(0, 4)])
    assert (labels[0] == 1).any()
    assert (labels[1] == 0).all()
    feats = torch.randn(2, 8, 6, 8)
    _, losses = rpn(feats, torch.tensor([[96, 128]] * 2), [torch.tensor([[10.0, 10, 60, 70]]), torch.zeros(0, 4)])
    assert set(losses) == {"loss_rpn_cls", "loss_rpn_box"}
    # Only negative branches: no box loss at all.
    _, losses = rpn(feats, torch.tensor([[96, 128]] * 2), [torch.zeros(0, 4), torch.zeros(0, 4)])
    assert losses["loss_rpn_box"].item() == 0.0 and losses["loss_rpn_cls"].item() > 0


def test_box_coding_matching_and_sampling_equal_torchvisions():
    """The owned BoxCoder / Matcher / BalancedSampler give torchvision's results on the same inputs."""
    from torchvision.models.detection import _utils as tv
    from torchvision.ops import box_iou

    from airdet.model.box_coding import BalancedSampler, BoxCoder, Matcher

    g = torch.Generator().manual_seed(0)
    xy = torch.rand(200, 2, generator=g) * 300
    refs = torch.cat([xy, xy + 5 + torch.rand(200, 2, generator=g) * 200], dim=1)
    gts = refs[torch.randperm(200, generator=g)[:200]] + torch.randn(200, 4, generator=g) * 8
    gts[:, 2:] = torch.maximum(gts[:, 2:], gts[:, :2] + 2)
    for w in ((1.0, 1.0, 1.0, 1.0), (10.0, 10.0, 5.0, 5.0)):
        ours, theirs = BoxCoder(w), tv.BoxCoder(w)
        d = ours.encode_single(gts, refs)
        assert torch.equal(d, theirs.encode_single(gts, refs))
        big = d * 3  # some dw, dh beyond the clip
        assert torch.equal(ours.decode_single(big, refs), theirs.decode_single(big, refs))
        torch.testing.assert_close(ours.decode_single(d, refs), gts, atol=1e-3, rtol=1e-4)
    iou = box_iou(gts[:7], refs)
    for low_quality in (False, True):
        assert torch.equal(Matcher(0.7, 0.3, low_quality)(iou), tv.Matcher(0.7, 0.3, low_quality)(iou))
    labels = [torch.tensor([1.0, 0, -1, 0, 1, 0, 0, 1] * 20), torch.zeros(50)]
    torch.manual_seed(3)
    pos, neg = BalancedSampler(32, 0.25)(labels)
    torch.manual_seed(3)
    tpos, tneg = tv.BalancedPositiveNegativeSampler(32, 0.25)(labels)
    assert all(torch.equal(a, b) for a, b in zip(pos + neg, tpos + tneg))
    assert int(pos[0].sum()) == 8 and int(neg[0].sum()) == 24 and int(neg[1].sum()) == 32


def test_stride_8_level_proposes_small_boxes_with_its_own_top_n():
    torch.manual_seed(0)
    rpn = make_rpn(fine_channels=4, fine_anchor_sizes=(12,), fine_pre_nms_top_n={"train": 100, "test": 50}).eval()
    main, fine = torch.randn(2, 8, 6, 8), torch.randn(2, 4, 12, 16)
    objectness, deltas, anchors = rpn.predict([main, fine])
    assert [a.shape[0] for a in anchors] == [6 * 8 * 6, 12 * 16 * 3]
    assert [o.shape for o in objectness] == [(2, 6 * 8 * 6), (2, 12 * 16 * 3)]
    # the fine level's anchors are on the stride-8 grid and 12 px in area
    side = (anchors[1][:, 2:] - anchors[1][:, :2]).prod(1).sqrt()
    assert torch.allclose(side, torch.full_like(side, 12.0), atol=1.0)
    # its prior: objectness far below 0 at the start, so a level added to a trained RPN out-ranks nothing
    assert (objectness[1] < -3).all()
    with torch.no_grad():  # make the fine level's anchors the best: the proposals are then small boxes
        rpn.fine_objectness.bias.fill_(10.0)
    p = rpn.propose([main, fine], torch.tensor([[96, 128]]))
    wh = p.boxes[:, 2:] - p.boxes[:, :2]
    assert len(p.boxes) == 2 * 10 and (wh.prod(1).sqrt() < 24).all()
    for b in range(2):  # score order within a branch
        o = p.objectness[p.branch == b]
        assert (o[:-1] >= o[1:]).all()
    # training: losses over both levels' anchors
    rpn.train()
    gt = [torch.tensor([[10.0, 10, 22, 22]]), torch.zeros(0, 4)]
    _, losses = rpn([main, fine], torch.tensor([[96, 128]] * 2), gt)
    assert losses["loss_rpn_box"].item() > 0


def test_fine_quota_keeps_the_stride_8_levels_best_survivors_within_the_cap():
    torch.manual_seed(0)
    # 64 px anchors at stride 16: clipped at the border they stay over 24 px, so size tells the levels apart
    kw = dict(anchor_sizes=(64,), fine_channels=4, fine_anchor_sizes=(12,),
              fine_pre_nms_top_n={"train": 100, "test": 50})
    rpn = make_rpn(**kw).eval()
    main, fine = torch.randn(2, 8, 6, 8), torch.randn(2, 4, 12, 16)
    with torch.no_grad():  # the fine level out-ranked: without a quota the stride-16 level fills the cap
        rpn.fine_objectness.bias.fill_(-20.0)
    sizes = torch.tensor([[96, 128]])
    plain = rpn.propose([main, fine], sizes)
    small = lambda p: (p.boxes[:, 2:] - p.boxes[:, :2]).prod(1).sqrt() < 24  # noqa: E731
    assert not small(plain).any()
    quota = make_rpn(**kw, fine_quota={"test": 4}).eval()
    quota.load_state_dict(rpn.state_dict())
    q = quota.propose([main, fine], sizes)
    for b in range(2):
        mine = q.branch == b
        assert mine.sum() == 10 and small(q)[mine].sum() == 4  # 4 of the cap of 10, the rest as before
        # the other 6 are the plain ranking's first 6; order and rank stay by objectness within the branch
        torch.testing.assert_close(q.boxes[mine & ~small(q)], plain.boxes[plain.branch == b][:6])
        o = q.objectness[mine]
        assert (o[:-1] >= o[1:]).all() and q.rank[mine].tolist() == list(range(10))
    # a quota larger than the cap gives the stride-8 level all of it; a quota of 0 is the plain ranking
    big = make_rpn(**kw, fine_quota={"test": 50}).eval()
    big.load_state_dict(rpn.state_dict())
    p = big.propose([main, fine], sizes)
    assert len(p.boxes) == 2 * 10 and small(p).all()
    zero = make_rpn(**kw, fine_quota={"test": 0}).eval()
    zero.load_state_dict(rpn.state_dict())
    torch.testing.assert_close(zero.propose([main, fine], sizes).boxes, plain.boxes)
    import pytest

    with pytest.raises(ValueError, match="fine_quota"):
        make_rpn(**kw, fine_quota={"test": -1})


def test_rpn_refuses_a_missing_level():
    rpn = make_rpn(fine_channels=4, fine_anchor_sizes=(12,), fine_pre_nms_top_n={"train": 100, "test": 50})
    import pytest

    with pytest.raises(ValueError, match="2 level"):
        rpn.predict(torch.randn(1, 8, 6, 8))
