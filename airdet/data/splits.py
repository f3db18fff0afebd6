"""Named class splits of the paper's protocols."""
from __future__ import annotations

from .dataset import DatasetError, DetectionDataset
from .lvis import normalise_name

# COCO category ids of the 20 PASCAL VOC classes: the novel set of the COCO protocol (the other 60 are base).
COCO_NOVEL_IDS = (1, 2, 3, 4, 5, 6, 7, 9, 16, 17, 18, 19, 20, 21, 44, 62, 63, 64, 67, 72)

# The paper's four LVIS splits of 16 classes each (appendix, "Details about LVIS dataset"), by class name.
LVIS_SPLITS = {
    1: ("bath mat", "birthday cake", "blender", "blouse", "chandelier", "christmas tree", "grill", "mattress",
        "mousepad", "pan", "paper plate", "printer", "saddle blanket", "saucer", "stool", "tinfoil"),
    2: ("ashtray", "taxi", "duck", "guitar", "fume hood", "ottoman", "radiator", "shoulder bag", "billboard",
        "dresser", "figurine", "hair dryer", "polar bear", "pajamas", "scale", "urinal"),
    3: ("blackboard", "bullet train", "fire engine", "hairbrush", "map", "radio", "tongs", "tripod", "bridal gown",
        "doormat", "fish", "kettle", "piano", "teapot", "cover", "wallet"),
    4: ("bear", "paper towel", "pickup truck", "saddle", "ski parka", "statue", "tarp", "vest", "cistern",
        "parking meter", "pot", "saltshaker", "soccer ball", "sweatshirt", "towel", "wine bottle"),
}


def coco_split(dataset: DetectionDataset, part: str) -> list[int]:
    """Category ids of the COCO protocol's "base" (60) or "novel" (20) classes present in ``dataset``."""
    if part not in ("base", "novel"):
        raise ValueError(f"COCO split part must be 'base' or 'novel', got {part!r}")
    novel = [c for c in COCO_NOVEL_IDS if c in dataset.categories]
    if part == "novel":
        return novel
    return sorted(c for c in dataset.categories if c not in COCO_NOVEL_IDS)


def lvis_split(synonyms: dict[int, list[str]], split: int) -> list[int]:
    """Category ids of one of the paper's LVIS splits, resolving each paper name against LVIS names and synonyms.

    Raises:
        DatasetError: a paper name that matches no category, or more than one.
    """
    if split not in LVIS_SPLITS:
        raise ValueError(f"LVIS split must be one of {sorted(LVIS_SPLITS)}, got {split!r}")
    ids, unresolved = [], []
    for name in LVIS_SPLITS[split]:
        key = normalise_name(name)
        hits = [c for c, names in synonyms.items() if key in names]
        if len(hits) == 1:
            ids.append(hits[0])
        else:
            unresolved.append(f"{name} ({'no match' if not hits else f'{len(hits)} matches'})")
    if unresolved:
        raise DatasetError(f"LVIS split {split}: cannot resolve {', '.join(unresolved)}")
    return ids
