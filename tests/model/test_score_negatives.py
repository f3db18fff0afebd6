"""``AirDet.score_negatives``: the negatives scored on the detections' own boxes, by the relation head that scores
the classes, each against the classes it guards only."""
import numpy as np
import torch

from airdet.build import build_model
from airdet.config import load_config
from airdet.structures import NegativeInputs


def test_each_negative_is_scored_on_the_boxes_of_the_classes_it_guards():
    torch.manual_seed(0)
    model = build_model(load_config("airdet_lite0")).eval()
    with torch.no_grad():
        feats, sizes, _ = model.query_features([torch.rand(3, 240, 320)])
        sources = model.query_sources(feats["res4"])
        a = model.pooler_size
        c5 = model.roi_heads.classifier.channels
        classes = torch.rand(2, c5, a, a)
        boxes = torch.tensor([[10.0, 10.0, 100.0, 90.0], [50.0, 40.0, 200.0, 150.0], [5.0, 5.0, 30.0, 28.0]])
        labels = torch.tensor([0, 1, 1])
        image = torch.zeros(3, dtype=torch.long)
        # negative 0 is class 1's own prototype: it ties class 1 on class 1's boxes; negative 1 guards every class
        negs = NegativeInputs(torch.stack([classes[1], torch.rand(c5, a, a)]), torch.tensor([1, -1]),
                              torch.tensor([0.0, 0.0]))
        neg, own = model.score_negatives(sources, boxes, image, labels, classes, negs)
        # the class's own logit is what the head gives the box against the class
        rois = torch.cat([image[:, None].float(), boxes], 1)
        f, t = model.pool_query(sources, rois)
        ref = model.roi_heads.classifier(f, classes, labels, t)
        assert torch.allclose(own, ref[:, 1] - ref[:, 0], atol=1e-5)
        alone = model.score_negatives(sources, boxes, image, labels, classes,
                                      NegativeInputs(negs.roi[1:], negs.guards[1:], negs.slack[1:]))[0]
        # box 0 (class 0): only the shared negative applies; boxes 1, 2: the best of the two, one the class itself
        assert torch.allclose(neg[0], alone[0], atol=1e-5)
        assert (neg[1:] >= own[1:] - 1e-5).all() and torch.allclose(torch.maximum(own[1:], alone[1:]), neg[1:],
                                                                     atol=1e-5)
        # slack is added to a negative's logit; no negative: -inf
        shifted = model.score_negatives(sources, boxes, image, labels, classes,
                                        NegativeInputs(negs.roi[1:], negs.guards[1:], torch.tensor([0.5])))[0]
        assert torch.allclose(shifted, alone + 0.5, atol=1e-5)
        none = model.score_negatives(sources, boxes, image, labels, classes,
                                     NegativeInputs(negs.roi[:1], torch.tensor([1]), torch.zeros(1)))[0]
        assert torch.isinf(none[0]) and none[0] < 0 and np.isfinite(none[1:].numpy()).all()
        # through detect: the detections are those without negatives, with the two logits beside them
        protos = model.encode_supports(torch.rand(2, 2, 3, 128, 128),
                                       torch.tensor([[[20.0, 20.0, 100.0, 110.0]] * 2] * 2))
        query = torch.rand(3, 240, 320)
        plain = model.detect([query], protos, score_threshold=0.0)[0]
        both = model.detect([query], protos, score_threshold=0.0, negatives=negs)[0]
        assert len(plain["boxes"]) > 0 and torch.equal(plain["boxes"], both["boxes"])
        assert both["negative_logits"].shape == both["class_logits"].shape == plain["scores"].shape
