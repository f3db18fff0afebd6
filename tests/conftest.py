import os
import random
import warnings

# The suite sets its own thread count, before torch starts its pools, and passes it to the subprocesses it runs
# (CLI, torchrun): on a shared 2-core machine, 2 threads per process thrash (a detect went from 0.6 s to 1.9 s).
# AIRDET_TEST_THREADS overrides it.
THREADS = os.environ.get("AIRDET_TEST_THREADS", "1")
os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = THREADS

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(int(THREADS))

from airdet.build import build_model  # noqa: E402
from airdet.config import load_config  # noqa: E402

# A small but complete AirDet: Lite0 layout, random init, narrow heads, small images. Same code paths as presets.
TINY = [
    "model.backbone.weights=null",
    "model.input.min_size_train=[128]",
    "model.input.min_size_test=128",
    "model.input.max_size=192",
    "model.input.support_size=64",
    "model.rpn.pre_nms_top_n_train=300",
    "model.rpn.post_nms_top_n_train=64",
    "model.rpn.pre_nms_top_n_test=300",
    "model.rpn.post_nms_top_n_test=20",
    "model.head.batch_size_per_image=32",
    "model.head.global_hidden=32",
    "model.head.patch_channels=16",
    "model.head.patch_out_channels=32",
    "model.head.box_hidden=32",
    "model.head.pre_hidden=16",
    "model.head.glr_conv_channels=32",
    "model.head.glr_relation_channels=16",
    "model.head.glr_mlp_channels=16",
]


def tiny_config(preset: str = "airdet_lite0", extra: list[str] | None = None):
    return load_config(preset, TINY + (extra or []))


def build_tiny(preset: str = "airdet_lite0", seed: int = 0, extra: list[str] | None = None):
    torch.manual_seed(seed)
    random.seed(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return build_model(tiny_config(preset, extra).model)


@pytest.fixture
def tiny_model():
    return build_tiny().eval()


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def tiny_bench(tmp_path_factory):
    """The tiny synthetic benchmark, built once per session through the CLI (`airdet bench build`), as a user would."""
    import json

    from airdet.cli import main

    out = tmp_path_factory.mktemp("synth")
    assert main(["bench", "build", "--preset", "tiny", "--out", str(out), "--no-progress"]) == 0
    return out, json.loads((out / "manifest.json").read_text())


@pytest.fixture(scope="session")
def two():
    """The shipped model with the demo set's first two classes (3 shots each). Shared by the modules that use it:
    a test makes its own ``Detector(two.model, two.config)`` and copies the classes in, never changing this one.
    At the model's own scale alone (the fast profile): these tests are about classes, negatives and calibration,
    which run alike at every scale, and the near pass would double their time; the shipped default's scales have
    tests of their own (tests/test_query_scales.py, the demo's AP50, the engines' equality)."""
    from airdet import Detector
    from airdet.classes.coco import coco_shots
    from airdet.pretrained import DEMO_SET

    det = Detector.from_pretrained(overrides=["model.input.extra_test_sizes=[]"])
    for name, images, boxes in coco_shots(DEMO_SET / "supports" / "instances.json", DEMO_SET / "supports", 3)[:2]:
        det.add_class(name, images, boxes)
    return det
