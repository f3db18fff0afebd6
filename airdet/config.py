"""One config schema (nested dataclasses); YAML files and dotted ``key=value`` overrides only change its values.

    cfg = load_config("airdet_lite0", ["model.rpn.nms_thresh=0.6"])   # a preset name or a YAML path

An unknown key is an error that names the nearest valid key.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import yaml
from .defaults import EVAL_SCORE_THRESHOLD

PRESET_DIR = Path(__file__).parent / "presets"


@dataclass
class BackboneConfig:
    name: str = "efficientnet_lite0"  # resnet50_c4 | resnet101_c4 | efficientnet_lite0 | _lite1 | _lite2
    weights: str | None = "imagenet"  # "imagenet", a local state-dict path, or null for random init
    frozen_stages: int = 1  # 0 none, 1 stem, 2 stem + res2, 3 stem + res2 + res3
    stride_in_1x1: bool = False  # ResNets: stride in the first 1x1 conv (MSRA / detectron2 weights), not the 3x3
    pixel_order: str = "rgb"  # rgb | bgr (the release's MSRA ResNets read BGR)
    pixel_mean: tuple[float, ...] = ()  # in pixel_order, for inputs in [0, 1]; empty = the backbone's own
    pixel_std: tuple[float, ...] = ()


@dataclass
class InputConfig:
    min_size_train: tuple[int, ...] = (440, 472, 504, 536, 568, 600)
    min_size_test: int = 600
    max_size: int = 1000
    support_size: int = 320  # supports are zero-padded squares of this side
    support_context: int = 16  # pixels of context around the support box, on its long side
    # Further query scales at test time (airdet.query_scales): each short side runs the query again (its long-side
    # cap max_size scaled alike) and the scales' detections are merged per class. Empty: the one test scale.
    extra_test_sizes: tuple[int, ...] = ()
    # an extra scale's detection is kept only below this side sqrt(w * h), in pixels at min_size_test: the larger
    # scale is there for small objects and loses large ones (docs/results.md); 0: all of them
    extra_test_max_box: float = 0.0


@dataclass
class RPNConfig:
    anchor_sizes: tuple[int, ...] = (32, 64, 128, 256, 512)
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    fg_iou: float = 0.7
    bg_iou: float = 0.3
    batch_size_per_image: int = 256
    positive_fraction: float = 0.5
    pre_nms_top_n_train: int = 12000
    post_nms_top_n_train: int = 2000
    pre_nms_top_n_test: int = 6000
    post_nms_top_n_test: int = 100  # proposals per class at test time
    nms_thresh: float = 0.7
    anchor_offset: float = 0.0  # pixels from stride * cell index to the anchors' centre
    # A second RPN level at stride 8 (on res3, fed by SCS's cross-scale fusion) for objects too small for a
    # stride-16 cell: its anchor sizes (x aspect_ratios); empty: the paper's single stride-16 level.
    fine_anchor_sizes: tuple[int, ...] = ()
    fine_pre_nms_top_n_train: int = 1000  # the stride-8 level's own top-n before the NMS shared with stride 16
    fine_pre_nms_top_n_test: int = 500
    # of each class's post_nms_top_n_test proposals, up to this many are the stride-8 level's best (after NMS)
    # whatever their objectness against the stride-16 level's: small objects are proposed but out-ranked
    # (docs/experiments.md, 2026-12-20). 0: one ranking over both levels.
    fine_quota_test: int = 0


@dataclass
class HeadConfig:
    roi_pooling: str = "per_roi"  # per_roi (C4: res5 on each ROI) | shared (res5 once per image)
    # With shared pooling, ROIs whose side sqrt(w * h) in resized pixels is under this are pooled from a stride-16
    # level (FPN's P4: upsampled res5 + a lateral 1x1 conv of res4) instead of stride-32 res5; 0: all from res5.
    fine_pooling_below: float = 0.0
    pooler_size: int = 7
    support_pooler_size: int = 14
    fg_iou: float = 0.5
    batch_size_per_image: int = 128
    positive_fraction: float = 0.5
    max_background: int = 64
    # ROIs an object-free training query (no episode class in it: data.cache_empty_scenes) gives to the
    # classification loss, its top-scoring ones; 1 treats it as a query with one foreground ROI.
    empty_query_rois: int = 1
    bbox_reg_weights: tuple[float, ...] = (10.0, 10.0, 5.0, 5.0)
    score_threshold: float = EVAL_SCORE_THRESHOLD  # AirDet.detect's; Detector.detect passes SCORE_THRESHOLD
    nms_thresh: float = 0.5
    # After the per-class NMS (RelationROIHeads): drop a box with at least this share of its area inside a
    # higher-scoring box of its class (parts of an object), and one at IoU >= cross_class_nms with a higher-scoring
    # box of another class (one region, several classes claiming it); 0: off (the paper's post-processing).
    part_suppression: float = 0.0
    cross_class_nms: float = 0.0
    detections_per_image: int = 100
    # Inference works through the classes and ROIs in chunks of these sizes (0: all at once). The same numbers
    # (every step is per branch or per ROI); peak memory then stops growing with the class count.
    branch_chunk: int = 8
    roi_chunk: int = 1024
    global_hidden: int = 2048
    patch_channels: int = 512
    patch_out_channels: int = 2048
    box_hidden: int = 1024
    pre_hidden: int = 2048
    glr_conv_channels: int = 2048
    glr_relation_channels: int = 1024
    glr_mlp_channels: int = 1024


@dataclass
class SharedProposalsConfig:
    """``model.proposals: shared`` (inference): one pool of proposals per frame for all classes, pooled once, each
    box scored against the few classes a cheap filter picks (docs/design.md, "Proposals shared by all classes")."""

    quota: int = 25  # each class's best proposals, which enter the frame's pool first
    candidates: int = 100  # each class's proposals considered for the pool at all (by objectness): all of them, so
    # that with few classes the pool holds what the per-class path would score
    pool_size: int = 300  # boxes kept per frame after class-agnostic NMS, pooled once
    nms_thresh: float = 0.7  # class-agnostic NMS of the pool; a class whose proposal overlaps a kept box this much
    # is one of the classes that proposed it
    filter_k: int = 2  # classes the relation head scores per box beyond the ones that proposed it (0: none; a value
    # at or over the class count: every class). 2 with proposer_rank 0 was the most accurate and cheapest measured
    # (docs/experiments.md, 2026-12-18)
    rpn_classes: int = 0  # classes run through fusion and RPN per frame, ranked by a cheap similarity to the frame,
    # plus one class-agnostic branch (0: every class)
    proposer_rank: int = 0  # a class proposed a pooled box if one of its first proposer_rank proposals overlaps it
    # at nms_thresh, and is then scored on it too (0: no class is a proposer, the filter's k classes only)


@dataclass
class ModelConfig:
    scs: bool = True  # support-guided cross-scale fusion; off = A-RPN's res4-only attention
    glr: bool = True  # global-local relation over shots; off = mean of shots
    pre: bool = True  # prototype relation embedding in the box branch; off = plain regression
    scs_fused_channels: int = 0  # 0: 2 x res2 channels, as released
    # "active": GLR starts as the exact mean and PRE as the exact identity, each with a learnable path (Kaiming
    # first layer, zero last layer); "release": the release's two std-0.01 layers, which barely learn.
    module_init: str = "active"
    scs_init_scale: float = 1.0  # initial scale of the SCS term in the RPN input (the release leaves it unset)
    # Normalisation in SCS, GLR and PRE: "batch" as released, whose statistics come from the few maps that share a
    # training forward (2 branches, 2 prototypes) and from running averages at inference; "group" normalises each
    # map alone, the same in training and inference (A-RPN has neither: its modules carry no normalisation).
    module_norm: str = "batch"
    # Compute what the authors' release computes where this package deliberately differs (docs/design.md): SCS's
    # bicubic downsampling, the local relation's sum, GLR's ReLU before its softmax, unrounded anchors. For
    # converted release weights (airdet convert release); the preset airdet_r101_release sets it.
    release_numerics: bool = False
    # How proposals meet classes at inference: "per_class" (the paper's: each class its own proposals, each scored
    # against it; cost linear in the class count) or "shared" (one pool per frame, see SharedProposalsConfig).
    proposals: str = "per_class"
    shared_proposals: SharedProposalsConfig = field(default_factory=SharedProposalsConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    input: InputConfig = field(default_factory=InputConfig)
    rpn: RPNConfig = field(default_factory=RPNConfig)
    head: HeadConfig = field(default_factory=HeadConfig)


@dataclass
class DataConfig:
    synthetic: str = ""  # a built synthetic benchmark folder: train on its base classes, rendered on the fly
    synthetic_repeats: int = 10  # records per synthetic base class (one pass of the sampler)
    # Heads-only training over cached backbone features (airdet/engine/feature_cache.py): a folder under which the
    # cache of these settings is built once and reused ("" = render and run the backbone at every step).
    feature_cache: str = ""
    cache_scenes: int = 1200  # query scenes in the cache
    cache_scene_shard: int = 50
    cache_classes: int = 600  # base classes with cached support shots
    cache_class_shard: int = 50
    cache_shots: int = 8  # shots cached per class (an episode draws data.shots of them)
    cache_seed: int = 0
    # Object-free scenes in the cache besides cache_scenes (none of an episode's classes in them; every branch of
    # their episodes is negative); pair with model.head.empty_query_rois so each gives the loss more than one ROI.
    cache_empty_scenes: int = 0
    cache_workers: int = 2  # processes building the cache
    train_json: str = ""  # COCO-format training annotations
    train_images: str = ""  # their image folder (default: the JSON's folder)
    base_classes: tuple[str, ...] = ()  # class names to train on; empty = all except novel_classes
    novel_classes: tuple[str, ...] = ()  # never seen in training
    coco_protocol: bool = False  # base = the 60 non-VOC COCO classes (by category id)
    min_area: float = 1024.0  # base boxes under this area (32 x 32) are dropped
    shots: int = 10
    ways: int = 2
    num_workers: int = 2
    flip: bool = True
    val_json: str = ""  # optional periodic evaluation set (novel classes of it)
    val_images: str = ""
    val_classes: tuple[str, ...] = ()
    val_shots: int = 3
    val_groups: int = 1
    val_max_images: int = 50


@dataclass
class TrainConfig:
    output_dir: str = "outputs/train"
    device: str = "auto"  # auto = cuda if available
    seed: int = 0  # the modules' initial weights (and, unless data_seed is set, everything else random)
    # The episode stream (sampler, episodes, ROI sampling) from its own seed; None = train.seed. Two runs that differ
    # only here share initial weights, so a seed spread splits into its initialisation and data parts.
    data_seed: int | None = None
    batch_size: int = 8  # queries per iteration, over all ranks
    max_iter: int = 80000
    optimizer: str = "sgd"  # sgd (as released) | adamw
    lr: float = 0.004
    head_lr_mult: float = 2.0  # the head group (train.head_modules), as released
    # Top-level modules in the head group; the release puts only the relation head (+ PRE) there. Modules trained
    # from scratch (fusion, rpn, aggregator) learn at the backbone's rate otherwise.
    head_modules: tuple[str, ...] = ("roi_heads",)
    early_backbone_lr_mult: float = 0.5  # res2 and res3, as released
    momentum: float = 0.9  # SGD momentum; AdamW's beta1
    adam_beta2: float = 0.999
    weight_decay: float = 1e-4
    warmup_iters: int = 1000
    warmup_factor: float = 0.1
    steps: tuple[int, ...] = (60000, 80000)
    # If set, the steps are these fractions of max_iter instead (a schedule that scales with the run's length).
    step_fractions: tuple[float, ...] = ()
    gamma: float = 0.1
    clip_grad_norm: float = 0.0  # 0 = off
    amp: bool = True  # mixed precision, CUDA only
    checkpoint_period: int = 5000
    keep_last: int = 3
    log_period: int = 20  # losses are averaged over the period
    # False: res5 runs on the support crops without its gradient (feature-cache training only; res5 still learns
    # from the queries): most of a cached CPU step is the depth-wise convolutions' backward over the crops.
    support_res5_grad: bool = True
    # Parameter-name prefixes the initial weights (airdet train --init-weights) may lack: modules this config adds
    # to the checkpoint's model (e.g. the small-object levels), which start from this run's seed instead. Every
    # other parameter must be in the checkpoint with its shape.
    init_new_modules: tuple[str, ...] = ()
    # L2-SP: each step pulls the backbone's trained parameters towards their ImageNet weights by lr x this x
    # (w - w_imagenet), in place of weight decay towards zero for them, so a stage trained on few base classes
    # (res4 over a res3 feature cache) stays near the features it starts from. 0: off.
    backbone_anchor_decay: float = 0.0
    health: bool = True  # log per-module health at each log period (gradient / weight ratios, GLR, SCS, PRE)
    eval_period: int = 0  # 0 = no periodic evaluation


    @property
    def episode_seed(self) -> int:
        """The seed of everything random in training but the initial weights."""
        return self.seed if self.data_seed is None else self.data_seed


@dataclass
class AirDetConfig:
    name: str = "airdet_r101"
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


class ConfigError(ValueError):
    """A config key or value that the schema does not accept."""


def _coerce(value: Any, hint: Any, key: str) -> Any:
    origin = get_origin(hint)
    args = get_args(hint)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        return tuple(_coerce(v, args[0], key) for v in value)
    if args and type(None) in args:  # X | None
        if value is None:
            return None
        return _coerce(value, next(a for a in args if a is not type(None)), key)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true/false, got {value!r}")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads "1e-3" as a string
            try:
                return float(value)
            except ValueError:
                pass
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{key}: expected a string, got {value!r}")
    return value


# Ranges checked where the schema is defined, so every entry point (YAML, overrides, checkpoints) gets them:
# dotted key -> (low, high), closed, None = unbounded; for lists, every element.
RANGES: dict[str, tuple[float | None, float | None]] = {
    "model.backbone.frozen_stages": (0, 5),
    "data.cache_scenes": (1, None), "data.cache_scene_shard": (1, None), "data.cache_classes": (2, None),
    "data.cache_class_shard": (1, None), "data.cache_shots": (1, None), "data.cache_empty_scenes": (0, None),
    "data.cache_workers": (1, 64), "train.backbone_anchor_decay": (0, None),
    "model.scs_fused_channels": (0, None), "model.scs_init_scale": (0, None),
    "model.input.min_size_train": (1, None), "model.input.min_size_test": (1, None), "model.input.max_size": (1, None),
    "model.input.extra_test_sizes": (1, None), "model.input.extra_test_max_box": (0, None),
    "model.input.support_size": (8, None), "model.input.support_context": (0, None),
    "model.rpn.anchor_sizes": (1, None), "model.rpn.aspect_ratios": (1e-3, 1e3),
    "model.rpn.fg_iou": (0, 1), "model.rpn.bg_iou": (0, 1), "model.rpn.batch_size_per_image": (1, None),
    "model.rpn.positive_fraction": (0, 1), "model.rpn.pre_nms_top_n_train": (1, None),
    "model.rpn.post_nms_top_n_train": (1, None), "model.rpn.pre_nms_top_n_test": (1, None),
    "model.rpn.post_nms_top_n_test": (1, None), "model.rpn.fine_quota_test": (0, None), "model.rpn.nms_thresh": (0, 1),
    "model.head.pooler_size": (1, None), "model.head.support_pooler_size": (1, None), "model.head.fg_iou": (0, 1),
    "model.head.batch_size_per_image": (1, None), "model.head.positive_fraction": (0, 1),
    "model.head.max_background": (0, None), "model.head.empty_query_rois": (1, None),
    "model.head.bbox_reg_weights": (1e-6, None),
    "model.head.score_threshold": (0, 1), "model.head.nms_thresh": (0, 1), "model.head.detections_per_image": (1, None),
    "model.head.global_hidden": (1, None), "model.head.patch_channels": (1, None),
    "model.head.patch_out_channels": (1, None), "model.head.box_hidden": (1, None), "model.head.pre_hidden": (1, None),
    "model.head.glr_conv_channels": (1, None), "model.head.glr_relation_channels": (1, None),
    "model.head.glr_mlp_channels": (1, None),
    "model.shared_proposals.quota": (0, None), "model.shared_proposals.candidates": (1, None),
    "model.shared_proposals.pool_size": (1, None), "model.shared_proposals.nms_thresh": (0, 1),
    "model.shared_proposals.filter_k": (0, None), "model.shared_proposals.rpn_classes": (0, None),
    "model.shared_proposals.proposer_rank": (0, None),
    "data.synthetic_repeats": (1, None), "data.min_area": (0, None), "data.shots": (1, None), "data.ways": (1, None),
    "data.num_workers": (0, None), "data.val_shots": (1, None), "data.val_groups": (1, None),
    "data.val_max_images": (0, None),
    "train.batch_size": (1, None), "train.max_iter": (1, None), "train.lr": (0, None), "train.head_lr_mult": (0, None),
    "train.early_backbone_lr_mult": (0, None), "train.momentum": (0, 1), "train.adam_beta2": (0, 1),
    "train.weight_decay": (0, None), "train.warmup_iters": (0, None), "train.warmup_factor": (0, 1),
    "train.steps": (1, None), "train.step_fractions": (0, 1), "train.gamma": (0, None),
    "train.clip_grad_norm": (0, None), "train.checkpoint_period": (1, None), "train.keep_last": (1, None),
    "train.log_period": (1, None), "train.eval_period": (0, None),
}
CHOICES: dict[str, tuple[str, ...]] = {
    "model.module_init": ("active", "release"),
    "model.module_norm": ("batch", "group"),
    "model.backbone.pixel_order": ("rgb", "bgr"),
    "model.head.roi_pooling": ("per_roi", "shared"),
    "model.proposals": ("per_class", "shared"),
    "train.optimizer": ("sgd", "adamw"),
}


def _check_range(full: str, value: Any) -> None:
    if full in CHOICES and value not in CHOICES[full]:
        raise ConfigError(f"{full}: expected one of {', '.join(CHOICES[full])}, got {value!r}")
    if full not in RANGES:
        return
    lo, hi = RANGES[full]
    for v in value if isinstance(value, tuple) else (value,):
        if v is None:
            continue
        if v != v or (lo is not None and v < lo) or (hi is not None and v > hi):
            want = (f"in [{lo}, {hi}]" if lo is not None and hi is not None else
                    f">= {lo}" if lo is not None else f"<= {hi}")
            raise ConfigError(f"{full}: expected a value {want}, got {value!r}")


# Keys renamed since a release: old checkpoints' configs still load (old name -> new name, per section).
RENAMED_KEYS = {HeadConfig: {"score_thresh": "score_threshold"}}


def _apply(obj: Any, updates: dict, prefix: str = "") -> None:
    hints = get_type_hints(type(obj))
    names = [f.name for f in dataclasses.fields(obj)]
    renamed = RENAMED_KEYS.get(type(obj), {})
    for key, value in updates.items():
        key = renamed.get(key, key)
        full = f"{prefix}{key}"
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f"; did you mean '{prefix}{close[0]}'?" if close else f"; valid keys: {', '.join(names)}"
            raise ConfigError(f"unknown config key '{full}'{hint}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(f"{full}: expected a mapping, got {value!r}")
            _apply(current, value, prefix=f"{full}.")
        else:
            value = _coerce(value, hints[key], full)
            _check_range(full, value)
            setattr(obj, key, value)


def _dotted_to_nested(overrides: list[str]) -> dict:
    nested: dict = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        key, raw = item.split("=", 1)
        node = nested
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = yaml.safe_load(raw) if raw.strip() else None
    return nested


def apply_updates(cfg: AirDetConfig, updates: dict) -> None:
    """Apply a nested mapping of values to ``cfg`` in place, with the schema's checks (ConfigError)."""
    _apply(cfg, updates)


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def load_config(source: str | Path | dict | None = None, overrides: list[str] | None = None) -> AirDetConfig:
    """Build a config from the schema's defaults, then a preset name, YAML path or dict, then dotted overrides.

    Raises:
        ConfigError: an unknown key (with the nearest valid one) or a value of the wrong type.
        FileNotFoundError: a path or preset that does not exist.
    """
    cfg = AirDetConfig()
    data: dict = {}
    if isinstance(source, dict):
        data = dict(source)
    elif source is not None:
        path = Path(source)
        if not path.suffix and (PRESET_DIR / f"{source}.yaml").is_file():
            path = PRESET_DIR / f"{source}.yaml"
        if not path.is_file():
            raise FileNotFoundError(f"no config file or preset {str(source)!r}; presets: {', '.join(preset_names())}")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"{path} is not valid YAML: {str(e).splitlines()[0]} "
                              f"({getattr(e, 'problem_mark', '') or ''})".replace(" ()", "")) from e
        except UnicodeDecodeError as e:
            raise ConfigError(f"{path} is not a text (YAML) file") from e
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: a config must be a mapping of sections (model:, data:, train:), got a "
                              f"{type(data).__name__}")
        base = data.pop("base", None)  # a YAML may build on a preset or another file
        if base:
            cfg = load_config(base if Path(base).is_absolute() or base in preset_names() else path.parent / base)
    _apply(cfg, data)
    if overrides:
        _apply(cfg, _dotted_to_nested(overrides))
    return cfg


def config_differences(a: dict, b: dict, prefix: str = "", ignore: tuple[str, ...] = ()) -> list[str]:
    """Dotted keys whose values differ between two nested config dicts."""
    out = []
    for key in sorted(set(a) | set(b)):
        full = f"{prefix}{key}"
        if full in ignore:
            continue
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_differences(va, vb, f"{full}.", ignore)
        elif va != vb:
            out.append(full)
    return out


def config_to_dict(cfg: AirDetConfig) -> dict:
    """Plain nested dict (tuples as lists), for JSON."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))
