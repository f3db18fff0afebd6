"""A feature cache for heads-only training on the synthetic benchmark: the frozen backbone's features of a fixed
pool of rendered base-class query scenes and support shots, stored as fp16 memory maps, so that a training step
runs only the modules that learn (SCS, RPN, res5, GLR, the relation head with PRE).

With the backbone frozen up to res4 (``model.backbone.frozen_stages: 4``) a live step spends ~1.2 s rendering and
~0.9 s in backbone forwards that never change the weights; the cache pays them once. What a step sees then:

- a query: one cached scene (its res2/res3/res4 maps at the scene's training scale, its boxes, the classes in it);
- its positive class and ``ways - 1`` cached classes absent from the scene, each with K of the class's cached shots
  drawn at random (per shot: its RPN kernel per level and its crop's res4 map, from which res5 and GLR train).

So a scene is reused with new supports and new negatives at every draw. With the backbone frozen up to res3 only
(``frozen_stages: 3``, the cache's ``top`` level res3) res4 trains too: the cache then holds res2/res3 of the
scenes and the crops' res3 maps, and a step runs res4 on them (``EpisodeModel``), so features adapted to matching
cost one stage's forward and backward instead of the whole backbone's. Optionally the cache also holds
object-free scenes (``empty_scenes``: a background crop with 0-3 unannotated objects, none of them the episode's
classes): their episodes have every branch negative, so the heads learn to stay quiet on what a robot sees between
objects, the views where a detector's false alarms come from. What it gives up against live rendering:
new scenes at every draw, flip augmentation and a per-draw training scale (shards cycle through
``model.input.min_size_train`` instead), and the features are rounded to fp16.

Layout: ``ROOT/<spec hash>/manifest.json`` plus one folder per shard (``scenes_0003/``, ``shots_0001/``,
``empty_0000/``). The spec (benchmark files' SHA-256, backbone weights' SHA-256, sizes, seed) names the folder, so
a changed backbone or benchmark never reuses stale features. Shards are built in parallel, written under temporary
names and renamed, and listed in the manifest with each file's SHA-256 as they finish: an interrupted build resumes,
and a reused cache is checked file by file against its manifest. The number of object-free scenes is left out of
the folder's name: empty shard ``i`` is the same whatever the count, so a cache grows more of them in place instead
of being rebuilt.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..images import atomic_write_bytes, file_sha256
from ..model.scs import shot_kernels
from ..model.backbones.base import Backbone
from ..model.transform import ImageTransform, to_unit_float

CACHE_VERSION = 1
LEVELS = ("res2", "res3", "res4")  # the levels a cache with top level res4 holds (SCS's inputs)
# random-stream tags: scenes, shots, the cached classes and object-free scenes never share a stream
SCENE_TAG, SHOT_TAG, CLASS_TAG, EMPTY_TAG = 7, 11, 13, 17


class CacheError(RuntimeError):
    """A feature cache that cannot be used (a file that does not match its manifest, a backbone that is not frozen)."""


@dataclass(frozen=True)
class CacheSpec:
    """Everything the cached features depend on; its hash names the cache folder."""

    bench_sha256: str  # of the benchmark's splits.json (+ val_splits.json, photo_base.json)
    backbone: str
    backbone_sha256: str  # of the frozen stages' weights (stem to the top level)
    pixel_mean: tuple[float, ...]
    pixel_std: tuple[float, ...]
    scenes: int
    scene_shard: int
    classes: int
    class_shard: int
    shots_per_class: int
    min_sizes: tuple[int, ...]
    max_size: int
    support_size: int
    support_context: int
    support_pooler_size: int
    seed: int
    version: int = CACHE_VERSION
    empty_scenes: int = 0  # object-free scenes (not part of the key: see the module's docstring)
    top: str = "res4"  # the deepest level cached; the stages above it train
    near_fraction: float = 0.0  # data.near_fraction: the share of scene objects drawn near and cut by the frame
    near_support_fraction: float = 0.0  # data.near_support_fraction: of support shots drawn near

    def base(self) -> dict:
        """The fields that name the folder: everything but ``empty_scenes``, and the later fields where they hold
        their defaults (``top`` res4, no near objects), so the caches built before them keep their names."""
        fields = dataclasses.asdict(self)
        fields.pop("empty_scenes")
        if fields["top"] == "res4":
            fields.pop("top")
        for k in ("near_fraction", "near_support_fraction"):
            if not fields[k]:
                fields.pop(k)
        return fields

    def levels(self) -> tuple[str, ...]:
        """The query levels cached (and the levels whose shot kernels are cached)."""
        return LEVELS[: LEVELS.index(self.top) + 1]

    def key(self) -> str:
        return hashlib.sha256(json.dumps(self.base(), sort_keys=True).encode()).hexdigest()[:16]

    def scene_shards(self) -> list[str]:
        return [f"scenes_{i:04d}" for i in range(math.ceil(self.scenes / self.scene_shard))]

    def shot_shards(self) -> list[str]:
        return [f"shots_{i:04d}" for i in range(math.ceil(self.classes / self.class_shard))]

    def empty_shards(self) -> list[str]:
        """Shards of ``scene_shard`` object-free scenes each, always full (so a larger count reuses them)."""
        return [f"empty_{i:04d}" for i in range(math.ceil(self.empty_scenes / self.scene_shard))]


# Fields of the split files that record how a build went, not what it holds: two builds of the same benchmark
# differ in them, and a cache keyed on them would be rebuilt for identical data on every new machine.
VOLATILE_SPLIT_FIELDS = ("build_seconds",)


def bench_sha256(bench_dir: str | Path) -> str:
    """SHA-256 over the content of the benchmark's splits.json, val_splits.json and photo_base.json (canonical JSON,
    without the build-time fields), so a rebuild of the same benchmark keys the same cache."""
    h = hashlib.sha256()
    for name in ("splits.json", "val_splits.json", "photo_base.json"):
        p = Path(bench_dir) / name
        if p.is_file():
            content = json.loads(p.read_text())
            for field in VOLATILE_SPLIT_FIELDS:
                content.pop(field, None)
            digest = hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()
            h.update(name.encode() + digest.encode())
    return h.hexdigest()


def frozen_weights_sha256(backbone: Backbone, top: str = "res4") -> str:
    """SHA-256 over the stem..``top`` parameters and buffers (names, shapes and float32 bytes)."""
    h = hashlib.sha256()
    stages = ("stem", "res2", "res3", "res4")
    for stage in stages[: stages.index(top) + 1]:
        for name, t in getattr(backbone, stage).state_dict().items():
            h.update(f"{stage}.{name}{tuple(t.shape)}".encode())
            h.update(t.detach().to(torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()


def cached_classes(spec: CacheSpec, num_assets: int, always: Sequence[int] = ()) -> np.ndarray:
    """Indices (into the benchmark's trainable base classes) of the classes the cache holds shots of: ``always``
    (the photographic base classes: few, and the domain a random draw would all but miss), then a random draw."""
    if spec.classes > num_assets:
        raise CacheError(f"the cache asks for {spec.classes} classes; the benchmark has {num_assets} to train on")
    if len(always) > spec.classes:
        raise CacheError(f"the cache asks for {spec.classes} classes, fewer than the {len(always)} photographic base "
                         f"classes it must hold; raise data.cache_classes")
    kept = set(int(c) for c in always)
    draw = [int(c) for c in np.random.default_rng([spec.seed, CLASS_TAG]).permutation(num_assets) if c not in kept]
    return np.sort(np.array(sorted(kept) + draw[: spec.classes - len(kept)], dtype=np.int64))


# ----------------------------------------------------------------------------------------------------------- build
_WORKER: dict = {}


def _init_worker(bench_dir: str, spec: CacheSpec, backbone_file: str, backbone_name: str) -> None:
    torch.set_num_threads(1)  # one core per worker: the workers are the parallelism
    import warnings

    from ..synth.synthetic import SyntheticEpisodes
    from ..build import build_backbone

    with warnings.catch_warnings():  # the weights are loaded just below
        warnings.simplefilter("ignore", UserWarning)
        backbone = build_backbone(backbone_name, None, 5)
    backbone.load_state_dict(torch.load(backbone_file, weights_only=True))
    backbone.eval()
    episodes = SyntheticEpisodes(bench_dir, 1, 2, spec.support_size, spec.support_context, spec.seed)
    _WORKER.update(backbone=backbone, episodes=episodes, spec=spec,
                   classes=cached_classes(spec, len(episodes.assets), episodes.photo_classes))


def _save_arrays(folder: Path, arrays: dict[str, np.ndarray], meta: dict) -> dict[str, str]:
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, arr in arrays.items():
        np.save(tmp / f"{name}.npy", arr)
    (tmp / "meta.json").write_text(json.dumps(meta))
    files = {p.name: file_sha256(p) for p in sorted(tmp.iterdir())}
    shutil.rmtree(folder, ignore_errors=True)
    os.replace(tmp, folder)
    return files


def render_cache_scene(episodes, classes: np.ndarray, spec: CacheSpec, i: int) -> tuple[np.ndarray, dict]:
    """Query scene ``i`` of the cache: (scene [H, W, 3] uint8, its record: positive class, classes present, boxes).

    Like ``SyntheticEpisodes.query_scene``: 1-2 instances of the positive class and 0-3 unannotated distractors;
    the positive classes cycle through the cached classes so each has the same number of scenes.
    """
    from ..synth.scenes import compose

    rng = np.random.default_rng([spec.seed, SCENE_TAG, i])
    positive = int(classes[i % len(classes)])
    distractors = [int(c) for c in rng.permutation(len(episodes.assets))[:4] if c != positive]
    distractors = distractors[: int(rng.integers(0, 4))]
    objs = [(episodes.assets[positive], 1) for _ in range(int(rng.integers(1, 3)))]
    objs += [(episodes.assets[c], -1) for c in distractors]
    objs = [objs[j] for j in rng.permutation(len(objs))]
    scene, placed = compose(rng, objs, episodes.backgrounds, *episodes.scene_size, near_prob=spec.near_fraction)
    boxes = [[float(v) for v in o.box_xyxy] for o in placed if o.label == 1 and o.visible >= 0.3]
    # every object's box, the distractors' too: what a class-agnostic proposal network learns objectness from
    objects = [[float(v) for v in o.box_xyxy] for o in placed if o.visible >= 0.3]
    return scene, {"scene": i, "positive": positive, "present": sorted({positive, *distractors}), "boxes": boxes,
                   "objects": objects}


def render_cache_shot(episodes, spec: CacheSpec, cls: int, j: int) -> tuple[Tensor, Tensor]:
    """Support shot ``j`` of class ``cls``: (crop [3, S, S] uint8, box [4] in crop pixels), rendered as
    ``SyntheticEpisodes.render_supports`` does, from its own random stream."""
    from ..synth.scenes import compose
    from ..images import support_tensors

    rng = np.random.default_rng([spec.seed, SHOT_TAG, int(cls), j])
    scene, placed = compose(rng, [(episodes.assets[int(cls)], 0)], episodes.backgrounds, *episodes.scene_size,
                            size_range=(48, 0.6), occluder_prob=0.0, near_prob=spec.near_support_fraction, cut=False)
    crop, box = support_tensors([(scene, placed[0].box_xyxy)], spec.support_size, spec.support_context)
    return crop[0], box[0]


def render_cache_empty_scene(episodes, spec: CacheSpec, i: int) -> tuple[np.ndarray, dict]:
    """Object-free scene ``i``: (scene [H, W, 3] uint8, its record: no positive class, the classes present, no
    boxes). A background crop with 0-3 unannotated objects of random base classes (a quarter hold nothing at all);
    an episode on it draws all its classes from those absent."""
    from ..synth.scenes import compose

    rng = np.random.default_rng([spec.seed, EMPTY_TAG, i])
    present = [int(c) for c in rng.permutation(len(episodes.assets))[: int(rng.integers(0, 4))]]
    scene, placed = compose(rng, [(episodes.assets[c], -1) for c in present], episodes.backgrounds,
                            *episodes.scene_size, near_prob=spec.near_fraction)
    objects = [[float(v) for v in o.box_xyxy] for o in placed if o.visible >= 0.3]
    return scene, {"scene": i, "positive": None, "present": sorted(present), "boxes": [], "objects": objects}


def scene_transform(spec: CacheSpec, shard: int) -> ImageTransform:
    """The resize + normalisation of a scene shard: its training scale is ``min_sizes[shard % len(min_sizes)]``."""
    min_size = spec.min_sizes[shard % len(spec.min_sizes)]
    return ImageTransform(spec.pixel_mean, spec.pixel_std, (min_size,), min_size, spec.max_size).eval()


def _build_scene_shard(index: int, folder: str, empty: bool = False) -> tuple[str, dict[str, str], int]:
    spec, episodes, backbone, classes = (_WORKER[k] for k in ("spec", "episodes", "backbone", "classes"))
    transform = scene_transform(spec, index)
    first = index * spec.scene_shard
    feats: dict[str, list[np.ndarray]] = {lv: [] for lv in spec.levels()}
    records = []
    last = first + spec.scene_shard if empty else min(first + spec.scene_shard, spec.scenes)
    for i in range(first, last):
        scene, rec = (render_cache_empty_scene(episodes, spec, i) if empty
                      else render_cache_scene(episodes, classes, spec, i))
        with torch.no_grad():
            batch, sizes, scales = transform([to_unit_float(torch.from_numpy(scene).permute(2, 0, 1))])
            out = backbone(batch)
        for lv in spec.levels():
            feats[lv].append(out[lv][0].to(torch.float16).numpy())
        records.append({**rec, "image_size": sizes[0].tolist(), "box_scale": scales[0].tolist()})
    files = _save_arrays(Path(folder), {lv: np.stack(v) for lv, v in feats.items()},
                         {"min_size": transform.min_size_test, "records": records})
    return Path(folder).name, files, len(records)


def _build_empty_shard(index: int, folder: str) -> tuple[str, dict[str, str], int]:
    return _build_scene_shard(index, folder, empty=True)


def _build_shot_shard(index: int, folder: str) -> tuple[str, dict[str, str], int]:
    spec, episodes, backbone, classes = (_WORKER[k] for k in ("spec", "episodes", "backbone", "classes"))
    first = index * spec.class_shard
    block = classes[first: first + spec.class_shard]
    s = spec.shots_per_class
    crops, boxes = zip(*(render_cache_shot(episodes, spec, int(c), j) for c in block for j in range(s)))
    norm = ImageTransform(spec.pixel_mean, spec.pixel_std, (1,), 1, 1)
    levels = spec.levels()
    kernels, maps = {lv: [] for lv in levels}, []
    box_t = torch.stack(boxes)
    with torch.no_grad():
        for start in range(0, len(crops), 8):  # 8 crops a pass bounds the worker's memory
            x = norm.normalize(to_unit_float(torch.stack(crops[start: start + 8])))
            out = backbone(x)
            k = shot_kernels(out, box_t[start: start + 8][None], levels, spec.support_pooler_size)
            for lv in levels:
                kernels[lv].append(k[lv][0])
            maps.append(out[spec.top].to(torch.float16))  # what res5 (and, on res3, res4 first) runs on
    arrays = {f"kernel_{lv}": torch.cat(v).reshape(len(block), s, -1).numpy() for lv, v in kernels.items()}
    arrays[spec.top] = torch.cat(maps).numpy()
    arrays["boxes"] = box_t.reshape(len(block), s, 4).numpy()
    files = _save_arrays(Path(folder), arrays, {"classes": [int(c) for c in block]})
    return Path(folder).name, files, len(block)


def _verified_shards(root: Path, spec: CacheSpec) -> dict[str, dict]:
    """The manifest's shards whose every file exists with its recorded SHA-256 (the rest are rebuilt)."""
    path = root / "manifest.json"
    if not path.is_file():
        return {}
    manifest = json.loads(path.read_text())
    try:  # the fields that name the folder, as ``base`` gives them (a manifest from before a field lacks it)
        theirs = CacheSpec(**{k: tuple(v) if isinstance(v, list) else v
                              for k, v in manifest.get("spec", {}).items()}).base()
    except TypeError as e:
        raise CacheError(f"{path}: its spec is not this version's ({e}); delete {root} to rebuild it") from e
    if json.loads(json.dumps(theirs)) != json.loads(json.dumps(spec.base())):
        raise CacheError(f"{path}: its spec differs from the requested one; delete {root} to rebuild it")
    good = {}
    for name, entry in manifest.get("shards", {}).items():
        if all((root / name / f).is_file() and file_sha256(root / name / f) == sha
               for f, sha in entry["files"].items()):
            good[name] = entry
    return good


def _write_manifest(root: Path, spec: CacheSpec, shards: dict[str, dict], build_s: float) -> None:
    size = sum(p.stat().st_size for name in shards for p in (root / name).iterdir())
    manifest = {"version": CACHE_VERSION, "spec": dataclasses.asdict(spec), "shards": dict(sorted(shards.items())),
                "complete": all(n in shards for n in spec.scene_shards() + spec.shot_shards() + spec.empty_shards()),
                "bytes": size, "build_s": build_s}
    atomic_write_bytes(root / "manifest.json", json.dumps(manifest, indent=1).encode())


def ensure_cache(root: str | Path, bench_dir: str | Path, backbone: Backbone, backbone_name: str, spec: CacheSpec,
                 workers: int = 2, progress: bool = True) -> Path:
    """Build (or finish building) the cache of ``spec`` under ``root`` and return its folder; a complete, verified
    cache is reused as it is.

    Raises:
        CacheError: a manifest of another spec in the spec's folder (should not happen: the folder is its hash).
    """
    folder = Path(root).expanduser() / spec.key()
    folder.mkdir(parents=True, exist_ok=True)
    with build_lock(folder, progress):
        return _build(folder, bench_dir, backbone, backbone_name, spec, workers, progress)


@contextmanager
def build_lock(folder: Path, progress: bool = True) -> Iterator[None]:
    """Hold ``folder/.build.lock`` exclusively: two trainings started side by side on one new cache would otherwise
    both build every shard. The second waits here, then finds the shards verified and builds nothing. (An advisory
    ``flock``, released by the kernel when its holder dies; where ``fcntl`` is missing, no lock.)"""
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    with open(folder / ".build.lock", "a+b") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if progress:
                print(f"feature cache {folder.name}: another process is building it; waiting", flush=True)
            fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _build(folder: Path, bench_dir: str | Path, backbone: Backbone, backbone_name: str, spec: CacheSpec,
           workers: int, progress: bool) -> Path:
    shards = _verified_shards(folder, spec)
    todo = [(_build_scene_shard, i, n) for i, n in enumerate(spec.scene_shards()) if n not in shards]
    todo += [(_build_shot_shard, i, n) for i, n in enumerate(spec.shot_shards()) if n not in shards]
    todo += [(_build_empty_shard, i, n) for i, n in enumerate(spec.empty_shards()) if n not in shards]
    if not todo:
        return folder
    prior = json.loads((folder / "manifest.json").read_text()).get("build_s", 0.0) if shards else 0.0
    backbone_file = folder / f".backbone.{os.getpid()}.pt"
    torch.save({k: v.detach().cpu() for k, v in backbone.state_dict().items()}, backbone_file)
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=f"feature cache {folder.name}", unit="shard", dynamic_ncols=True)
    try:
        import multiprocessing as mp

        with ProcessPoolExecutor(max(1, workers), mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                 initargs=(str(bench_dir), spec, str(backbone_file), backbone_name)) as pool:
            futures = [pool.submit(fn, i, str(folder / name)) for fn, i, name in todo]
            for fut in as_completed(futures):
                name, files, count = fut.result()
                shards[name] = {"files": files, "count": count}
                _write_manifest(folder, spec, shards, prior + time.perf_counter() - t0)
                if bar is not None:
                    bar.update(1)
    finally:
        backbone_file.unlink(missing_ok=True)
        if bar is not None:
            bar.close()
    return folder


