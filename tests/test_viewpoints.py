from pathlib import Path

import numpy as np
import pytest

from synthrgbd.camera import Intrinsics
from synthrgbd.errors import InputError
from synthrgbd.renderers import make_renderer
from synthrgbd.scene import load_scene
from synthrgbd.scene.viewpoints import (
    PlacementPolicy,
    ViewpointConfig,
    ViewpointSampler,
    _distance_to_edges,
    _footprint_distance,
)
from synthrgbd.seeding import rng_for

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "living_room.json"
K = Intrinsics().scaled(160, 120)


@pytest.fixture(scope="module")
def sampled():
    scene = load_scene(SCENE)
    cfg = ViewpointConfig()
    sampler = ViewpointSampler(scene, K, cfg, make_renderer("raycast"))
    views = [sampler.sample(rng_for(3, scene.id, v)) for v in range(8)]
    assert all(v is not None for v in views)
    return scene, cfg, sampler, views


def test_poses_follow_the_handheld_kinect_ranges(sampled):
    scene, cfg, sampler, views = sampled
    for cam, _frame, tries in views:
        p = cam.position
        assert cfg.height[0] <= p[2] <= cfg.height[1]
        fwd = cam.pose[:3, 2]
        pitch = np.degrees(np.arcsin(fwd[2]))
        assert cfg.pitch_deg[0] - 1e-9 <= pitch <= cfg.pitch_deg[1] + 1e-9
        g = cam.gravity_in_camera()  # world up in the camera frame: roll is its tilt in the image
        roll = np.degrees(np.arctan2(-g[0], -g[1]))
        assert abs(roll) <= 5 + 1e-6
        assert _distance_to_edges(p[:2], np.asarray(scene.room.floor)) >= cfg.clearance
        assert _footprint_distance(p, *sampler.boxes).min() >= cfg.clearance
        assert 1 <= tries <= cfg.max_tries


def test_views_show_enough_instances(sampled):
    scene, cfg, sampler, views = sampled
    min_px = sampler.min_pixels
    for _cam, frame, _ in views:
        counts = np.bincount(frame.instance.ravel(), minlength=len(frame.instances) + 1)
        visible = [i for i in frame.instances if i.category and counts[i.instance_id] >= min_px]
        assert len(visible) >= cfg.min_instances


def test_same_seed_same_pose_other_view_other_pose(sampled):
    scene, cfg, sampler, views = sampled
    again = sampler.sample(rng_for(3, scene.id, 0))
    np.testing.assert_array_equal(again[0].pose, views[0][0].pose)
    assert not np.allclose(views[0][0].pose, views[1][0].pose)


def test_near_original_stays_close():
    scene = load_scene(SCENE)
    cfg = ViewpointConfig(near_original=(0.3, 10.0), min_instances=1)
    sampler = ViewpointSampler(scene, K, cfg, make_renderer("raycast"))
    orig = scene.cameras[0].pose
    for v in range(4):
        got = sampler.sample(rng_for(0, scene.id, v))
        assert got is not None
        pose = got[0].pose
        assert np.linalg.norm(pose[:3, 3] - orig[:3, 3]) <= 0.3 + 1e-9
        cos = (np.trace(orig[:3, :3].T @ pose[:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) <= 10 + 1e-6


def test_impossible_rule_fails_cleanly():
    scene = load_scene(SCENE)
    sampler = ViewpointSampler(
        scene, K, ViewpointConfig(min_pixels=10**7, max_tries=5), make_renderer("raycast")
    )
    assert sampler.sample(rng_for(0, scene.id, 0)) is None


def test_scene_with_fewer_objects_than_the_rule_needs_all_of_them():
    scene = load_scene(SCENE)
    labelled = [o for o in scene.objects if o.category is not None][:2]
    small = scene.with_objects(labelled)
    sampler = ViewpointSampler(small, K, ViewpointConfig(min_instances=3), make_renderer("raycast"))
    assert sampler.min_instances == 2
    got = sampler.sample(rng_for(0, small.id, 0))
    assert got is not None
    counts = np.bincount(got[1].instance.ravel(), minlength=len(got[1].instances) + 1)
    assert (counts[1:3] >= sampler.min_pixels).all()


def test_bad_config_is_refused():
    with pytest.raises(InputError, match="height"):
        ViewpointConfig(height=(1.7, 1.0))
    with pytest.raises(InputError, match="max_tries"):
        ViewpointConfig(max_tries=0)


def test_one_sampler_serves_both_policies():
    from synthrgbd.scene.rooms import kinect_viewpoints

    scene = load_scene(SCENE)
    # the placement policy through the sampler is random_room's kinect_viewpoints, draw for draw
    sampler = ViewpointSampler(scene, K, PlacementPolicy(n_candidates=12))
    best = sampler.best(np.random.default_rng(4), n_cameras=2)
    again = kinect_viewpoints(scene, np.random.default_rng(4), 2, K, n_candidates=12)
    assert [s for _, s in best] == [s for _, s in again]
    for (a, _), (b, _) in zip(best, again, strict=True):
        np.testing.assert_array_equal(a.pose, b.pose)
        assert sampler.policy.position_ok(a.position, PlacementPolicy.clearances[-1])
        assert 1.0 <= a.position[2] <= 1.6
    assert best[0][1] >= best[1][1]
    # under the visibility policy, best() ranks by visible instances
    vis = ViewpointSampler(scene, K, ViewpointConfig(max_tries=6), make_renderer("raycast"))
    got = vis.best(np.random.default_rng(4), n_cameras=1)
    frame = make_renderer("raycast").render(scene, got[0][0])
    assert got[0][1] == vis.policy.visible_instances(frame)


def test_a_policy_must_be_one_of_the_sampler_policies():
    scene = load_scene(SCENE)
    with pytest.raises(InputError, match="policy"):
        ViewpointSampler(scene, K, {"min_instances": 3})
    with pytest.raises(InputError, match="renderer"):
        ViewpointSampler(scene, K, ViewpointConfig())
