"""Grasp selection in the pipeline: known geometry with known answers."""

import numpy as np
import pytest

from grasping.grasp_group import GraspGroup
from grasping.pipeline import PipelineConfig, fingers_clear, select_grasp


def _wall(y: float) -> np.ndarray:
    """Points of a thin wall at y (m), x in [-0.01, 0.02], z in [-0.01, 0.01] (the grasp frame)."""
    x, z = np.meshgrid(np.linspace(-0.01, 0.02, 13), np.linspace(-0.008, 0.008, 9))
    return np.stack([x.ravel(), np.full(x.size, y), z.ravel()], axis=1)


def _grasp(width: float) -> GraspGroup:
    return GraspGroup.from_components([0.9], width, 0.02, 0.01, np.eye(3)[None], np.zeros((1, 3)))


def test_fingers_are_checked_at_the_opening_they_descend_with():
    cloud = _wall(0.024)  # a wall 24 mm beside the grasp centre, e.g. the far side of a bottle neck
    grasp = _grasp(0.02)  # fingers at |y| in (10, 20) mm: clear of it
    assert fingers_clear(grasp, cloud, preshape_margin_m=0.0)
    assert not fingers_clear(grasp, cloud, preshape_margin_m=0.02)  # opened to 40 mm: a finger lands on it
    assert fingers_clear(grasp, _wall(0.05), preshape_margin_m=0.02)  # far enough away


def test_select_grasp_skips_grasps_whose_opened_fingers_hit_the_cloud():
    R_down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach -z (camera +z)
    rotations = np.stack([R_down, R_down])
    centres = np.array([[0.0, 0.0, 0.5], [0.2, 0.0, 0.5]])
    grasps = GraspGroup.from_components([0.9, 0.5], 0.02, 0.02, 0.01, rotations, centres)
    wall = _wall(0.024) @ R_down.T + centres[0]  # beside the better grasp only
    config = PipelineConfig(depth="gt", min_tip_z_m=-10.0, max_approach_z=1.0)
    T_world_cam = np.eye(4)
    chosen = select_grasp(grasps, T_world_cam, config, cloud_cam=wall)
    np.testing.assert_allclose(chosen.pose[:3, 3], centres[1])
    tight = PipelineConfig(depth="gt", min_tip_z_m=-10.0, max_approach_z=1.0, preshape_margin_m=0.0)
    np.testing.assert_allclose(select_grasp(grasps, T_world_cam, tight, cloud_cam=wall).pose[:3, 3], centres[0])


def test_select_grasp_checks_clearance_past_the_first_chunk_and_caps_the_reachability_tests():
    """80 ranked grasps in a row along x, the 40 best with a wall beside them: the clearance is
    checked a chunk at a time (grasping.pipeline.CLEARANCE_CHUNK), so the choice is the best clear
    grasp, and at most ``max_candidates`` clear grasps are tested for reachability."""
    from grasping.pipeline import CLEARANCE_CHUNK

    R_down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    n, blocked = 80, 40
    assert blocked > CLEARANCE_CHUNK
    centres = np.stack([np.arange(n) * 0.3, np.zeros(n), np.full(n, 0.5)], axis=1)
    grasps = GraspGroup.from_components(np.linspace(0.9, 0.5, n), 0.02, 0.02, 0.01, np.repeat(R_down[None], n, 0),
                                        centres)
    wall = np.concatenate([_wall(0.024) @ R_down.T + c for c in centres[:blocked]])
    config = PipelineConfig(depth="gt", min_tip_z_m=-10.0, max_approach_z=1.0, max_candidates=5)
    np.testing.assert_allclose(select_grasp(grasps, np.eye(4), config, cloud_cam=wall).pose[:3, 3], centres[blocked])
    asked = []
    never = lambda g: asked.append(g.pose[0, 3]) and False
    assert select_grasp(grasps, np.eye(4), config, reachable=never, cloud_cam=wall) is None
    np.testing.assert_allclose(asked, centres[blocked:blocked + 5, 0])


