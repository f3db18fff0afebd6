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
from .defaults import (DETECTIONS_PER_IMAGE, EVAL_SCORE_THRESHOLD, HEAD_NMS_THRESH, RIVAL_FACTOR, RIVAL_IOU,
                       SUPPORT_CONTEXT, SUPPORT_SIZE)

PRESET_DIR = Path(__file__).parent / "presets"


def bounded(default: Any, lo: float | None, hi: float | None = None) -> Any:
    """A field whose value (each value, for a tuple) must lie in [lo, hi] (None: unbounded on that side)."""
    return field(default=default, metadata={"range": (lo, hi)})


def one_of(default: str, choices: tuple[str, ...]) -> Any:
    """A field whose value must be one of ``choices``."""
    return field(default=default, metadata={"choices": choices})


@dataclass
class BackboneConfig:
    name: str = "efficientnet_lite0"  # resnet50_c4 | resnet101_c4 | efficientnet_lite0 | _lite1 | _lite2
    weights: str | None = "imagenet"  # "imagenet", a local state-dict path, or null for random init
    frozen_stages: int = bounded(1, 0, 5)  # 0 none, 1 stem, 2 stem + res2, 3 stem + res2 + res3
    stride_in_1x1: bool = False  # ResNets: stride in the first 1x1 conv (MSRA / detectron2 weights), not the 3x3
    pixel_order: str = one_of("rgb", ("rgb", "bgr"))  # rgb | bgr (the release's MSRA ResNets read BGR)
    pixel_mean: tuple[float, ...] = ()  # in pixel_order, for inputs in [0, 1]; empty = the backbone's own
    pixel_std: tuple[float, ...] = ()


@dataclass
class InputConfig:
    min_size_train: tuple[int, ...] = bounded((440, 472, 504, 536, 568, 600), 1)
    min_size_test: int = bounded(600, 1)
    max_size: int = bounded(1000, 1)
    support_size: int = bounded(SUPPORT_SIZE, 8)  # supports are zero-padded squares of this side
    support_context: int = bounded(SUPPORT_CONTEXT, 0)  # pixels of context around the support box, on its long side
    # Further query scales at test time (airdet.query_scales): each short side runs the query again (its long-side
    # cap max_size scaled alike) and the scales' detections are merged per class. Empty: the one test scale.
    extra_test_sizes: tuple[int, ...] = bounded((), 1)
    # an extra scale's detection is kept only below max_box and at or above min_box (its side sqrt(w * h) in pixels
    # at min_size_test; 0: no bound): a larger scale is for small objects, a smaller one for those filling the frame
    extra_test_max_box: float = bounded(0.0, 0)
    extra_test_min_box: float = bounded(0.0, 0)


@dataclass
class RPNConfig:
    anchor_sizes: tuple[int, ...] = bounded((32, 64, 128, 256, 512), 1)
    aspect_ratios: tuple[float, ...] = bounded((0.5, 1.0, 2.0), 0.001, 1000.0)
    fg_iou: float = bounded(0.7, 0, 1)
    bg_iou: float = bounded(0.3, 0, 1)
    batch_size_per_image: int = bounded(256, 1)
    positive_fraction: float = bounded(0.5, 0, 1)
    pre_nms_top_n_train: int = bounded(12000, 1)
    post_nms_top_n_train: int = bounded(2000, 1)
    pre_nms_top_n_test: int = bounded(6000, 1)
    post_nms_top_n_test: int = bounded(100, 1)  # proposals per class at test time
    nms_thresh: float = bounded(0.7, 0, 1)
    anchor_offset: float = 0.0  # pixels from stride * cell index to the anchors' centre
    # A second RPN level at stride 8 (on res3, fed by SCS's cross-scale fusion) for objects too small for a
    # stride-16 cell: its anchor sizes (x aspect_ratios); empty: the paper's single stride-16 level.
    fine_anchor_sizes: tuple[int, ...] = ()
    fine_pre_nms_top_n_train: int = 1000  # the stride-8 level's own top-n before the NMS shared with stride 16
    fine_pre_nms_top_n_test: int = 500
    # of each class's post_nms_top_n_test proposals, up to this many are the stride-8 level's best (after NMS)
    # whatever their objectness against the stride-16 level's: small objects are proposed but out-ranked
    # (docs/experiments.md, 2026-12-20). 0: one ranking over both levels.
    fine_quota_test: int = bounded(0, 0)


