"""Scenes that are hard to arrange (sim.scene.generate): packing-aware start poses, objects that keep
moving dropped on another face, and a one-line ValueError that says what to change."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sim.physics.primitives import box_object
from sim.scene import generate as G
from sim.scene.description import Table
from sim.scene.settle import SettleResult, settle


class _Target:
    """A box as a library target (make_scene checks the split rules on ``kind``/``split``)."""

    kind, split = "target", "train"

    def __init__(self, box):
        self._box = box

    def __getattr__(self, name):
        return getattr(self._box, name)


def _boxes(sizes):
    return [_Target(box_object(s, object_id=i + 1, name=f"box{i}")) for i, s in enumerate(sizes)]


def _footprints_apart(specs, poses, gap_m=0.003):
    discs = []
    for spec, T in zip(specs, poses):
        verts = np.asarray(spec.mesh().vertices) @ T[:3, :3].T + T[:3, 3]
        lo, hi = verts[:, :2].min(0), verts[:, :2].max(0)
        discs.append(((lo + hi) / 2, float(np.max(np.linalg.norm(verts[:, :2] - (lo + hi) / 2, axis=1)))))
    return all(np.linalg.norm(a - b) >= ra + rb + gap_m - 1e-9 for (a, ra), (b, rb) in itertools.combinations(discs, 2))


def test_packed_poses_fit_more_than_the_usual_region_on_the_table():
    """24 boxes of 8 cm need a disc of about 0.37 m: they are placed apart, on the table, 3 mm above it,
    the largest nearest the centre."""
    specs = _boxes([(0.08, 0.08, 0.05)] * 23 + [(0.16, 0.12, 0.05)])
    table = (1.0, 0.8)
    poses = G.packed_poses(np.random.default_rng(0), specs, 0.12, table)
    assert poses is not None and len(poses) == 24
    assert _footprints_apart(specs, poses)
    half = np.asarray(table) / 2 - G.EDGE_MARGIN_M
    for spec, T in zip(specs, poses):
        verts = np.asarray(spec.mesh().vertices) @ T[:3, :3].T + T[:3, 3]
        assert np.all(np.abs(verts[:, :2]) <= half + 1e-9)
        assert verts[:, 2].min() == pytest.approx(0.003)
    distances = [np.hypot(*T[:2, 3]) for T in poses]
    assert int(np.argmin(distances)) == 23  # the large box went first, to the centre


def test_packed_poses_say_when_the_footprints_do_not_fit():
    specs = _boxes([(0.3, 0.3, 0.05)] * 12)  # 1.08 m² of footprints on a 0.6 m² table
    assert G.packed_poses(np.random.default_rng(0), specs, 0.12, (1.0, 0.6)) is None


def test_packed_poses_turn_an_object_onto_the_face_asked_for():
    (spec,) = _boxes([(0.1, 0.04, 0.02)])
    for face, up_extent in ((0, 0.02), (1, 0.04), (2, 0.1)):
        (T,) = G.packed_poses(np.random.default_rng(1), [spec], 0.12, (1.0, 0.8), faces=[face])
        verts = np.asarray(spec.mesh().vertices) @ T[:3, :3].T
        assert np.ptp(verts[:, 2]) == pytest.approx(up_extent)


def test_settle_names_the_objects_still_moving():
    specs = _boxes([(0.05, 0.05, 0.05)] * 2)
    start = [np.eye(4), np.eye(4)]
    start[0][:3, 3] = [0.0, 0.0, 0.003]
    start[1][:3, 3] = [0.2, 0.0, 0.3]  # still falling when the time runs out
    from sim.scene.settle import SettleConfig

    result = settle(specs, start, (1.0, 0.8), SettleConfig(max_time_s=0.2, min_time_s=0.1, quiet_time_s=0.05))
    assert not result.settled and result.restless == (1,)


def test_an_arrangement_that_never_rests_is_one_line_saying_what_to_change(monkeypatch):
    """Every attempt runs; the packing-aware ones drop the restless object on its next face; the
    error is a ValueError (scripts print it as one `error:` line) naming the object and the remedy."""
    specs = _boxes([(0.05, 0.05, 0.05), (0.06, 0.04, 0.03)])
    faces_seen = []
    packed = G.packed_poses

    def recording(rng, specs, radius_m, table_size_xy, faces=None, **kw):
        faces_seen.append(list(faces))
        return packed(rng, specs, radius_m, table_size_xy, faces, **kw)

    def restless_second(specs, poses, table_size_xy, config=None):
        return SettleResult(list(poses), False, 4.0, 0.01, 0.3, restless=(1,))

    monkeypatch.setattr(G, "packed_poses", recording)
    monkeypatch.setattr(G, "settle", restless_second)
    with pytest.raises(ValueError) as info:
        G.make_scene(5, "isolated", "train", objects=specs)
    assert isinstance(info.value, G.SceneGenerationError)
    message = str(info.value)
    assert "\n" not in message and f"in {G.MAX_ATTEMPTS} attempts" in message
    assert "fewer objects or a larger table" in message and "box1 never came to rest" in message
    assert [f[1] for f in faces_seen] == list(range(1, G.MAX_ATTEMPTS - G.LEGACY_ATTEMPTS + 1))
    assert all(f[0] == 0 for f in faces_seen)


def test_the_first_attempts_place_as_before():
    """Seeds keep their scenes: the legacy attempts draw exactly what initial_poses always drew."""
    specs = _boxes([(0.05, 0.05, 0.05)] * 3)
    a = G.initial_poses(np.random.default_rng(3), specs, 0.12)
    b = G.initial_poses(np.random.default_rng(3), specs, 0.12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b)) and _footprints_apart(specs, a)
    assert Table().size_xy == (1.2, 0.8)


@pytest.mark.slow
def test_seven_small_third_party_meshes_are_arranged(tmp_path):
    """The issue's folder: pybullet_data's bunny, duck, cube and random blobs (4-10 cm), seven at a
    time, the duck and blob 000 among them (their hulls rock on a rounded underside)."""
    import shutil
    import warnings

    import pybullet_data

    from sim.objects.user_folder import objects_from_folder

    src = tmp_path / "meshes"
    src.mkdir()
    data = pybullet_data.getDataPath()
    for name in ("bunny.obj", "duck.obj", "cube.obj"):
        shutil.copy(f"{data}/{name}", src / name)
    for i in range(4):
        shutil.copy(f"{data}/random_urdfs/{i:03d}/{i:03d}.obj", src / f"blob{i:03d}.obj")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the units are guessed (centimetres) with a warning
        specs = objects_from_folder(src)
    scene = G.make_scene(3, "isolated", "test", objects=specs)
    assert len(scene.objects) == 7