def _rotation(approach, closing) -> np.ndarray:
    x = np.asarray(approach, float) / np.linalg.norm(approach)
    y = np.asarray(closing, float) - np.dot(closing, x) * x
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def test_ray_variants_approach_along_the_camera_ray_and_keep_the_contacts():
    """A grasp at (0.1, 0, 0.5) approaching sideways (+x) with its closing axis along camera y turns
    about y to approach along its ray (0.1, 0, 0.5)/|.|; the contact centre stays where it was."""
    from grasping.pipeline import ray_angles_deg, ray_variants

    R = _rotation([1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    centre, depth = np.array([0.1, 0.0, 0.5]), 0.02
    grasp = GraspGroup.from_components([0.8], 0.04, 0.02, depth, R[None], (centre - depth * R[:, 0])[None])
    assert ray_angles_deg(grasp)[0] == pytest.approx(np.degrees(np.arccos(0.1 / np.linalg.norm(centre))))
    turned = ray_variants(grasp)
    ray = centre / np.linalg.norm(centre)
    np.testing.assert_allclose(turned.rotations[0][:, 0], ray, atol=1e-12)
    np.testing.assert_allclose(turned.rotations[0][:, 1], [0.0, 1.0, 0.0], atol=1e-12)  # same closing axis
    np.testing.assert_allclose(turned.translations[0] + depth * ray, centre, atol=1e-12)
    assert ray_angles_deg(turned)[0] == pytest.approx(0.0, abs=1e-5) and turned.widths[0] == 0.04
    R_across = _rotation([1.0, 0.0, 0.0], [0.0, 0.0, 1.0])  # closes along the ray of (0, 0, 0.5)
    across = GraspGroup.from_components([0.8], 0.04, 0.02, depth, R_across[None],
                                        (np.array([0.0, 0.0, 0.5]) - depth * R_across[:, 0])[None])
    assert len(ray_variants(across)) == 0  # no turn about the closing axis reaches the ray


def test_select_grasp_keeps_only_grasps_near_the_ray_when_asked():
    centres = np.array([[0.0, 0.0, 0.5], [0.05, 0.0, 0.5]])
    steep = _rotation([0.0, 0.0, 1.0], [0.0, 1.0, 0.0])  # along the ray of the first centre
    tilted = _rotation([np.sin(np.radians(50)), 0.0, np.cos(np.radians(50))], [0.0, 1.0, 0.0])
    grasps = GraspGroup.from_components([0.9, 0.5], 0.02, 0.02, 0.0, np.stack([tilted, steep]), centres[::-1])
    free = PipelineConfig(depth="gt", min_tip_z_m=-10.0, max_approach_z=1.0, body_clearance=False)
    np.testing.assert_allclose(select_grasp(grasps, np.eye(4), free).pose[:3, 3], centres[1])
    along = PipelineConfig(depth="gt", min_tip_z_m=-10.0, max_approach_z=1.0, body_clearance=False,
                           ray_approach_max_deg=30.0)
    np.testing.assert_allclose(select_grasp(grasps, np.eye(4), along).pose[:3, 3], centres[0])
    with pytest.raises(ValueError, match="ray_approach_max_deg"):
        PipelineConfig(ray_approach_max_deg=120.0)


def test_planner_options_parse_into_a_valid_pipeline_config_or_fail_naming_the_option():
    from envs.run_trials import TrialsOptions
    from grasping.pipeline import parse_planner_options

    options = parse_planner_options("ray_approach_max_deg=30, max_candidates=20,workspace_min=[-0.2,-0.2,0.004]")
    assert options == {"ray_approach_max_deg": 30, "max_candidates": 20, "workspace_min": (-0.2, -0.2, 0.004)}
    assert parse_planner_options("") == {} and parse_planner_options("ray_approach_max_deg=none") == {
        "ray_approach_max_deg": None}
    config = TrialsOptions(depths=("raw",), planner=options).pipeline_config("raw")
    assert config.ray_approach_max_deg == 30 and config.max_candidates == 20 and config.depth == "raw"
    for text, match in (("depth=gt", "NAME one of"), ("bogus=1", "NAME one of"), ("max_candidates", "NAME=VALUE"),
                        ("ray_approach_max_deg=abc", "not a number"), ("ray_approach_max_deg=95", r"\(0, 90\]")):
        with pytest.raises(ValueError, match=match):
            parse_planner_options(text)
    with pytest.raises(ValueError, match="not among"):
        TrialsOptions(depths=("raw",), planner={"dfnet_weights": "x"})
    with pytest.raises(ValueError, match="sim backend"):
        TrialsOptions(depths=("raw",), backend="real", real_config="cell.json", guarded_retry_m=0.03)
    with pytest.raises(ValueError, match="guarded_retry_m >= 0"):
        TrialsOptions(depths=("raw",), guarded_retry_m=-0.01)
    with pytest.raises(ValueError, match="--guarded-approach needs the sim backend"):
        TrialsOptions(depths=("raw",), backend="real", real_config="cell.json", guarded_approach_n=20.0)
    with pytest.raises(ValueError, match="guarded_approach_n > 0"):
        TrialsOptions(depths=("raw",), guarded_approach_n=-1.0)


def _top_down_frame():
    """A 5 cm box (the "glass" mask) on a table 0.7 m below a camera looking straight down."""
    from grasping.device_protocols import Frame

    h, w = 96, 128
    K = np.array([[100.0, 0.0, w / 2], [0.0, 100.0, h / 2], [0.0, 0.0, 1.0]])
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_world_cam[2, 3] = 0.7
    gt = np.full((h, w), 0.7, np.float32)
    mask = np.zeros((h, w), np.uint8)
    mask[38:58, 54:74] = 1
    gt[mask > 0] = 0.65
    raw = np.where(mask > 0, 0.7, gt).astype(np.float32)  # the sensor sees the table through the box
    return Frame(np.zeros((h, w, 3), np.uint8), raw, K, T_world_cam, extras={"depth_gt": gt, "mask": mask})


@pytest.mark.parametrize("depth, where", [("gt", "nowhere"), ("degraded:phantom=0.3", "off the glass"),
                                          ("degraded:bias=0.05", "on the glass")])
def test_the_pipeline_splits_the_clouds_phantoms_off_the_glass(depth, where):
    from grasping.pipeline import GraspPipeline

    pipeline = GraspPipeline(PipelineConfig(depth=depth))
    pipeline.grasps(_top_down_frame())
    total, off = pipeline.last["phantom_fraction"], pipeline.last["phantom_off_glass"]
    if where == "nowhere":
        assert total == off == 0.0
    elif where == "off the glass":  # phantoms placed off the mask: every one of them is invented
        assert total > 0.2 and off == pytest.approx(total)
    else:  # the box 5 cm towards the camera: phantoms on the glass only
        assert total > 0.5 and off == 0.0


def test_select_grasp_avoids_the_contact_centres_of_failed_grasps():
    """With ``avoid_failed_m`` a grasp whose contact centre (t + depth·x, world) lies within the
    distance of a failed one is passed over for the next; without the option nothing changes."""
    R_down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    centres = np.array([[0.0, 0.0, 0.5], [0.2, 0.0, 0.5]])
    grasps = GraspGroup.from_components([0.9, 0.5], 0.02, 0.02, 0.01, np.stack([R_down, R_down]), centres)
    T_world_cam = np.eye(4)
    T_world_cam[:3, 3] = [1.0, 2.0, 0.0]  # centres are compared in the world frame
    best_contact = centres[0] + 0.01 * R_down[:, 0] + T_world_cam[:3, 3]
    config = PipelineConfig(depth="gt", min_tip_z_m=-10.0, max_approach_z=1.0, avoid_failed_m=0.03)
    pick = lambda cfg, failed: select_grasp(grasps, T_world_cam, cfg, failed_world=failed).pose[:3, 3]  # noqa: E731
    np.testing.assert_allclose(pick(config, None), centres[0] + T_world_cam[:3, 3])
    np.testing.assert_allclose(pick(config, best_contact[None]), centres[1] + T_world_cam[:3, 3])
    np.testing.assert_allclose(pick(config, best_contact[None] + [0.0, 0.05, 0.0]), centres[0] + T_world_cam[:3, 3])
    off = PipelineConfig(depth="gt", min_tip_z_m=-10.0, max_approach_z=1.0)
    np.testing.assert_allclose(pick(off, best_contact[None]), centres[0] + T_world_cam[:3, 3])
    with pytest.raises(ValueError, match="avoid_failed_m"):
        PipelineConfig(avoid_failed_m=0.0)
