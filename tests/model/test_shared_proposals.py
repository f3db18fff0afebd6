"""Proposals shared by all classes (model.proposals=shared): the pool, the class filter, the class ranking, and
the detections against the paper's per-class path."""
import pytest
import torch

from airdet.model.shared_proposals import (Proposals, agnostic_kernels, class_filter, pool_proposals, proposer_pairs,
                                           rank_classes)
from tests.conftest import build_tiny

SHARED = ["model.proposals=shared", "model.head.score_threshold=0.0"]


def detections_match(a: dict, b: dict) -> None:
    """The same detections; equal scores may come in either order, so each box is matched to one of the other."""
    assert len(a["scores"]) > 0 and len(a["scores"]) == len(b["scores"])
    torch.testing.assert_close(a["scores"], b["scores"], atol=1e-5, rtol=1e-5)
    for box, label, score in zip(a["boxes"], a["labels"], a["scores"]):
        same = ((b["boxes"] - box).abs().amax(1) < 1e-3) & (b["labels"] == label)
        assert same.any(), f"detection {box.tolist()} (class {label}) missing"
        assert (b["scores"][same] - score).abs().min() < 1e-5


def prototypes(model, n, seed):
    torch.manual_seed(seed)
    return model.encode_supports(torch.rand(n, 2, 3, 64, 64), torch.tensor([4.0, 4, 60, 60]).expand(n, 2, 4))


def test_one_class_with_a_quota_over_every_proposal_equals_the_per_class_path():
    covering = ["model.shared_proposals.quota=1000", "model.shared_proposals.candidates=1000",
                "model.shared_proposals.pool_size=1000"]
    per_class = build_tiny(extra=["model.head.score_threshold=0.0"]).eval()
    shared = build_tiny(extra=SHARED + covering).eval()
    shared.load_state_dict(per_class.state_dict())
    protos = prototypes(per_class, 1, 0)
    images = [torch.rand(3, 128, 160)]
    detections_match(per_class.detect(images, protos)[0], shared.detect(images, protos)[0])


@pytest.mark.parametrize("images", [1, 2])
def test_the_filter_with_k_equal_to_the_class_count_scores_every_class(images):
    every = build_tiny(extra=SHARED + ["model.shared_proposals.filter_k=1000"]).eval()
    k_is_n = build_tiny(extra=SHARED + ["model.shared_proposals.filter_k=5"]).eval()
    k_is_n.load_state_dict(every.state_dict())
    protos = prototypes(every, 5, 1)
    queries = [torch.rand(3, 128, 160), torch.rand(3, 96, 128)][:images]
    for a, b in zip(every.detect(queries, protos), k_is_n.detect(queries, protos)):
        detections_match(a, b)


def test_a_small_filter_scores_fewer_pairs_and_keeps_each_box_s_best_class():
    model = build_tiny(extra=SHARED + ["model.shared_proposals.filter_k=1"]).eval()
    protos = prototypes(model, 6, 2)
    out = model.detect([torch.rand(3, 128, 160)], protos)[0]
    assert len(out["scores"]) > 0 and set(out["labels"].tolist()) <= set(range(6))


def test_pool_takes_each_class_s_quota_first_then_the_rest_by_objectness():
    # two branches of one image, 3 disjoint boxes each; branch 1's objectness is far higher
    boxes = torch.tensor([[0.0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10],
                          [0, 20, 10, 30], [20, 20, 30, 30], [40, 20, 50, 30]])
    props = Proposals(boxes, torch.tensor([0, 0, 0, 1, 1, 1]), torch.tensor([1.0, 0.5, 0.2, 9.0, 8.0, 7.0]),
                      torch.tensor([0, 1, 2, 0, 1, 2]))
    image = torch.zeros(6, dtype=torch.long)
    cand, pool = pool_proposals(props, image, 1, quota=1, candidates=3, pool_size=4, iou_threshold=0.7)
    assert cand.tolist() == [0, 1, 2, 3, 4, 5]
    assert pool.tolist() == [3, 0, 4, 5]  # both quotas (by objectness), then the rest by objectness, capped at 4
    _, pool = pool_proposals(props, image, 1, quota=0, candidates=2, pool_size=10, iou_threshold=0.7)
    assert pool.tolist() == [3, 4, 0, 1]  # candidates: the first 2 of each branch


