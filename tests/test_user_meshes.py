"""User meshes: seam merging and repair, units, per-mesh options, the gripper-fit rule, counts."""

from __future__ import annotations

import importlib.util
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sim.objects import get_object, objects_from_folder, targets
from sim.objects.fit import MAX_GRASP_WIDTH_M, gripper_fit
from sim.objects.user_folder import UserObjectsError
from sim.objects.user_mesh import (MeshLoadError, MeshRepairError, MeshUnitsError, decide_units, load_user_mesh,
                                   up_rotation)

ROOT = Path(__file__).resolve().parents[1]


def seamed_cube_obj(path: Path, size: float = 0.05) -> Path:
    """A cube as OBJ exporters write it: each face with its own texture coordinates, so its
    vertices are split at every seam (trimesh alone leaves it open, with no volume)."""
    box = trimesh.creation.box((size, size, size))
    lines = []
    for i, tri in enumerate(box.faces):
        lines += ["v %.6f %.6f %.6f" % tuple(box.vertices[v]) for v in tri]
        lines += [f"vt {0.1 * (i % 7):.2f} {0.1 * k:.2f}" for k in range(3)]
        lines.append(" ".join(["f"] + [f"{3 * i + k + 1}/{3 * i + k + 1}" for k in range(3)]))
    path.write_text("\n".join(lines) + "\n")
    return path


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---- loading and repair -------------------------------------------------------------------

def test_seamed_cube_is_merged_watertight_and_massive(tmp_path):
    path = seamed_cube_obj(tmp_path / "cube.obj")
    raw = trimesh.load(path, force="mesh", process=True)
    assert len(raw.vertices) > 8 and not raw.is_watertight  # what trimesh alone gives
    mesh = load_user_mesh(path)
    assert len(mesh.vertices) == 8 and mesh.is_watertight
    assert mesh.volume == pytest.approx(0.05 ** 3, rel=1e-6)
    assert mesh.bounds[0] == pytest.approx([-0.025, -0.025, 0.0], abs=1e-9)
    (spec,) = objects_from_folder(tmp_path)
    assert spec.mass_kg == pytest.approx(2500 * 0.05 ** 3, rel=1e-6) and spec.params["collision"] == "hull"


def test_open_ends_are_capped_and_what_cannot_be_closed_names_the_file(tmp_path):
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    bowl = trimesh.Trimesh(ball.vertices, ball.faces[ball.triangles_center[:, 2] < 0.01])
    bowl.export(tmp_path / "bowl.stl")
    capped = load_user_mesh(tmp_path / "bowl.stl")
    assert capped.is_watertight and capped.volume > 0
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    fin = trimesh.Trimesh([[0.025, 0.025, 0.025], [0.025, -0.025, 0.025], [0.06, 0.0, 0.06]], [[0, 1, 2]])
    trimesh.util.concatenate([box, fin]).export(tmp_path / "finned.stl")  # an edge on three faces
    with pytest.raises(MeshRepairError, match="finned.stl.*not a closed surface"):
        load_user_mesh(tmp_path / "finned.stl")
    (tmp_path / "garbage.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")  # trimesh: IndexError
    with pytest.raises(MeshLoadError, match="garbage.obj.*not a readable mesh"):
        load_user_mesh(tmp_path / "garbage.obj")


# ---- units --------------------------------------------------------------------------------

@pytest.mark.parametrize("largest, name, scale", [(0.12, "metres", 1.0), (120.0, "millimetres", 0.001),
                                                  (6.0, "centimetres", 0.01), (1.0, "unitless", 0.06)])
def test_units_are_decided_from_a_plausible_object_size(largest, name, scale):
    units = decide_units([largest / 2, largest, largest / 3], "m.obj")
    assert (units.name, units.scale) == (name, scale)
    assert (units.note == "") == (name == "metres")
    if units.note:
        assert "m.obj" in units.note and f"{largest:g}" in units.note and name.replace("unitless", "no unit") in units.note