def cache_spec(cfg, backbone: Backbone) -> CacheSpec:
    """The spec of a training config's cache (``data.cache_*``) for the model's frozen backbone."""
    m, d = cfg.model, cfg.data
    if m.backbone.frozen_stages < 3:
        raise CacheError(f"data.feature_cache needs a backbone frozen up to res3 or res4 (model.backbone."
                         f"frozen_stages: 3 or 4), got frozen_stages={m.backbone.frozen_stages}: cached features "
                         "would go stale as it trains")
    top = "res4" if m.backbone.frozen_stages >= 4 else "res3"
    if m.backbone.pixel_order != "rgb" or m.backbone.pixel_mean or m.backbone.pixel_std:
        raise CacheError("data.feature_cache uses the backbone's own RGB pixel statistics; unset "
                         "model.backbone.pixel_order/pixel_mean/pixel_std or train without the cache")
    if not d.synthetic:
        raise CacheError("data.feature_cache works on a synthetic benchmark (data.synthetic); COCO-format training "
                         "reads its images as they are")
    return CacheSpec(bench_sha256(d.synthetic), m.backbone.name, frozen_weights_sha256(backbone, top),
                     tuple(backbone.pixel_mean), tuple(backbone.pixel_std), d.cache_scenes, d.cache_scene_shard,
                     d.cache_classes, d.cache_class_shard, d.cache_shots, tuple(m.input.min_size_train),
                     m.input.max_size, m.input.support_size, m.input.support_context, m.head.support_pooler_size,
                     d.cache_seed, empty_scenes=d.cache_empty_scenes, top=top, near_fraction=d.near_fraction,
                     near_support_fraction=d.near_support_fraction)


# -------------------------------------------------------------------------------------------------------- episodes
