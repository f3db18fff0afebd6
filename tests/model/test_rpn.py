import torch

from airdet.model.rpn import SupportGuidedRPN, anchor_grid, rank_within_groups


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


def test_rank_within_groups():
    groups = torch.tensor([1, 0, 1, 2, 0, 1])
    order, rank = rank_within_groups(groups)
    assert groups[order].tolist() == [0, 0, 1, 1, 1, 2]
    assert order.tolist() == [1, 4, 0, 2, 5, 3]  # stable: score order kept inside groups
    assert rank.tolist() == [0, 1, 0, 1, 2, 0]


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
