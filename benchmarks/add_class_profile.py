"""One-off (retired once recorded): Where add_class's time goes (5 shots, the shipped model, 2 threads): crop, support backbone, the rest of the
encoding (kernels, GLR, res5), the store; torch and onnxruntime engines. Median of 7 after 2 warm-ups."""
import statistics, sys, time
import numpy as np
import torch
torch.set_num_threads(2)
from airdet import Detector
from airdet.classes.coco import coco_shots
from airdet.classes.shots import support_shots
from airdet.images import load_image
from airdet.pretrained import DEMO_SET

name, paths, boxes = coco_shots(DEMO_SET / "supports" / "instances.json", DEMO_SET / "supports", 5)[0]
images = [load_image(p) for p in paths]
# python benchmarks/add_class_profile.py  (OMP_NUM_THREADS=2, idle machine)
print("support images", [im.shape for im in images])

def med(fn, n=7):
    for _ in range(2): fn()
    t = []
    for _ in range(n):
        t0 = time.perf_counter(); fn(); t.append(1000 * (time.perf_counter() - t0))
    return statistics.median(t)

for engine in ("torch", "onnxruntime"):
    det = Detector.from_pretrained(engine=engine)
    S, C = det.support_size, det.support_context
    crops, cboxes = support_shots(name, images, boxes, S, C)
    x = det._engine  # noqa
    t_all = med(lambda: det.add_class("tmp", images, boxes, replace=True))
    t_crop = med(lambda: support_shots(name, images, boxes, S, C))
    t_enc = med(lambda: det._encode(crops, cboxes))
    from airdet.model.transform import to_unit_float
    xin = to_unit_float(torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2)[None], det.device)
    norm = det.model.transform.normalize(xin.flatten(0, 1))
    bb = det._engine.support_backbone or det.model.backbone
    with torch.no_grad():
        t_bb = med(lambda: bb(norm))
        feats = bb(norm)
        b = torch.from_numpy(cboxes)[None]
        t_k = med(lambda: det.model.support_kernels(feats, b))
        kern = det.model.support_kernels(feats, b)
        t_rest = med(lambda: det.model.encode_support_features(kern, feats["res4"], b))
    print(f"{engine}: add_class {t_all:.0f} ms = crops {t_crop:.0f} + encode {t_enc:.0f} (support backbone {t_bb:.0f}, "
          f"kernels {t_k:.0f}, GLR + res5 + rest {t_rest:.0f}) + store {t_all - t_crop - t_enc:.0f}; crops {S}+{C} px -> {tuple(norm.shape)}")
