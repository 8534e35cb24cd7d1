"""Collection pipeline math on synthetic data with known answers: calibration, ArUco, annotation,
symmetric pose errors, ground-truth depth combination, the tracker's line of sight."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from transcg.collect import (calibrate_tracker_camera, combine_gt_depth, marker_to_object,
                             object_in_camera, pose_error, pose_exp, recover_poses)
from transcg.geometry import invert_pose, make_pose


def random_pose(rng, scale=0.5):
    return make_pose(Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.uniform(-scale, scale, 3))


def noisy(T, rng, sigma_m, sigma_rad):
    return T @ pose_exp(np.concatenate([rng.normal(0, sigma_rad, 3), rng.normal(0, sigma_m, 3)]))


def test_marker_to_object_inverts_the_chain_and_recovery_uses_it():
    rng = np.random.default_rng(0)
    T_cam_tracker, T_tracker_marker, T_marker_obj = (random_pose(rng) for _ in range(3))
    T_cam_obj = object_in_camera(T_cam_tracker, T_tracker_marker, T_marker_obj)
    np.testing.assert_allclose(marker_to_object(T_cam_tracker, T_tracker_marker, T_cam_obj), T_marker_obj, atol=1e-12)
    # the object is static on the table; camera k sees the table at T_cam_table[k]
    T_table_obj = random_pose(rng)
    T_cam_table = [random_pose(rng) for _ in range(5)]
    truth = [T @ T_table_obj for T in T_cam_table]
    out = recover_poses(T_cam_table, [None, truth[1], None, None, truth[4]])
    for a, b in zip(out, truth):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_calibration_recovers_a_known_T_cam_tracker_from_noisy_board_poses():
    rng = np.random.default_rng(3)
    X, Y = random_pose(rng, 0.2), random_pose(rng, 0.1)  # T_cam_tracker, T_marker_board
    B = [random_pose(rng) for _ in range(12)]  # board marker poses in the tracker frame
    A = [noisy(X @ b @ Y, rng, 1e-3, np.radians(0.2)) for b in B]  # camera sees 1 mm / 0.2 deg noise
    calib = calibrate_tracker_camera(A, B)
    mm, deg = pose_error(calib.T_cam_tracker, X)
    assert mm < 1.0 and deg < 0.2  # tolerance: 1 mm / 0.2 deg from 12 poses at that noise
    assert pose_error(calib.T_marker_board, Y)[0] < 1.5
    assert 0.5 < calib.summary()["residual_mm_median"] < 3.0  # the residual reflects the noise
    exact = calibrate_tracker_camera([X @ b @ Y for b in B[:4]], B[:4])
    assert pose_error(exact.T_cam_tracker, X)[0] < 1e-6 and exact.residual_mm.max() < 1e-6
    with pytest.raises(ValueError, match=">= 3 board poses"):
        calibrate_tracker_camera(A[:2], B[:2])
    with pytest.raises(ValueError, match="12 camera board poses but 11"):
        calibrate_tracker_camera(A, B[:11])


def test_pose_error_respects_symmetry_about_z():
    rng = np.random.default_rng(4)
    T = random_pose(rng)
    Rz = lambda deg: make_pose(Rotation.from_euler("z", deg, degrees=True).as_matrix(), np.zeros(3))  # noqa: E731
    assert pose_error(T @ Rz(90), T) == pytest.approx((0.0, 90.0), abs=1e-6)
    assert pose_error(T @ Rz(90), T, z_symmetry=4)[1] == pytest.approx(0.0, abs=1e-6)
    assert pose_error(T @ Rz(37), T, z_symmetry=0)[1] == pytest.approx(0.0, abs=1e-6)
    tilt = make_pose(Rotation.from_euler("x", 2, degrees=True).as_matrix(), [0.003, 0, 0])
    assert pose_error(T @ tilt, T, z_symmetry=0) == pytest.approx((3.0, 2.0), abs=1e-6)


def test_small_pose_errors_keep_their_precision():
    """Angles come from atan2(sin, cos), not arccos: a 1e-6° error is measured as 1e-6° (arccos of
    its cosine, 1 − 1.5e-16, rounds to 1 and gives 0 or rounding noise of ~1e-6°)."""
    T = random_pose(np.random.default_rng(5))
    for axis in ("x", "z"):
        tiny = make_pose(Rotation.from_euler(axis, 1e-6, degrees=True).as_matrix(), np.zeros(3))
        assert pose_error(T @ tiny, T)[1] == pytest.approx(1e-6, rel=1e-6)
    tilt = make_pose(Rotation.from_euler("x", 1e-6, degrees=True).as_matrix(), np.zeros(3))
    assert pose_error(T @ tilt, T, z_symmetry=0)[1] == pytest.approx(1e-6, rel=1e-6)


def test_combine_gt_depth_takes_objects_in_front_of_the_background():
    raw = np.array([[1.0, 1.0, 0.0, 0.5]], np.float32)
    obj = np.array([[0.8, 0.0, 0.7, 0.8]], np.float32)
    depth, mask = combine_gt_depth(obj, raw)
    # glass in front of the table; background kept; a hole filled by the object; an opaque thing in front
    np.testing.assert_allclose(depth, [[0.8, 1.0, 0.7, 0.5]])
    np.testing.assert_array_equal(mask, [[True, False, True, False]])
    near = np.array([[0.795, 1.0, 0.0, 0.5]], np.float32)  # sensor noise on the glass does not win
    assert combine_gt_depth(obj, near)[0][0, 0] == pytest.approx(0.8)
    assert combine_gt_depth(obj, near, occlusion_margin_m=0.0)[0][0, 0] == pytest.approx(0.795)
    with pytest.raises(ValueError, match="raw_depth_m"):
        combine_gt_depth(obj, raw[:, :2])


def test_aruco_board_drawn_into_an_image_gives_its_pose_back():
    from sim.collect.images import draw_board, plain_background
    from transcg.aruco import detect_board, grid_board
    from transcg.geometry import D435

    board = grid_board()
    K = D435.scaled_K(640, 360)
    T = make_pose(Rotation.from_euler("xyz", [160, 20, 5], degrees=True).as_matrix(), [0.02, -0.01, 0.45])
    image = draw_board(plain_background((640, 360)), board, T, K, rng=np.random.default_rng(0))
    found = detect_board(image, board, K)
    assert found is not None and len(found.marker_ids) == 12 and found.reprojection_px < 0.5
    mm, deg = pose_error(found.T_cam_board, T)
    assert mm < 2.0 and deg < 0.3
    assert detect_board(plain_background((640, 360)), board, K) is None


def test_annotation_refinement_recovers_the_marker_offset():
    from transcg.annotate import AnnotationView, iou, parts_silhouette, refine_annotation, silhouette
    import trimesh

    box = trimesh.creation.box(extents=(0.06, 0.04, 0.09))
    box.apply_translation([0, 0, 0.045])
    parts = [np.asarray(box.vertices)]
    K = np.array([[900.0, 0, 640], [0, 900, 360], [0, 0, 1]])
    T_marker_obj = make_pose(Rotation.from_euler("z", 30, degrees=True).as_matrix(), [0.01, -0.02, -0.12])
    rng = np.random.default_rng(5)
    views = []
    for az in (0, 120, 240):
        R = Rotation.from_euler("zx", [az, 125], degrees=True).as_matrix()
        T_cam_marker = make_pose(R.T, [0.0, 0.0, 0.5]) @ invert_pose(make_pose(np.eye(3), [0, 0, 0.12]))
        mask = silhouette(box.vertices, box.faces, T_cam_marker @ T_marker_obj, K, (1280, 720))
        views.append(AnnotationView(T_cam_marker, K, (1280, 720), mask))
    hull = parts_silhouette(parts, views[0].T_cam_marker @ T_marker_obj, K, (1280, 720), coverage=False)
    assert iou(hull, views[0].mask) > 0.98  # a convex piece's hull is its silhouette (up to edge pixels)
    start = noisy(T_marker_obj, rng, 0.004, np.radians(2.0))
    result = refine_annotation(parts, views, start)
    assert result.iou_final > max(0.97, result.iou_initial)
    mm, deg = pose_error(result.T_marker_obj, T_marker_obj)
    assert mm < 1.0 and deg < 1.0  # from 4 mm / 2 deg per axis
    assert iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 0.0
    with pytest.raises(ValueError, match="mask is empty"):
        refine_annotation(parts, [AnnotationView(views[0].T_cam_marker, K, (1280, 720), np.zeros((720, 1280), bool))],
                          start)


def test_tracker_loses_a_marker_behind_an_occluder_and_follows_its_mount():
    import trimesh

    from sim.collect.markers import LineOfSight, place_marker
    from sim.sim_devices import SimTracker
    from transcg.geometry import look_at

    class World:  # a tall cylinder (1) at the origin, a short one (2) behind it along +x
        object_ids = [1, 2]
        time_s = 0.0

        def object_pose(self, key):
            return make_pose(np.eye(3), [0.0, 0.0, 0.0] if key == 1 else [0.3, 0.0, 0.0])

    meshes = {}
    for key, height in ((1, 0.3), (2, 0.1)):
        meshes[key] = trimesh.creation.cylinder(radius=0.04, height=height)
        meshes[key].apply_translation([0, 0, height / 2])
    markers = {k: place_marker(m) for k, m in meshes.items()}  # 3 cm above each top, over the +x rim
    mount = {"T": look_at([-1.0, 0.0, 0.13], [0.3, 0.0, 0.13])}
    tracker = SimTracker(World(), lambda: mount["T"], markers, noise_m=0.0, noise_rad=0.0,
                         line_of_sight=LineOfSight(meshes))
    assert set(tracker.poses()) == {1}  # the tall cylinder hides the short one's marker
    mount["T"] = look_at([0.15, 0.0, 1.2], [0.15, 0.0, 0.0], up=(1.0, 0.0, 0.0))
    above = tracker.poses()  # the tracker moved with its mount: from above both are seen
    assert set(above) == {1, 2}
    expected = invert_pose(mount["T"]) @ World().object_pose(2) @ markers[2]
    np.testing.assert_allclose(above[2].T_tracker_marker, expected, atol=1e-9)
    mount["T"] = look_at([3.0, 0.0, 0.2], [6.0, 0.0, 0.2])  # looking away: out of the view cone
    assert tracker.poses() == {}
