import math

import torch

from airdet.model.losses import (
    box_regression_loss,
    relation_classification_loss,
    rpn_objectness_loss,
    select_hard_examples,
)


def test_rpn_objectness_is_mean_bce_over_sampled_anchors():
    logits = torch.tensor([0.0, 2.0, -1.0, 0.5])
    labels = torch.tensor([1, 0, 0, 1])
    expected = -(math.log(0.5) + math.log(1 - torch.sigmoid(torch.tensor(2.0)).item())
                 + math.log(1 - torch.sigmoid(torch.tensor(-1.0)).item())
                 + math.log(torch.sigmoid(torch.tensor(0.5)).item())) / 4
    assert abs(rpn_objectness_loss(logits, labels).item() - expected) < 1e-6
    assert rpn_objectness_loss(torch.zeros(0), torch.zeros(0)).item() == 0.0


def test_box_losses_are_l1_sums_over_normalizer():
    d, t = torch.tensor([[1.0, 0, 0, 0], [0, 2.0, 0, 0]]), torch.zeros(2, 4)
    assert box_regression_loss(d, t, normalizer=6).item() == 0.5
    assert box_regression_loss(d, t, normalizer=3).item() == 1.0
    # No foreground (an episode whose query has no box of the class): the loss is exactly zero.
    assert box_regression_loss(torch.zeros(0, 4), torch.zeros(0, 4), normalizer=0).item() == 0.0


def test_hard_example_selection_ratio_one_two_one():
    # One query: 4 fg, 20 positive-branch bg, 20 negative-branch ROIs.
    labels = torch.tensor([1] * 4 + [0] * 20 + [0] * 20)
    negative = torch.tensor([False] * 24 + [True] * 20)
    scores = torch.rand(44)
    chosen = select_hard_examples(scores, labels, torch.zeros(44, dtype=torch.long), negative, max_background=64)
    fg = chosen[labels[chosen] == 1]
    bg = chosen[(labels[chosen] == 0) & ~negative[chosen]]
    neg = chosen[negative[chosen]]
    assert (len(fg), len(bg), len(neg)) == (4, 8, 4)
    # The hardest (highest-scoring) background and negative ROIs are the ones kept.
    assert set(bg.tolist()) == set((torch.arange(4, 24)[scores[4:24].topk(8).indices]).tolist())
    assert set(neg.tolist()) == set((torch.arange(24, 44)[scores[24:].topk(4).indices]).tolist())


def test_hard_example_selection_caps_background_and_is_per_query():
    labels = torch.tensor([1] * 50 + [0] * 100 + [1] * 1 + [0] * 10)
    negative = torch.zeros(161, dtype=torch.bool)
    query = torch.tensor([0] * 150 + [1] * 11)
    chosen = select_hard_examples(torch.rand(161), labels, query, negative, max_background=64)
    q0 = chosen[query[chosen] == 0]
    assert (labels[q0] == 0).sum() == 64  # min(2 * 50, 64)
    q1 = chosen[query[chosen] == 1]
    assert (labels[q1] == 0).sum() == 2 and (labels[q1] == 1).sum() == 1


def test_query_without_foreground_still_gets_background_terms():
    labels = torch.zeros(10, dtype=torch.long)
    negative = torch.tensor([False] * 5 + [True] * 5)
    chosen = select_hard_examples(torch.rand(10), labels, torch.zeros(10, dtype=torch.long), negative)
    assert len(chosen) == 3  # 0 fg, 2 bg, 1 negative (as if there were one fg)
    loss = relation_classification_loss(torch.randn(3, 2), labels[chosen])
    assert torch.isfinite(loss)


def test_object_free_query_gives_its_hardest_rois_and_leaves_the_others_alone():
    # query 0: an object-free scene (both branches negative, 30 ROIs); query 1: 2 fg, 10 bg, 10 negative-branch
    labels = torch.tensor([0] * 30 + [1] * 2 + [0] * 20)
    negative = torch.tensor([True] * 30 + [False] * 12 + [True] * 10)
    query = torch.tensor([0] * 30 + [1] * 22)
    scores = torch.rand(52)
    old = select_hard_examples(scores, labels, query, negative)
    assert (query[old] == 0).sum() == 1  # the default: one ROI, as a query with one foreground ROI
    chosen = select_hard_examples(scores, labels, query, negative, empty_query_rois=16)
    q0 = chosen[query[chosen] == 0]
    assert set(q0.tolist()) == set(scores[:30].topk(16).indices.tolist())  # the 16 hardest false alarms
    assert set(chosen[query[chosen] == 1].tolist()) == set(old[query[old] == 1].tolist())  # 2 : 4 : 2 unchanged
    few = select_hard_examples(scores[:5], labels[:5], query[:5], negative[:5], empty_query_rois=16)
    assert sorted(few.tolist()) == [0, 1, 2, 3, 4]  # capped by the ROIs there are


def test_relation_classification_loss_is_cross_entropy():
    logits = torch.tensor([[2.0, 0.0], [0.0, 3.0]])
    labels = torch.tensor([0, 1])
    expected = -(torch.log_softmax(logits, 1)[0, 0] + torch.log_softmax(logits, 1)[1, 1]) / 2
    torch.testing.assert_close(relation_classification_loss(logits, labels), expected)
