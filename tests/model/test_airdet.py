import math
import random

import pytest
import torch

from tests.conftest import build_tiny


def episode(seed=0, b=1, k=2):
    """B queries (128x160) with one class each: branches [pos_0, neg_0, pos_1, neg_1, ...]."""
    g = torch.Generator().manual_seed(seed)
    images = [torch.rand(3, 128, 160, generator=g) for _ in range(b)]
    crops = torch.rand(2 * b, k, 3, 64, 64, generator=g)
    boxes = torch.tensor([8.0, 8, 56, 56]).expand(2 * b, k, 4).clone()
    query_index = torch.arange(b).repeat_interleave(2)
    labels = torch.tensor([0, 1]).repeat(b)
    gt = []
    for _ in range(b):
        gt += [torch.tensor([[30.0, 20, 90, 100]]), torch.zeros(0, 4)]
    return images, crops, boxes, query_index, labels, gt


def silent_parameters(model, images, crops, boxes, qi, labels, gt) -> list[str]:
    model.zero_grad(set_to_none=True)
    _, losses = model(images, model.encode_supports(crops, boxes), qi, labels, gt)
    assert set(losses) == {"loss_rpn_cls", "loss_rpn_box", "loss_cls", "loss_box_reg"}
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    assert trainable
    return [n for n, p in trainable if p.grad is None or not torch.any(p.grad != 0)]


@pytest.mark.parametrize("preset", ["airdet_lite0", "arpn_lite0"])
def test_training_step_reaches_every_trainable_parameter(preset):
    model = build_tiny(preset, extra=["model.module_init=release"]).train()
    assert silent_parameters(model, *episode(b=2)) == []


def test_active_init_reaches_every_parameter_after_one_step():
    """GLR and PRE start with a zero last layer: at step 1 only the layers behind it get no gradient; once the last
    layer has moved (one SGD step), every parameter does."""
    model = build_tiny().train()
    inputs = episode(b=2)
    silent = silent_parameters(model, *inputs)
    assert silent and all(n.startswith("aggregator.") or ".pre.relation." in n for n in silent)
    assert "aggregator.mlp.2.weight" not in silent and "roi_heads.box_branch.pre.relation.mlp.1.weight" not in silent
    torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.01).step()
    assert silent_parameters(model, *inputs) == []


def test_inference_shapes_and_prototypes(tiny_model):
    crops = torch.rand(3, 2, 3, 64, 64)
    protos = tiny_model.encode_supports(crops, torch.tensor([4.0, 4, 60, 60]).expand(3, 2, 4))
    assert len(protos) == 3
    assert {k: tuple(v.shape) for k, v in protos.rpn_kernels.items()} == {
        "res2": (3, 24), "res3": (3, 40), "res4": (3, 112)}
    assert protos.roi.shape == (3, 320, 7, 7)
    dets = tiny_model.detect([torch.rand(3, 100, 140), torch.rand(3, 150, 120)], protos)
    assert len(dets) == 2
    for d, (h, w) in zip(dets, [(100, 140), (150, 120)]):
        assert d["boxes"].shape[1] == 4 and len(d["boxes"]) == len(d["scores"]) == len(d["labels"])
        assert len(d["boxes"]) <= 100
        assert (d["boxes"][:, 2] <= w + 1e-3).all() and (d["boxes"][:, 3] <= h + 1e-3).all()
        assert set(d["labels"].tolist()) <= {0, 1, 2}
        assert torch.all(d["scores"][:-1] >= d["scores"][1:])


@pytest.mark.parametrize("num_classes", [1, 3, 20])
def test_batched_inference_equals_per_class_loop(num_classes):
    model = build_tiny(extra=["model.head.score_threshold=0.0"]).eval()
    torch.manual_seed(num_classes)
    protos = model.encode_supports(torch.rand(num_classes, 2, 3, 64, 64),
                                   torch.tensor([4.0, 4, 60, 60]).expand(num_classes, 2, 4))
    images = [torch.rand(3, 128, 160)]
    batched = model.detect(images, protos, batched=True)[0]
    looped = model.detect(images, protos, batched=False)[0]
    assert len(batched["scores"]) > 0
    assert len(batched["scores"]) == len(looped["scores"])
    torch.testing.assert_close(batched["scores"], looped["scores"], atol=1e-5, rtol=1e-5)
    # Same detections; equal scores may come in either order, so match each box to one of the other path.
    for box, label, score in zip(batched["boxes"], batched["labels"], batched["scores"]):
        same = ((looped["boxes"] - box).abs().amax(1) < 1e-3) & (looped["labels"] == label)
        assert same.any(), f"batched detection {box.tolist()} (class {label}) missing from the per-class path"
        assert (looped["scores"][same] - score).abs().min() < 1e-5


