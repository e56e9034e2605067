import numpy as np

from synthrgbd.annotate import annotate, scaled_min_area
from synthrgbd.camera import Camera, Intrinsics
from synthrgbd.renderers.base import Frame
from synthrgbd.scene.geometry import InstanceInfo


def frame_from(instance):
    infos = [
        InstanceInfo(1, "c1", "chair", 5, "chair", "object"),
        InstanceInfo(2, "w", "wall", 1, None, "layout"),
        InstanceInfo(3, "m", "monitor", 40, "monitor", "object"),
        InstanceInfo(4, "b", "box", 29, "box", "object"),
    ]
    H, W = instance.shape
    return Frame(
        np.ones((H, W), np.float32),
        instance,
        np.zeros_like(instance),
        np.zeros((H, W, 3), np.float32),
        infos,
        Camera(Intrinsics(width=W, height=H, cx=W / 2, cy=H / 2), np.eye(4)),
        "test",
    )


def test_boxes_areas_truncation_and_min_area():
    inst = np.full((480, 640), 2, np.int32)
    inst[100:150, 200:260] = 1  # 50 x 60 = 3000 px, inside
    inst[0:30, 600:640] = 3  # touches the border: truncated
    inst[300:310, 300:310] = 4  # 100 px < 200: dropped
    inst[120, 200] = 2  # a hole in the chair
    anns = annotate(frame_from(inst))
    assert [a.category for a in anns] == ["chair", "monitor"]
    chair, monitor = anns
    assert chair.bbox == (200, 100, 60, 50) and chair.area == 2999 and not chair.truncated
    assert chair.category_id == 5
    assert (chair.mask == (inst == 1)).all()
    assert monitor.truncated and monitor.bbox == (600, 0, 40, 30) and monitor.category_id == 12
    assert len(annotate(frame_from(inst), min_area=50)) == 3


def test_min_area_scales_with_image_size():
    assert scaled_min_area((480, 640)) == 200
    assert scaled_min_area((240, 320)) == 50
