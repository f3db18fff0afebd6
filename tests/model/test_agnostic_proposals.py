"""Class-agnostic proposals (model.proposals=agnostic): one proposal network per frame, each pooled box scored
against the classes most like it; its training on every object's box."""
import pytest
import torch

from airdet.build import build_model
from airdet.config import load_config
from tests.conftest import TINY, build_tiny
from tests.model.test_shared_proposals import detections_match, prototypes

AGNOSTIC = ["model.agnostic_rpn=true", "model.proposals=agnostic", "model.head.score_threshold=0.0"]


def score_every_pair(model, image, protos, guided: int = 0):
    """The reference: the agnostic network's proposals (and, with ``guided``, every class's first ``guided``
    support-guided ones), pooled, and every (box, class) pair scored by the head."""
    feats, sizes, scales = model.query_features([image])
    p = model.agnostic.propose(feats, sizes)
    n = len(protos)
    boxes = [p.boxes]
    for c in range(n if guided else 0):
        fused = model.fuse(feats, {lv: k[c:c + 1] for lv, k in protos.rpn_kernels.items()})
        g = model.rpn.propose(fused, sizes)
        boxes.append(g.boxes[g.rank < guided])
    boxes = torch.cat(boxes)
    sources = model.query_sources(feats["res4"])
    rois = torch.cat([torch.zeros(len(boxes), 1), boxes], 1)
    roi_feats, terms = model.pool_query(sources, rois)
    r = torch.arange(len(rois)).repeat_interleave(n)
    branch = torch.arange(n).repeat(len(rois))
    logits, deltas = model.roi_heads.score(roi_feats[r], None if terms is None else (terms[0][r], terms[1][r]),
                                           protos.roi, branch)
    boxes, scores, b, _ = model.roi_heads.postprocess(logits, deltas, boxes[r], branch, torch.zeros_like(branch),
                                                      sizes, 0.0)
    return {"boxes": boxes / scales[0], "scores": scores, "labels": b}


@pytest.mark.parametrize("extra", [[], ["model.rpn.fine_anchor_sizes=[12,24]", "model.head.fine_pooling_below=48"]])
def test_k_at_the_class_count_scores_every_class_on_the_same_rois(extra):
    model = build_tiny(extra=AGNOSTIC + ["model.agnostic.k=3", *extra]).eval()
    protos = prototypes(model, 3, 0)
    image = torch.rand(3, 128, 160)
    with torch.no_grad():
        detections_match(score_every_pair(model, image, protos), model.detect([image], protos)[0])


def test_the_cascade_adds_the_most_alike_classes_own_proposals():
    model = build_tiny(extra=AGNOSTIC + ["model.agnostic.k=3", "model.agnostic.guided_classes=3",
                                         "model.agnostic.guided_proposals=10"]).eval()
    protos = prototypes(model, 3, 6)
    image = torch.rand(3, 128, 160)
    with torch.no_grad():
        detections_match(score_every_pair(model, image, protos, guided=10), model.detect([image], protos)[0])
        model.agnostic_guided = 0
        without = model.detect([image], protos)[0]
    detections_match(score_every_pair(model, image, protos), without)


def test_a_class_is_found_the_same_whatever_other_classes_are_registered():
    """The proposals do not depend on the classes: with k covering them all, class 0's detections among five
    classes are its detections alone (the per-class NMS keeps classes apart; the per-image cap is not reached)."""
    model = build_tiny(extra=AGNOSTIC + ["model.agnostic.k=5", "model.head.detections_per_image=1000"]).eval()
    protos = prototypes(model, 5, 1)
    image = torch.rand(3, 128, 160)
    with torch.no_grad():
        alone = model.detect([image], protos.index([0]))[0]
        among = model.detect([image], protos)[0]
    mine = among["labels"] == 0
    detections_match(alone, {k: v[mine] for k, v in among.items()})


def test_k_picks_the_classes_each_box_is_scored_against():
    model = build_tiny(extra=AGNOSTIC + ["model.agnostic.k=1"]).eval()
    protos = prototypes(model, 4, 2)
    image = torch.rand(3, 128, 160)
    with torch.no_grad():
        one = model.detect([image], protos)[0]
        model.agnostic_k = 4
        every = model.detect([image], protos)[0]
    assert 0 < len(one["scores"]) < len(every["scores"])


def test_two_images_batched_equal_each_alone():
    model = build_tiny(extra=AGNOSTIC).eval()
    protos = prototypes(model, 2, 3)
    images = [torch.rand(3, 128, 160), torch.rand(3, 128, 160)]
    with torch.no_grad():
        both = model.detect(images, protos)
        for i, image in enumerate(images):
            detections_match(model.detect([image], protos)[0], both[i])


def test_the_agnostic_mode_needs_its_network():
    cfg = load_config("airdet_lite0", TINY + ["model.proposals=agnostic"])
    with pytest.raises(ValueError, match="agnostic_rpn"):
        build_model(cfg.model, seed=0)
    # a model with the network runs in every mode
    model = build_tiny(extra=["model.agnostic_rpn=true", "model.head.score_threshold=0.0"]).eval()
    protos = prototypes(model, 2, 4)
    image = torch.rand(3, 128, 160)
    with torch.no_grad():
        for mode in ("per_class", "shared", "agnostic"):
            model.proposals = mode
            assert len(model.detect([image], protos)[0]["scores"]) > 0


def test_training_gives_the_agnostic_losses_and_needs_every_objects_box():
    model = build_tiny(extra=["model.agnostic_rpn=true"]).train()
    protos = prototypes(model, 2, 5)
    images = [torch.rand(3, 128, 160)]
    gt = [torch.tensor([[20.0, 20.0, 90.0, 100.0]]), torch.zeros(0, 4)]
    args = (images, protos, torch.tensor([0, 0]), torch.tensor([0, 1]), gt)
    with pytest.raises(ValueError, match="object_boxes"):
        model(*args)
    objects = [torch.tensor([[20.0, 20.0, 90.0, 100.0], [100.0, 30.0, 150.0, 70.0]])]
    _, losses = model(*args, object_boxes=objects)
    assert {"loss_agnostic_cls", "loss_agnostic_box", "loss_rpn_cls", "loss_cls"} <= set(losses)
    assert losses["loss_agnostic_box"] > 0
    sum(losses.values()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.agnostic.kernels.values())
    assert model.agnostic.rpn.objectness.weight.grad.abs().sum() > 0


def test_init_from_copies_the_trained_fusion_and_rpn():
    model = build_tiny(extra=["model.agnostic_rpn=true"])
    with torch.no_grad():
        for p in model.rpn.parameters():
            p.add_(0.5)
    kernels = {lv: torch.full_like(k, 0.25) for lv, k in model.agnostic.kernels.items()}
    model.agnostic.init_from(model.fusion, model.rpn, kernels)
    for a, b in zip(model.agnostic.rpn.state_dict().values(), model.rpn.state_dict().values()):
        assert torch.equal(a, b)
    assert all(torch.all(k == 0.25) for k in model.agnostic.kernels.values())
    # its own copies: training the agnostic network leaves the support-guided path as it was
    with torch.no_grad():
        model.agnostic.rpn.conv.weight.add_(1.0)
    assert not torch.equal(model.agnostic.rpn.conv.weight, model.rpn.conv.weight)
