"""Builds an AirDet model from a config: the only place that reads the config and maps it to module arguments.

Named preset builders (``airdet_lite0()``, ...), their registry, and the trained weights that ship with the package
live here too, so that everything a preset name means is in one file.
"""
from __future__ import annotations

import contextlib
import dataclasses
import zlib
from collections.abc import Iterator
from pathlib import Path

import torch

from .config import AirDetConfig, ModelConfig, load_config
from .model.airdet import AirDet
from .model.backbones.base import STRIDES, Backbone
from .model.backbones.efficientnet_lite import VARIANTS, EfficientNetLiteC4
from .model.backbones.resnet_c4 import ResNetC4
from .model.glr import MeanAggregator, ShotsAggregator
from .model.pre import BoxBranch, PrototypeRelationEmbedding
from .model.relation_head import MultiRelationClassifier
from .model.roi_heads import RelationROIHeads
from .model.roi_pyramid import ROIPyramid
from .model.agnostic_proposals import AgnosticProposer
from .model.rpn import SupportGuidedRPN
from .model.scs import CrossScaleFusion, SingleScaleAttention
from .model.transform import ImageTransform
from .query_scales import QueryScales

BACKBONES = ("resnet50_c4", "resnet101_c4", *VARIANTS)


def build_backbone(name: str, weights: str | None, frozen_stages: int, stride_in_1x1: bool = False) -> Backbone:
    if name.startswith("resnet"):
        if name not in ("resnet50_c4", "resnet101_c4"):
            raise ValueError(f"unknown backbone {name!r}; choose from {', '.join(BACKBONES)}")
        return ResNetC4(name, weights, frozen_stages, stride_in_1x1)
    if stride_in_1x1:
        raise ValueError(f"model.backbone.stride_in_1x1 applies to the ResNets only, not {name!r}")
    if name in VARIANTS:
        return EfficientNetLiteC4(name, weights, frozen_stages)
    raise ValueError(f"unknown backbone {name!r}; choose from {', '.join(BACKBONES)}")