@pytest.mark.parametrize("chunks", [(1, 7), (3, 50), (8, 1024)])
def test_chunked_inference_gives_the_same_detections(chunks):
    """Classes and ROIs worked through in chunks (bounded memory) give the all-at-once detections, 2 images."""
    model = build_tiny(extra=["model.head.score_threshold=0.0", "model.head.branch_chunk=0",
                              "model.head.roi_chunk=0"]).eval()
    torch.manual_seed(5)
    protos = model.encode_supports(torch.rand(7, 2, 3, 64, 64), torch.tensor([4.0, 4, 60, 60]).expand(7, 2, 4))
    images = [torch.rand(3, 128, 160), torch.rand(3, 96, 128)]
    with torch.no_grad():
        whole = model.detect(images, protos)
        model.branch_chunk, model.roi_chunk = chunks
        parts = model.detect(images, protos)
    for a, b in zip(whole, parts):
        assert len(a["scores"]) > 0 and torch.equal(a["labels"], b["labels"])
        torch.testing.assert_close(a["boxes"], b["boxes"], atol=1e-3, rtol=0)  # pixels; GEMM blocking differs
        torch.testing.assert_close(a["scores"], b["scores"], atol=1e-5, rtol=0)


def test_query_without_a_box_of_the_class_and_one_shot():
    model = build_tiny().train()
    images, crops, boxes, qi, labels, _ = episode(k=1)
    protos = model.encode_supports(crops, boxes)  # one shot per class: GLR is the identity
    _, losses = model(images, protos, qi, labels, [torch.zeros(0, 4), torch.zeros(0, 4)])
    assert losses["loss_rpn_box"].item() == 0.0 and losses["loss_box_reg"].item() == 0.0
    assert losses["loss_cls"].item() > 0 and losses["loss_rpn_cls"].item() > 0
    sum(losses.values()).backward()


def test_training_mode_requires_targets():
    model = build_tiny().train()
    images, crops, boxes, qi, labels, _ = episode()
    with pytest.raises(ValueError, match="gt_boxes"):
        model(images, model.encode_supports(crops, boxes), qi, labels)


@pytest.mark.slow
def test_overfits_one_tiny_episode():
    """80 SGD steps on one fixed episode: the classification losses fall >= 2x and the total >= 1.5x.

    Factors compare the first step with the mean of the last 10 (the box losses appear only once the RPN finds
    foreground proposals, so the total is noisier than its parts). Gradients are clipped (norm 0.5) because
    unclipped SGD at this rate diverged to NaN on some machines (step ~55, BLAS- and thread-dependent); with
    clipping the loop falls by 4-5x under both 1 and 2 threads.
    """
    model = build_tiny(seed=0).train()
    random.seed(0)
    images, crops, boxes, qi, labels, gt = episode(seed=1)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=0.01, momentum=0.9)
    total_hist, cls_hist = [], []
    for step in range(80):
        torch.manual_seed(step)
        _, losses = model(images, model.encode_supports(crops, boxes), qi, labels, gt)
        total = sum(losses.values())
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 0.5)
        opt.step()
        total_hist.append(total.item())
        cls_hist.append(losses["loss_rpn_cls"].item() + losses["loss_cls"].item())
    assert all(math.isfinite(t) for t in total_hist), f"non-finite loss at step {total_hist}"
    last_total, last_cls = sum(total_hist[-10:]) / 10, sum(cls_hist[-10:]) / 10
    assert last_cls < cls_hist[0] / 2, f"classification losses {cls_hist[0]:.3f} -> {last_cls:.3f}"
    assert last_total < total_hist[0] / 1.5, f"total loss {total_hist[0]:.3f} -> {last_total:.3f}"


def test_shared_pooling_of_query_terms_equals_per_roi_convs():
    """Pooling the classifier's 1x1-conv maps equals applying the convs to pooled ROIs (the speed-up is exact)."""
    model = build_tiny().eval()
    res4 = torch.randn(1, 112, 8, 10)
    rois = torch.tensor([[0, 0.0, 0, 60, 50], [0, 30, 20, 160, 128], [0, -10, -5, 20, 30]])
    feats, terms = model.pool_query_rois(res4, rois)
    local, patch = model.roi_heads.classifier.query_maps(feats)
    torch.testing.assert_close(terms[0], local, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(terms[1], patch, atol=1e-4, rtol=1e-4)
    protos, branch = torch.randn(1, 320, 7, 7), torch.zeros(3, dtype=torch.long)
    clf = model.roi_heads.classifier
    torch.testing.assert_close(clf(feats, protos, branch, terms), clf(feats, protos, branch), atol=1e-4, rtol=1e-4)


def test_seeded_losses_keep_their_known_values():
    """A fixed tiny model, episode and seed give these losses (recorded on 2026-12-13, identical under 1 and 2
    threads; the box coding moved out of torchvision's private module without changing them, the per-module
    random streams did). A change here means the training numerics changed: initialisation, sampling, matching,
    box coding or a loss."""
    model = build_tiny(seed=0).train()
    random.seed(0)
    torch.manual_seed(0)
    images, crops, boxes, qi, labels, gt = episode(seed=1, b=2)
    _, losses = model(images, model.encode_supports(crops, boxes), qi, labels, gt)
    expected = {"loss_rpn_cls": 0.672859, "loss_rpn_box": 0.002895, "loss_cls": 0.705191, "loss_box_reg": 7.4e-05}
    for key, value in expected.items():
        assert losses[key].item() == pytest.approx(value, rel=1e-3, abs=2e-6), key
