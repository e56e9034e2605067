import pytest

from synthrgbd.classes import (
    DETECTION_CLASSES,
    NYU40_CLASSES,
    coco_category_id,
    detection_category,
    nyu40_id,
)
from tests.conftest import shared_path


def test_19_categories_in_paper_order():
    assert len(DETECTION_CLASSES) == 19
    assert list(DETECTION_CLASSES) == sorted(DETECTION_CLASSES)
    assert coco_category_id("bathtub") == 1 and coco_category_id("toilet") == 19


def test_monitor_and_garbage_bin_fall_into_other_classes():
    assert nyu40_id("monitor") == 40 and nyu40_id("garbage-bin") == 39
    assert detection_category("garbage bin") == "garbage-bin"
    assert detection_category("wall") is None
    with pytest.raises(ValueError, match="unknown class"):
        nyu40_id("spaceship")


def test_mapping_agrees_with_the_nyud2_894_to_40_table():
    scipy_io = pytest.importorskip("scipy.io")
    m = scipy_io.loadmat(shared_path("nyud2_meta", "classMapping40.mat"))
    assert [str(x[0]) for x in m["className"][0]] == list(NYU40_CLASSES)
    names = [str(x[0]) for x in m["allClassName"][0]]
    mapping = m["mapClass"][0]
    for cat in DETECTION_CLASSES:
        raw = cat.replace("-", " ")
        assert nyu40_id(cat) == mapping[names.index(raw)], cat


def test_spellings_of_detection_categories():
    for spelling in ("night stand", "night_stand", "Night-Stand", "nightstand"):
        assert detection_category(spelling) == "night-stand", spelling
    assert detection_category("tv") == "television" and detection_category("garbage_bin") == "garbage-bin"
    assert nyu40_id("night stand") == 32


def test_aliases_that_are_raw_nyud2_labels_follow_the_official_mapping():
    scipy_io = pytest.importorskip("scipy.io")
    from synthrgbd.classes import _ALIASES

    m = scipy_io.loadmat(shared_path("nyud2_meta", "classMapping40.mat"))
    names = [str(x[0]) for x in m["allClassName"][0]]
    mapping = m["mapClass"][0]
    checked = 0
    for alias in _ALIASES:
        if alias in names and detection_category(alias) is None:
            assert nyu40_id(alias) == mapping[names.index(alias)], alias
            checked += 1
    assert checked >= 10