def test_unit_notes_say_what_was_seen_and_explicit_scales_are_checked(tmp_path):
    note = decide_units([2.0, 6.0, 2.0], "blob.obj").note
    assert "largest extent 6" in note and "centimetres (0.06 m)" in note
    assert "--mesh-scale" in note and "millimetres" not in note  # 6 mm is not an object
    with pytest.raises(MeshUnitsError, match="no graspable size"):
        decide_units([5000.0, 100.0, 100.0], "huge.obj")
    with pytest.raises(MeshUnitsError, match="with scale 0.001 .*0.006"):
        decide_units([2.0, 6.0, 2.0], "blob.obj", scale=0.001)  # the old "millimetres" advice
    trimesh.creation.cylinder(radius=30.0, height=120.0).export(tmp_path / "cup_mm.stl")
    with pytest.warns(UserWarning, match="cup_mm.stl.*millimetres"):
        specs = objects_from_folder(tmp_path)
    assert specs[0].size_m == pytest.approx([0.06, 0.06, 0.12], abs=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (again,) = objects_from_folder(tmp_path, mesh_scale=0.001)
    assert again.size_m == pytest.approx([0.06, 0.06, 0.12], abs=1e-3)


# ---- options ------------------------------------------------------------------------------

def test_folder_and_sidecar_options(tmp_path):
    tall = trimesh.creation.cylinder(radius=0.03, height=0.12)
    tall.apply_transform(np.r_[np.c_[up_rotation("y").T, np.zeros(3)], [[0, 0, 0, 1]]])  # modelled y-up
    tall.export(tmp_path / "bottle.stl")
    trimesh.creation.box((0.04, 0.05, 0.06)).export(tmp_path / "block.stl")
    (tmp_path / "objects.yaml").write_text(
        "defaults:\n  material: frosted\n"
        "bottle.stl:\n  up: y\n  material: tinted\n  tint: [0.3, 0.6, 0.3]\n  mass_kg: 0.25\n")
    (tmp_path / "block.yaml").write_text("material: opaque\ndensity_kg_m3: 700\ncollision: hull\n")
    block, bottle = objects_from_folder(tmp_path)
    assert bottle.size_m == pytest.approx([0.06, 0.06, 0.12], abs=2e-3)
    assert bottle.material.family == "tinted" and bottle.material.tint == (0.3, 0.6, 0.3)
    assert bottle.mass_kg == pytest.approx(0.25, rel=1e-9)
    assert block.material.family == "opaque" and block.mass_kg == pytest.approx(700 * 0.04 * 0.05 * 0.06, rel=1e-6)
    (tmp_path / "block.yaml").write_text("material: glassy\n")
    with pytest.raises(UserObjectsError, match="block.yaml.*material must be one of"):
        objects_from_folder(tmp_path, strict=True)
    (tmp_path / "block.yaml").write_text("colour: red\n")
    with pytest.raises(UserObjectsError, match="block.yaml.*unknown option.*colour"):
        objects_from_folder(tmp_path, strict=True)
    (tmp_path / "block.yaml").unlink()
    (tmp_path / "objects.yaml").write_text("bottel.stl:\n  up: y\n")
    with pytest.raises(UserObjectsError, match="objects.yaml.*bottel.stl"):
        objects_from_folder(tmp_path)


def test_hollow_meshes_get_a_decomposition_by_default(tmp_path):
    trimesh.creation.annulus(r_min=0.03, r_max=0.034, height=0.08, sections=32).export(tmp_path / "ring.stl")
    trimesh.creation.cylinder(radius=0.03, height=0.08).export(tmp_path / "rod.stl")
    ring, rod = objects_from_folder(tmp_path)
    assert ring.params["collision"] == "coacd" and rod.params["collision"] == "hull"


# ---- gripper fit and counts ---------------------------------------------------------------

def test_gripper_fit_known_answers():
    def box(x, y, z):
        b = trimesh.creation.box((x, y, z))
        b.apply_translation([0, 0, z / 2])
        return b

    assert gripper_fit(box(0.07, 0.2, 0.1), 0.5).width_m == pytest.approx(0.07, abs=1e-6)
    assert not gripper_fit(box(0.08, 0.08, 0.1), 0.5).fits  # wider than 75 mm both ways
    assert not gripper_fit(box(0.05, 0.05, 0.05), 2.0).fits  # too heavy
    bowl = trimesh.creation.annulus(r_min=0.1, r_max=0.104, height=0.06, sections=48)
    bowl.apply_translation([0, 0, 0.03])
    assert gripper_fit(bowl, 0.3).width_m == pytest.approx(0.004, abs=1e-3)  # the wall of a wide bowl
    hull = gripper_fit(bowl, 0.3, collision="hull")
    assert not hull.fits and "coacd" in hull.reason
    assert MAX_GRASP_WIDTH_M == pytest.approx(0.085 - 2 * 0.005)


@pytest.mark.parametrize("name", ["tumbler_hex", "mug_beer", "bowl_steel", "wine_glass_flute", "beaker_600ml",
                                  "food_container_deli"])
def test_built_in_targets_fit_the_gripper(name):
    s = get_object(name)
    assert gripper_fit(s.mesh(), s.mass_kg).fits


@pytest.mark.slow
def test_every_built_in_target_fits_the_gripper():
    bad = [s.name for s in targets() if not gripper_fit(s.mesh(), s.mass_kg).fits]
    assert bad == []


def test_unfit_and_broken_meshes_are_skipped_by_name_and_counts_are_checked(tmp_path):
    seamed_cube_obj(tmp_path / "a_cube.obj")
    trimesh.creation.box((0.2, 0.2, 0.1)).export(tmp_path / "b_crate.stl")
    (tmp_path / "c_garbage.obj").write_text("v 0 0 0\nf 1 2 9\n")
    with pytest.warns(UserWarning) as record:
        specs = objects_from_folder(tmp_path)
    assert [s.name for s in specs] == ["user_a_cube"]
    messages = " | ".join(str(w.message) for w in record)
    assert "b_crate.stl: does not fit the 2F-85" in messages and "c_garbage.obj" in messages
    with pytest.raises(MeshLoadError, match="b_crate.stl"):
        objects_from_folder(tmp_path, strict=True)
    with pytest.warns(UserWarning), pytest.raises(UserObjectsError, match=r"1 usable mesh\(es\) of 3, 4 needed"):
        objects_from_folder(tmp_path, min_count=4)
    with pytest.raises(FileNotFoundError, match="missing"):
        objects_from_folder(tmp_path / "missing")
    with pytest.raises(ValueError, match="collision"):
        objects_from_folder(tmp_path, collision="vhacd")


@pytest.mark.slow
def test_user_mesh_coacd_parts_are_cached(tmp_path):
    folder = tmp_path / "cup"
    folder.mkdir()
    trimesh.creation.annulus(r_min=0.03, r_max=0.034, height=0.08, sections=32).export(folder / "ring.stl")
    cache = tmp_path / "cache"
    (spec,) = objects_from_folder(folder, collision="coacd", cache_dir=cache)
    parts = spec.collision_parts()
    assert len(parts) > 2 and len(list(cache.glob("coacd_*.npz"))) == 1
    assert not any(p.contains([[0.0, 0.0, 0.04]])[0] for p in parts)  # the hole stays free
    from sim.objects.collision_shapes import coacd_parts
    from sim.objects.user_mesh import COACD_OPTIONS
    again = coacd_parts(spec.mesh(), cache_dir=cache, **COACD_OPTIONS)  # the same key: read from the cache
    assert [p.vertices.tobytes() for p in again] == [p.vertices.tobytes() for p in parts]
    assert len(list(cache.glob("coacd_*.npz"))) == 1


def pybullet_folder(out: Path) -> Path:
    """Third-party meshes as a user has them: pybullet_data's cube, bunny, mug, soccer ball, lego brick
    (not closed: skipped) and random blobs, in their own units (none in metres but the mug). Its duck
    and blob 000 are left out: their hulls rock on a curved underside and never settle in MuJoCo."""
    import pybullet_data

    src = Path(pybullet_data.getDataPath())
    out.mkdir()
    for rel in ("cube.obj", "bunny.obj", "objects/mug.obj", "soccerball.obj", "lego/lego.obj"):
        shutil.copy(src / rel, out / Path(rel).name)
    for i in range(1, 8):
        shutil.copy(src / "random_urdfs" / f"{i:03d}" / f"{i:03d}.obj", out / f"blob{i:03d}.obj")
    return out


def test_pybullet_data_meshes_load_without_manual_fixing(tmp_path):
    with pytest.warns(UserWarning):
        specs = objects_from_folder(pybullet_folder(tmp_path / "meshes"))
    names = {s.name for s in specs}
    assert len(specs) == 11 and "user_lego" not in names and {"user_cube", "user_mug", "user_bunny"} <= names
    assert all(s.mesh().is_watertight and s.mass_kg > 0 for s in specs)


@pytest.mark.slow
def test_grasp_trials_on_a_folder_of_third_party_meshes(tmp_path):
    """``grasp_trials.py --objects-dir`` at its defaults on pybullet_data's meshes (one experiment)."""
    folder = pybullet_folder(tmp_path / "meshes")
    results = _script("grasp_trials").main(["--objects-dir", str(folder), "--experiments", "1", "--no-progress"])
    total = results["runs"]["inpaint"]["total"]
    assert total["num_objects"] in (7, 8) and total["num_attempts"] >= 1