@dataclass
class HeadConfig:
    # per_roi (C4: res5 on each ROI) | shared (res5 once per image)
    roi_pooling: str = one_of("per_roi", ("per_roi", "shared"))
    # With shared pooling, ROIs whose side sqrt(w * h) in resized pixels is under this are pooled from a stride-16
    # level (FPN's P4: upsampled res5 + a lateral 1x1 conv of res4) instead of stride-32 res5; 0: all from res5.
    fine_pooling_below: float = 0.0
    pooler_size: int = bounded(7, 1)
    support_pooler_size: int = bounded(14, 1)
    fg_iou: float = bounded(0.5, 0, 1)
    batch_size_per_image: int = bounded(128, 1)
    positive_fraction: float = bounded(0.5, 0, 1)
    max_background: int = bounded(64, 0)
    # ROIs an object-free training query (data.cache_empty_scenes) gives the classification loss (its top-scoring)
    empty_query_rois: int = bounded(1, 1)
    bbox_reg_weights: tuple[float, ...] = bounded((10.0, 10.0, 5.0, 5.0), 1e-06)
    # AirDet.detect's; Detector.detect passes SCORE_THRESHOLD
    score_threshold: float = bounded(EVAL_SCORE_THRESHOLD, 0, 1)
    nms_thresh: float = bounded(HEAD_NMS_THRESH, 0, 1)
    # After the per-class NMS: drop a box this share inside a higher-scoring box of its class (a part), and one at
    # IoU >= cross_class_nms with a higher-scoring box of another class; 0: off (the paper's post-processing).
    part_suppression: float = 0.0
    cross_class_nms: float = 0.0
    # Run time (airdet.classes.rivals): a box at IoU >= rival_iou under another class's keeps rival_factor; 1: off
    rival_factor: float = bounded(RIVAL_FACTOR, 0, 1)
    rival_iou: float = bounded(RIVAL_IOU, 0, 1)
    detections_per_image: int = bounded(DETECTIONS_PER_IMAGE, 1)
    # Inference in chunks of classes and ROIs (0: all at once): the same numbers, a peak memory flat in classes
    branch_chunk: int = 8
    roi_chunk: int = 1024
    global_hidden: int = bounded(2048, 1)
    patch_channels: int = bounded(512, 1)
    patch_out_channels: int = bounded(2048, 1)
    box_hidden: int = bounded(1024, 1)
    pre_hidden: int = bounded(2048, 1)
    glr_conv_channels: int = bounded(2048, 1)
    glr_relation_channels: int = bounded(1024, 1)
    glr_mlp_channels: int = bounded(1024, 1)


@dataclass
class SharedProposalsConfig:
    """``model.proposals: shared`` (inference): one pool of proposals per frame for all classes, pooled once, each
    box scored against the few classes a cheap filter picks (docs/design.md, "Proposals shared by all classes")."""

    quota: int = bounded(25, 0)  # each class's best proposals, which enter the frame's pool first
    # each class's proposals considered for the pool (by objectness): all, so a few classes' pool is the per-class one
    candidates: int = bounded(100, 1)
    pool_size: int = bounded(300, 1)  # boxes kept per frame after class-agnostic NMS, pooled once
    # class-agnostic NMS of the pool; a class whose proposal overlaps a kept box this much is one of the classes
    # that proposed it
    nms_thresh: float = bounded(0.7, 0, 1)
    # classes the relation head scores per box beyond its proposers (0: none; >= the class count: all); 2 with
    # proposer_rank 0 was the most accurate and cheapest measured (docs/experiments.md, 2026-12-18)
    filter_k: int = bounded(2, 0)
    # classes run through fusion and RPN per frame, ranked by a cheap similarity to the frame, plus one
    # class-agnostic branch (0: every class)
    rpn_classes: int = bounded(0, 0)
    # a class proposed a pooled box if one of its first proposer_rank proposals overlaps it at nms_thresh, and is
    # then scored on it too (0: no class is a proposer, the filter's k classes only)
    proposer_rank: int = bounded(0, 0)