def test_proposers_are_the_classes_whose_proposal_overlaps_a_pooled_box():
    pool = torch.tensor([[0.0, 0, 10, 10], [50, 50, 60, 60]])
    cand = torch.tensor([[0.0, 0, 10, 10], [0.5, 0, 10, 10], [50, 50, 60, 60], [0, 0, 10, 10]])
    roi, branch = proposer_pairs(pool, torch.tensor([0, 0]), cand, torch.tensor([0, 2, 1, -1]),
                                 torch.tensor([0, 0, 0, 0]), 0.7)
    assert sorted(zip(roi.tolist(), branch.tolist())) == [(0, 0), (0, 2), (1, 1)]  # the agnostic branch: none


def test_class_filter_keeps_the_k_most_similar_classes_of_the_roi_s_image_and_the_proposers():
    rois = torch.tensor([[1.0, 0, 0], [0, 1.0, 0]])
    classes = torch.tensor([[1.0, 0, 0], [0.9, 0.1, 0], [0, 1.0, 0], [0, 0, 1.0]])
    roi, branch = class_filter(rois, classes, torch.tensor([0, 0]), torch.tensor([0, 0, 0, 1]), 1,
                               torch.tensor([1]), torch.tensor([0]))
    assert list(zip(roi.tolist(), branch.tolist())) == [(0, 0), (1, 0), (1, 2)]  # branch 3 is another image's
    roi, branch = class_filter(rois, classes, torch.tensor([0, 0]), torch.tensor([0, 0, 0, 1]), 4,
                               torch.tensor([], dtype=torch.long), torch.tensor([], dtype=torch.long))
    assert len(roi) == 6  # k >= N: every branch of the ROI's image
    roi, branch = class_filter(rois, classes, torch.tensor([0, 0]), torch.tensor([0, 0, 0, 1]), 0,
                               torch.tensor([1]), torch.tensor([2]))
    assert list(zip(roi.tolist(), branch.tolist())) == [(1, 2)]  # k = 0: the proposers only


def test_rank_classes_keeps_the_best_matching_per_image():
    query = torch.zeros(2, 3, 2, 2)
    query[0, 0] = 1.0  # image 0 is all channel 0
    query[1, 2] = 1.0  # image 1 all channel 2
    desc = torch.eye(3).repeat(2, 1)  # branches 0-2 on image 0, 3-5 on image 1
    keep = rank_classes(query, desc, torch.tensor([0, 0, 0, 1, 1, 1]), 1)
    assert keep.tolist() == [True, False, False, False, False, True]
    kernels = agnostic_kernels({"res4": torch.arange(6.0)[:, None]}, torch.tensor([0, 0, 0, 1, 1, 1]), 2)
    assert kernels["res4"].squeeze(1).tolist() == [1.0, 4.0]


def test_ranked_fusion_still_detects_and_the_agnostic_branch_proposes_no_class():
    model = build_tiny(extra=SHARED + ["model.shared_proposals.rpn_classes=2"]).eval()
    protos = prototypes(model, 6, 3)
    out = model.detect([torch.rand(3, 128, 160)], protos)[0]
    assert len(out["scores"]) > 0 and out["labels"].min() >= 0


def test_training_in_shared_mode_samples_each_branch_from_its_image_s_pool():
    from airdet.model.airdet import AirDet

    a, b, c = torch.ones(2, 4), torch.zeros(3, 4), torch.full((1, 4), 5.0)
    shared = AirDet.share_proposals([a, b, c], torch.tensor([0, 0, 1]))
    assert [len(p) for p in shared] == [5, 5, 1] and torch.equal(shared[0], shared[1])
    model = build_tiny(extra=["model.proposals=shared"]).train()
    torch.manual_seed(0)
    protos = model.encode_supports(torch.rand(2, 2, 3, 64, 64), torch.tensor([4.0, 4, 60, 60]).expand(2, 2, 4))
    _, losses = model([torch.rand(3, 128, 160)], protos, torch.tensor([0, 0]), torch.tensor([0, 1]),
                      gt_boxes=[torch.tensor([[10.0, 10, 60, 60]]), torch.zeros(0, 4)])
    assert set(losses) >= {"loss_cls", "loss_box_reg", "loss_rpn_cls"} and all(v.isfinite() for v in losses.values())
