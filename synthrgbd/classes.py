"""Class names: the paper's 19 detection categories and the NYU-40 label set.

An object's class is a *name*. Class maps store NYU-40 ids (Gupta et al. CVPR 2013), in which
``monitor`` falls into ``otherprop`` (40) and ``garbage-bin`` into ``otherfurniture`` (39): the
detection category of an instance is therefore carried beside the class map, never derived from
it. COCO category ids are 1..19 in the order of :data:`DETECTION_CLASSES`.
"""

from __future__ import annotations

# Gupta, Girshick, Arbelaez, Malik, ECCV 2014, Table 1 order (alphabetical).
DETECTION_CLASSES: tuple[str, ...] = (
    "bathtub",
    "bed",
    "bookshelf",
    "box",
    "chair",
    "counter",
    "desk",
    "door",
    "dresser",
    "garbage-bin",
    "lamp",
    "monitor",
    "night-stand",
    "pillow",
    "sink",
    "sofa",
    "table",
    "television",
    "toilet",
)

# NYU-40 class names, id = index + 1 (as in classMapping40.mat `className`).
NYU40_CLASSES: tuple[str, ...] = (
    "wall",
    "floor",
    "cabinet",
    "bed",
    "chair",
    "sofa",
    "table",
    "door",
    "window",
    "bookshelf",
    "picture",
    "counter",
    "blinds",
    "desk",
    "shelves",
    "curtain",
    "dresser",
    "pillow",
    "mirror",
    "floor mat",
    "clothes",
    "ceiling",
    "books",
    "refridgerator",
    "television",
    "paper",
    "towel",
    "shower curtain",
    "box",
    "whiteboard",
    "person",
    "night stand",
    "toilet",
    "sink",
    "lamp",
    "bathtub",
    "bag",
    "otherstructure",
    "otherfurniture",
    "otherprop",
)

WALL, FLOOR, CEILING = 1, 2, 22

# Detection category -> NYU-40 id (checked against classMapping40.mat in the tests).
_DETECTION_TO_NYU40 = {
    "bathtub": 36,
    "bed": 4,
    "bookshelf": 10,
    "box": 29,
    "chair": 5,
    "counter": 12,
    "desk": 14,
    "door": 8,
    "dresser": 17,
    "garbage-bin": 39,
    "lamp": 35,
    "monitor": 40,
    "night-stand": 32,
    "pillow": 18,
    "sink": 34,
    "sofa": 6,
    "table": 7,
    "television": 25,
    "toilet": 33,
}

# Other spellings seen in NYUD2 / SUN RGB-D label lists, mapped to a canonical name. Where the name is
# one of NYUD2's 894 raw labels, the target is its class in the official 894 -> 40 mapping (tested).
_ALIASES = {
    "garbage bin": "garbage-bin",
    "garbage_bin": "garbage-bin",
    "trash can": "garbage-bin",
    "night stand": "night-stand",
    "night_stand": "night-stand",
    "nightstand": "night-stand",
    "tv": "television",
    "bookcase": "bookshelf",
    "book shelf": "bookshelf",
    "refrigerator": "refridgerator",
    "fridge": "refridgerator",
    "floor_mat": "floor mat",
    "shower_curtain": "shower curtain",
    "other structure": "otherstructure",
    "other furniture": "otherfurniture",
    "other prop": "otherprop",
    "books": "books",
    "kitchen counter": "counter",
    "couch": "sofa",
    "computer monitor": "monitor",
    "cabinets": "cabinet",
    "shelf": "shelves",
    "bath tub": "bathtub",
    "tub": "bathtub",
    "plant": "otherprop",
    "cup": "otherprop",
    "bottle": "otherprop",
    "keyboard": "otherprop",
    "laptop": "otherprop",
    "printer": "otherprop",
    "ottoman": "otherfurniture",
    "stool": "otherprop",
    "coffee table": "otherfurniture",
    "bin": "otherprop",
    "wardrobe": "otherfurniture",
    "closet": "cabinet",
    "file cabinet": "cabinet",
    "bench": "otherfurniture",
    "piano": "otherfurniture",
    "fireplace": "otherstructure",
    "column": "otherstructure",
    "stairs": "otherstructure",
    "painting": "picture",
    "poster": "picture",
    "rug": "otherprop",
    "carpet": "floor mat",
    "blanket": "otherprop",
    "backpack": "otherprop",
    "suitcase": "otherprop",
}

_NYU40_INDEX = {name: i + 1 for i, name in enumerate(NYU40_CLASSES)}


def canonical_name(name: str) -> str | None:
    """The canonical class name for ``name`` (case and separators normalised), or None."""
    key = str(name).strip().lower()
    candidates = (key, key.replace("_", " "), key.replace("-", " "), key.replace(" ", "-"))
    # detection categories win over their NYU-40 twins ("night stand" is the category night-stand)
    for candidate in candidates:
        if candidate in _DETECTION_TO_NYU40:
            return candidate
        if _ALIASES.get(candidate) in _DETECTION_TO_NYU40:
            return _ALIASES[candidate]
    for candidate in candidates:
        if candidate in _NYU40_INDEX:
            return candidate
        if candidate in _ALIASES:
            return _ALIASES[candidate]
    return None


def is_known(name: str) -> bool:
    return canonical_name(name) is not None


def nyu40_id(name: str) -> int:
    """NYU-40 id (1..40) of a class name; raises ValueError for an unknown name."""
    canon = canonical_name(name)
    if canon is None:
        raise ValueError(
            f"unknown class {name!r}: expected one of the 19 detection categories "
            f"{', '.join(DETECTION_CLASSES)} or an NYU-40 class name"
        )
    if canon in _DETECTION_TO_NYU40:
        return _DETECTION_TO_NYU40[canon]
    return _NYU40_INDEX[canon]


def detection_category(name: str) -> str | None:
    """The detection category (one of the 19) of a class name, or None if it is not one."""
    canon = canonical_name(name)
    return canon if canon in _DETECTION_TO_NYU40 else None


def coco_category_id(name: str) -> int | None:
    """COCO category id 1..19 of a detection category, None for other classes."""
    det = detection_category(name)
    return None if det is None else DETECTION_CLASSES.index(det) + 1


def known_class_names() -> list[str]:
    """Every accepted canonical name (detection categories first)."""
    return list(DETECTION_CLASSES) + [n for n in NYU40_CLASSES if n not in _DETECTION_TO_NYU40]
