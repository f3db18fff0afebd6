import random
import warnings

import numpy as np
import pytest
import torch

from airdet.build import build_airdet
from airdet.config import load_config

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
        return build_airdet(tiny_config(preset, extra).model)


@pytest.fixture
def tiny_model():
    return build_tiny().eval()


@pytest.fixture
def rng():
    return np.random.default_rng(0)