@dataclass
class AgnosticConfig:
    """``model.proposals: agnostic``: one class-agnostic proposal network per frame on the query's own maps (its own
    copy of the fusion with a learned kernel, and its own RPN), each pooled box scored against the ``k`` classes
    its descriptor resembles most (docs/design.md, "Class-agnostic proposals")."""

    pool_size: int = bounded(300, 1)  # proposals per frame at test time, pooled once
    train_pool: int = bounded(512, 1)  # per training query: what the branches' ROI samplers draw from besides their own
    k: int = bounded(2, 1)  # classes scored per pooled box, by descriptor cosine (>= the class count: every class)
    loss_weight: float = bounded(1.0, 0)  # of its RPN losses in training (every object's box of the scene)
    # A cascade: the classes most like a pooled box (this many per frame; 0: off) also propose through their own
    guided_classes: int = bounded(0, 0)  # fusion and RPN, their first guided_proposals joining the pool
    guided_proposals: int = bounded(25, 1)


@dataclass
class ModelConfig:
    scs: bool = True  # support-guided cross-scale fusion; off = A-RPN's res4-only attention
    glr: bool = True  # global-local relation over shots; off = mean of shots
    pre: bool = True  # prototype relation embedding in the box branch; off = plain regression
    scs_fused_channels: int = bounded(0, 0)  # 0: 2 x res2 channels, as released
    # "active": GLR starts as the exact mean and PRE as the exact identity, each with a learnable path (Kaiming
    # first layer, zero last layer); "release": the release's two std-0.01 layers, which barely learn.
    module_init: str = one_of("active", ("active", "release"))
    # initial scale of the SCS term in the RPN input (the release leaves it unset)
    scs_init_scale: float = bounded(1.0, 0)
    # Normalisation in SCS, GLR and PRE: "batch" as released, whose statistics come from the few maps that share a
    # training forward (2 branches, 2 prototypes) and from running averages at inference; "group" normalises each
    # map alone, the same in training and inference (A-RPN has neither: its modules carry no normalisation).
    module_norm: str = one_of("batch", ("batch", "group"))
    # Compute what the authors' release computes where this package deliberately differs (docs/design.md): SCS's
    # bicubic downsampling, the local relation's sum, GLR's ReLU before its softmax, unrounded anchors. For
    # converted release weights (airdet convert release); the preset airdet_r101_release sets it.
    release_numerics: bool = False
    # How proposals meet classes at inference: "per_class" (the paper's: each class its own proposals, each scored
    # against it; cost linear in the class count), "shared" (one pool per frame from every class's RPN, see
    # SharedProposalsConfig) or "agnostic" (one class-agnostic RPN per frame, see AgnosticConfig).
    proposals: str = one_of("per_class", ("per_class", "shared", "agnostic"))
    shared_proposals: SharedProposalsConfig = field(default_factory=SharedProposalsConfig)
    # The class-agnostic proposal network exists (and trains) when on; a model with it runs in all three modes
    agnostic_rpn: bool = False
    agnostic: AgnosticConfig = field(default_factory=AgnosticConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    input: InputConfig = field(default_factory=InputConfig)
    rpn: RPNConfig = field(default_factory=RPNConfig)
    head: HeadConfig = field(default_factory=HeadConfig)


@dataclass
class DataConfig:
    synthetic: str = ""  # a built synthetic benchmark folder: train on its base classes, rendered on the fly
    synthetic_repeats: int = bounded(10, 1)  # records per synthetic base class (one pass of the sampler)
    # Near objects in synthetic training scenes (live and cached): the share of objects drawn near the camera, long
    # side 0.5-1.3x the frame's short side, cut by its edges (synth.scenes.compose's near_prob; 0: all whole, at most
    # 0.7x), and of support shots drawn near (whole), so queries meet supports from 0.1x to 10x their size.
    near_fraction: float = bounded(0.0, 0, 1)
    near_support_fraction: float = bounded(0.0, 0, 1)
    # Heads-only training over cached backbone features: where the cache is built once ("" = no cache)
    feature_cache: str = ""
    cache_scenes: int = bounded(1200, 1)  # query scenes in the cache
    cache_scene_shard: int = bounded(50, 1)
    cache_classes: int = bounded(600, 2)  # base classes with cached support shots
    cache_class_shard: int = bounded(50, 1)
    cache_shots: int = bounded(8, 1)  # shots cached per class (an episode draws data.shots of them)
    cache_seed: int = 0
    # Object-free scenes besides cache_scenes (every branch negative; pair with model.head.empty_query_rois)
    cache_empty_scenes: int = bounded(0, 0)
    cache_workers: int = bounded(2, 1, 64)  # processes building the cache
    train_json: str = ""  # COCO-format training annotations
    train_images: str = ""  # their image folder (default: the JSON's folder)
    base_classes: tuple[str, ...] = ()  # class names to train on; empty = all except novel_classes
    novel_classes: tuple[str, ...] = ()  # never seen in training
    coco_protocol: bool = False  # base = the 60 non-VOC COCO classes (by category id)
    min_area: float = bounded(1024.0, 0)  # base boxes under this area (32 x 32) are dropped
    shots: int = bounded(10, 1)
    ways: int = bounded(2, 1)
    num_workers: int = bounded(2, 0)
    flip: bool = True
    val_json: str = ""  # optional periodic evaluation set (novel classes of it)
    val_images: str = ""
    val_classes: tuple[str, ...] = ()
    val_shots: int = bounded(3, 1)
    val_groups: int = bounded(1, 1)
    val_max_images: int = bounded(50, 0)


@dataclass
class TrainConfig:
    output_dir: str = "outputs/train"
    device: str = "auto"  # auto = cuda if available
    seed: int = 0  # the modules' initial weights (and, unless data_seed is set, everything else random)
    # The episode stream's own seed (None: train.seed): runs differing only here share initial weights
    data_seed: int | None = None
    batch_size: int = bounded(8, 1)  # queries per iteration, over all ranks
    max_iter: int = bounded(80000, 1)
    optimizer: str = one_of("sgd", ("sgd", "adamw"))  # sgd (as released) | adamw
    lr: float = bounded(0.004, 0)
    head_lr_mult: float = bounded(2.0, 0)  # the head group (train.head_modules), as released
    # Top-level modules in the head group (the release: the relation head and PRE; others learn at the backbone's rate)
    head_modules: tuple[str, ...] = ("roi_heads",)
    # Top-level modules that train at all (empty: all); the others stay as they were, BatchNorm statistics too
    trainable_modules: tuple[str, ...] = ()
    early_backbone_lr_mult: float = bounded(0.5, 0)  # res2 and res3, as released
    momentum: float = bounded(0.9, 0, 1)  # SGD momentum; AdamW's beta1
    adam_beta2: float = bounded(0.999, 0, 1)
    weight_decay: float = bounded(1e-4, 0)
    warmup_iters: int = bounded(1000, 0)
    warmup_factor: float = bounded(0.1, 0, 1)
    steps: tuple[int, ...] = bounded((60000, 80000), 1)
    # If set, the steps are these fractions of max_iter instead (a schedule that scales with the run's length).
    step_fractions: tuple[float, ...] = bounded((), 0, 1)
    gamma: float = bounded(0.1, 0)
    clip_grad_norm: float = bounded(0.0, 0)  # 0 = off
    amp: bool = True  # mixed precision, CUDA only
    checkpoint_period: int = bounded(5000, 1)
    keep_last: int = bounded(3, 1)
    log_period: int = bounded(20, 1)  # losses are averaged over the period
    # False: res5 on the support crops without its gradient (feature caches; most of a cached CPU step otherwise)
    support_res5_grad: bool = True
    # Parameter-name prefixes the initial weights (--init-weights) may lack: modules this config adds (e.g. the
    # small-object levels), started from this run's seed; every other parameter must be there with its shape.
    init_new_modules: tuple[str, ...] = ()
    # L2-SP: each step pulls the trained backbone towards its ImageNet weights by lr x this x (w - w_imagenet), in
    # place of weight decay, so a stage trained on few base classes stays near its start features. 0: off.
    backbone_anchor_decay: float = bounded(0.0, 0)
    health: bool = True  # log per-module health at each log period (gradient / weight ratios, GLR, SCS, PRE)
    eval_period: int = bounded(0, 0)  # 0 = no periodic evaluation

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
def _check_range(full: str, value: Any, spec: dataclasses.Field) -> None:
    choices = spec.metadata.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{full}: expected one of {', '.join(choices)}, got {value!r}")
    if "range" not in spec.metadata:
        return
    lo, hi = spec.metadata["range"]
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
    specs = {f.name: f for f in dataclasses.fields(obj)}
    names = list(specs)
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
            _check_range(full, value, specs[key])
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
