"""Evaluation during training: a quick AP on the validation split, logged as a training signal."""
from __future__ import annotations

from ..config import AirDetConfig
from ..data.dataset import load_coco
from ..model.airdet import AirDet


def periodic_eval(model: AirDet, cfg: AirDetConfig) -> dict[str, float]:
    """AP of the current model on the validation split (few images, one support group): a training signal."""
    from ..api import Detector
    from ..evaluation.evaluate import EvalConfig, evaluate

    d = cfg.data
    val = load_coco(d.val_json, d.val_images or None, name="val")
    ids = [val.category_id(n) for n in d.val_classes] if d.val_classes else sorted(val.categories)
    test = val.subset(set(sorted(val.images)[: d.val_max_images]), name="val")
    det = Detector(model, cfg, device=next(model.parameters()).device)
    report = evaluate(det, test, ids, support_source=val, progress=False,
                      cfg=EvalConfig(shots=[d.val_shots], seeds=list(range(d.val_groups))))
    mean = report["shots"][d.val_shots]["mean"]
    return {"val_AP": mean["AP"], "val_AP50": mean["AP50"]}