@contextlib.contextmanager
def module_stream(seed: int, name: str) -> Iterator[None]:
    """Draw a module's initial weights from its own random stream, derived from ``seed`` and the module's name.

    Presets that share a module (AirDet and A-RPN share the backbone, RPN, classifier and box MLP) then start it
    bit-identically whatever else they build, and building a model leaves the global stream (the data's and the
    samplers') where it was, so an A/B compares modules, not random draws.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed((seed * 0x9E3779B1 + zlib.crc32(name.encode())) % 2 ** 63)
        yield


def build_model(cfg: AirDetConfig | ModelConfig | str, seed: int | None = None) -> AirDet:
    """An AirDet model from a config, its model section, or a preset name (``airdet presets`` lists them).

    The only place that maps the config to the modules' plain arguments.

    Args:
        cfg: the config.
        seed: base of the modules' random streams (see ``module_stream``); default ``torch.initial_seed()``,
            i.e. the last ``torch.manual_seed``.
    """
    if isinstance(cfg, str):
        cfg = load_config(cfg)
    m = cfg.model if isinstance(cfg, AirDetConfig) else cfg
    if m.module_init not in ("active", "release"):
        raise ValueError(f"model.module_init must be 'active' or 'release', got {m.module_init!r}")
    seed = torch.initial_seed() if seed is None else seed
    active = m.module_init == "active"
    release = m.release_numerics
    with module_stream(seed, "backbone"):
        b = build_backbone(m.backbone.name, m.backbone.weights, m.backbone.frozen_stages, m.backbone.stride_in_1x1)
    ch = b.channels
    fine_sizes = tuple(m.rpn.fine_anchor_sizes)
    with module_stream(seed, "fusion"):
        if m.scs:
            fused = m.scs_fused_channels or 2 * ch["res2"]
            fusion = CrossScaleFusion((ch["res2"], ch["res3"], ch["res4"]), fused, m.scs_init_scale,
                                      "bicubic" if release else "area", m.module_norm, fine=bool(fine_sizes))
        else:
            fusion = SingleScaleAttention(fine=bool(fine_sizes))
    r, h = m.rpn, m.head
    with module_stream(seed, "rpn"):
        rpn = SupportGuidedRPN(
            ch["res4"], r.anchor_sizes, r.aspect_ratios, STRIDES["res4"], r.fg_iou, r.bg_iou, r.batch_size_per_image,
            r.positive_fraction, {"train": r.pre_nms_top_n_train, "test": r.pre_nms_top_n_test},
            {"train": r.post_nms_top_n_train, "test": r.post_nms_top_n_test}, r.nms_thresh, r.anchor_offset,
            round_anchors=not release, fine_channels=ch["res3"], fine_anchor_sizes=fine_sizes,
            fine_pre_nms_top_n={"train": r.fine_pre_nms_top_n_train, "test": r.fine_pre_nms_top_n_test},
            fine_quota={"test": r.fine_quota_test},
        )
    c5 = ch["res5"]
    with module_stream(seed, "aggregator"):
        aggregator = (ShotsAggregator(c5, h.glr_conv_channels, h.glr_relation_channels, h.glr_mlp_channels,
                                      zero_init=active, logit_relu=release, norm=m.module_norm)
                      if m.glr else MeanAggregator())
    with module_stream(seed, "classifier"):
        classifier = MultiRelationClassifier(c5, h.global_hidden, h.patch_channels, h.patch_out_channels,
                                             "sum" if release else "mean")
    with module_stream(seed, "pre"):
        pre = (PrototypeRelationEmbedding(c5, h.pooler_size, h.pre_hidden, zero_init=active, norm=m.module_norm)
               if m.pre else None)
    with module_stream(seed, "box_branch"):
        box_branch = BoxBranch(c5, h.pooler_size, h.box_hidden, pre)
    heads = RelationROIHeads(
        classifier, box_branch,
        h.fg_iou, h.batch_size_per_image, h.positive_fraction, h.bbox_reg_weights, h.score_threshold, h.nms_thresh,
        h.detections_per_image, h.max_background, h.part_suppression, h.cross_class_nms, h.empty_query_rois,
        h.rival_factor, h.rival_iou,
    )
    bb = m.backbone
    for key, value in (("pixel_mean", bb.pixel_mean), ("pixel_std", bb.pixel_std)):
        if value and len(value) != 3:
            raise ValueError(f"model.backbone.{key} needs 3 values (one per channel), got {list(value)}")
    transform = ImageTransform(bb.pixel_mean or b.pixel_mean, bb.pixel_std or b.pixel_std, m.input.min_size_train,
                               m.input.min_size_test, m.input.max_size, channel_order=bb.pixel_order,
                               extra_test_sizes=m.input.extra_test_sizes,
                               extra_test_max_box=m.input.extra_test_max_box,
                               extra_test_min_box=m.input.extra_test_min_box)
    shared = dataclasses.replace(m.shared_proposals)  # the model's own copy: a later change of the config is not its
    pyramid = None
    if h.fine_pooling_below:
        with module_stream(seed, "pyramid"):
            pyramid = ROIPyramid(ch["res4"], c5, h.fine_pooling_below)
    agnostic = None
    if m.proposals == "agnostic" and not m.agnostic_rpn:
        raise ValueError("model.proposals: agnostic needs model.agnostic_rpn: true (the class-agnostic proposal "
                         "network, trained: configs/synthetic_airdet_lite0_agnostic.yaml)")
    if m.agnostic_rpn:
        with module_stream(seed, "agnostic"):
            # copies of the fusion and RPN just built (a trained model's own weights replace them: init_from)
            agnostic = AgnosticProposer(fusion, rpn, ch, m.agnostic.pool_size, m.agnostic.train_pool)
    return AirDet(b, fusion, rpn, aggregator, heads, transform, h.roi_pooling, h.pooler_size, h.support_pooler_size,
                  h.branch_chunk, h.roi_chunk, m.proposals, shared, pyramid, agnostic, m.agnostic.k,
                  m.agnostic.loss_weight, m.agnostic.guided_classes, m.agnostic.guided_proposals)


# Trained weights shipped inside the package (preset name -> file); the other presets have ImageNet backbones only.
SHIPPED_WEIGHTS = {"airdet_lite0": Path(__file__).parent / "assets" / "models" / "airdet_lite0.safetensors"}


def query_scales_of(cfg: AirDetConfig) -> QueryScales:
    """The detector's test scales (``model.input``: the model's own and ``extra_test_sizes``) and the merge's
    post-processing settings (``model.head``)."""
    i, h = cfg.model.input, cfg.model.head
    return QueryScales(i.min_size_test, i.max_size, tuple(int(s) for s in i.extra_test_sizes),
                       float(i.extra_test_max_box), h.nms_thresh, h.part_suppression, h.detections_per_image,
                       float(i.extra_test_min_box), float(h.rival_factor), float(h.rival_iou))


def _preset(name: str, overrides: list[str] | None) -> AirDet:
    return build_model(load_config(name, overrides))


def airdet_r101(overrides: list[str] | None = None) -> AirDet:
    """The paper's AirDet: ResNet-101 C4, MSRA ImageNet backbone, paper-width heads (untrained heads)."""
    return _preset("airdet_r101", overrides)


def airdet_r50(overrides: list[str] | None = None) -> AirDet:
    """AirDet on ResNet-50 C4 (untrained heads)."""
    return _preset("airdet_r50", overrides)


def airdet_r101_release(overrides: list[str] | None = None) -> AirDet:
    """airdet_r101 computing what the authors' release computes (BGR MSRA backbone, ``release_numerics``), for
    weights converted with ``airdet convert release``."""
    return _preset("airdet_r101_release", overrides)


def arpn_r101(overrides: list[str] | None = None) -> AirDet:
    """The A-RPN baseline: airdet_r101 with SCS, GLR and PRE off (untrained heads)."""
    return _preset("arpn_r101", overrides)


def airdet_lite0(overrides: list[str] | None = None) -> AirDet:
    """AirDet on EfficientNet-Lite0 with narrow heads, for CPUs (untrained; ``Detector.from_pretrained`` loads the
    trained one in ``SHIPPED_WEIGHTS``)."""
    return _preset("airdet_lite0", overrides)


def arpn_lite0(overrides: list[str] | None = None) -> AirDet:
    """The A-RPN baseline at the Lite0 layout (untrained heads)."""
    return _preset("arpn_lite0", overrides)


MODEL_REGISTRY = {f.__name__: f for f in (airdet_r101, airdet_r101_release, airdet_r50, arpn_r101, airdet_lite0,
                                           arpn_lite0)}
