"""Seeded scene generation: choose objects, place them apart, drop and settle them, dress the room.

``make_scene(seed, scene_type, split)`` is a pure function of its arguments: the same seed gives
the same scene (identical JSON bytes), because every random draw comes from one
``numpy.random.Generator`` and the MuJoCo settling is deterministic.

Definitions (as TransCG): an *isolated* scene holds 1–3 target objects and no distractors; a
*cluttered* one 4–7 targets and 2–4 opaque distractors. A *train* scene uses only train targets;
a *test* scene holds at least one held-out (test) target.
"""

from __future__ import annotations

import colorsys

import numpy as np

from sim.scene.description import COVER_KINDS, SCENE_TYPES, SPLITS, Light, PlacedObject, Room, Scene, Table, TableCover
from sim.scene.settle import SettleConfig, rest_report, settle
from sim.scene.trajectory import TrajectoryConfig

COUNTS = {"isolated": ((1, 3), (0, 0)), "cluttered": ((4, 7), (2, 4))}
REGION_RADIUS_M = {"isolated": 0.12, "cluttered": 0.15}
#: Drop-and-settle attempts per scene: the first LEGACY_ATTEMPTS as the generator always placed
#: them (so every seed keeps the scene it had), then packing-aware ones (:func:`packed_poses`) that
#: drop the objects that kept moving on another face.
MAX_ATTEMPTS = 8
LEGACY_ATTEMPTS = 4
TOL_M = 0.002
#: Share of a disc that random non-overlapping footprints fill before no spot is left (random
#: sequential placement of equal discs jams near 0.55; lower, so that a spot is found quickly).
PACKING_DENSITY = 0.4
#: Keep-out band along the table's edges, metres (``_valid`` refuses objects within 1 cm).
EDGE_MARGIN_M = 0.03
#: Face-down rotations an object that did not come to rest is dropped in next: on its sides, then
#: upside down (a curved underside on which MuJoCo's hull rocks for ever often has a flat side).
_X90 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
_Y90 = np.array([[0, 0, 1.0], [0, 1, 0], [-1, 0, 0]])
FACES = (np.eye(3), _X90, _Y90.T, _X90.T, _Y90, _X90 @ _X90)


class SceneGenerationError(ValueError):
    """No physically valid arrangement was found for the requested objects on the table.

    A ValueError: the request (too many or too large objects for the table, or an object that never
    comes to rest) is what has to change, and scripts report it as one ``error:`` line."""


def _hsv(h, s, v) -> tuple:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h % 1.0, s, v))


def choose_objects(rng: np.random.Generator, scene_type: str, split: str) -> list:
    """Library objects for a scene: targets by the split rules, then distractors."""
    from sim.objects import distractors, targets

    (t_lo, t_hi), (d_lo, d_hi) = COUNTS[scene_type]
    n_t = int(rng.integers(t_lo, t_hi + 1))
    train, test = list(targets(split="train")), list(targets(split="test"))
    if split == "train":
        chosen = list(rng.choice(len(train), size=n_t, replace=False))
        picked = [train[i] for i in chosen]
    else:
        first = test[int(rng.integers(len(test)))]
        rest = [o for o in train + test if o.id != first.id]
        picked = [first] + [rest[i] for i in rng.choice(len(rest), size=n_t - 1, replace=False)]
    n_d = int(rng.integers(d_lo, d_hi + 1))
    pool = list(distractors())
    picked += [pool[i] for i in rng.choice(len(pool), size=min(n_d, len(pool)), replace=False)]
    return picked


def _rotation(rng: np.random.Generator, spec, lying_prob: float) -> np.ndarray:
    yaw = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    size = np.asarray(spec.size_m, dtype=np.float64)
    tall = size[2] > 1.4 * max(size[0], size[1])
    if tall and rng.random() < lying_prob:
        return Rz @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    return Rz


def _footprint(spec, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The mesh's vertices turned by ``R``, their xy bounding-box centre and the footprint radius
    (largest xy distance of a vertex from that centre), metres."""
    verts = np.asarray(spec.mesh().vertices) @ R.T
    centre = (verts[:, :2].min(0) + verts[:, :2].max(0)) / 2
    return verts, centre, float(np.max(np.linalg.norm(verts[:, :2] - centre, axis=1)))


def _start_pose(R: np.ndarray, xy, verts: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``T_world_obj`` with the footprint centred on ``xy`` and the lowest point 3 mm above the table."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [xy[0] - centre[0], xy[1] - centre[1], 0.003 - verts[:, 2].min()]
    return T


def initial_poses(rng: np.random.Generator, specs, radius_m: float, lying_prob: float = 0.25,
                  gap_m: float = 0.003) -> list[np.ndarray]:
    """Non-overlapping start poses: random yaw (tall objects sometimes lying), footprints apart,
    each object's lowest point 3 mm above the table top. The first :data:`LEGACY_ATTEMPTS` of
    every scene (the placement every dataset so far was generated with: same seed, same scene)."""
    placed: list[tuple[np.ndarray, float]] = []
    poses = []
    for spec in specs:
        R = _rotation(rng, spec, lying_prob)
        verts, centre, r = _footprint(spec, R)
        region = radius_m
        for attempt in range(2000):
            xy = rng.uniform(-1, 1, 2) * region
            if np.hypot(*xy) <= region and all(
                    np.hypot(*(xy - q)) >= r + rq + gap_m for q, rq in placed):
                break
            if attempt % 200 == 199:
                region += 0.02
        placed.append((xy, r))
        poses.append(_start_pose(R, xy, verts, centre))
    return poses


def packed_poses(rng: np.random.Generator, specs, radius_m: float, table_size_xy, faces=None,
                 lying_prob: float = 0.25, gap_m: float = 0.003, candidates: int = 64) -> list | None:
    """Start poses that use the table when the objects do not fit the usual region.

    The largest footprints are placed first, each at the free spot nearest the centre among
    ``candidates`` random ones in a disc that starts at ``radius_m`` or at the area the
    footprints need (:data:`PACKING_DENSITY`), whichever is larger, and grows by 2 cm up to the
    table's edges (less :data:`EDGE_MARGIN_M`). ``faces[i]`` turns object i onto one of
    :data:`FACES` first (0: as :func:`initial_poses`). Returns the poses in the order of ``specs``,
    or None when the footprints do not fit on the table.
    """
    faces = faces or [0] * len(specs)
    turned = [_rotation(rng, spec, lying_prob) @ FACES[face % len(FACES)] for spec, face in zip(specs, faces)]
    prints = [_footprint(spec, R) for spec, R in zip(specs, turned)]
    half = np.asarray(table_size_xy, dtype=np.float64) / 2 - EDGE_MARGIN_M
    need = np.sqrt(sum((r + gap_m) ** 2 for *_, r in prints) / PACKING_DENSITY)
    placed: list[tuple[np.ndarray, float]] = []
    spots: dict[int, np.ndarray] = {}
    for i in sorted(range(len(specs)), key=lambda k: -prints[k][2]):  # largest footprint first
        xy = _free_spot(rng, prints[i][2], placed, max(radius_m, need), half, gap_m, candidates)
        if xy is None:
            return None
        placed.append((xy, prints[i][2]))
        spots[i] = xy
    return [_start_pose(R, spots[i], verts, centre) for i, (R, (verts, centre, _)) in enumerate(zip(turned, prints))]


def _free_spot(rng, r: float, placed, region: float, half: np.ndarray, gap_m: float, candidates: int):
    """The free footprint centre nearest the origin among random ones in a growing disc, or None."""
    while True:
        xy = rng.uniform(-1, 1, (candidates, 2)) * region
        ok = (np.hypot(xy[:, 0], xy[:, 1]) <= region) & np.all(np.abs(xy) <= half - r, axis=1)
        for q, rq in placed:
            ok &= np.hypot(*(xy - q).T) >= r + rq + gap_m
        if ok.any():
            free = xy[ok]
            return free[np.argmin(np.hypot(free[:, 0], free[:, 1]))]
        if region > np.hypot(*half):
            return None
        region += 0.02


def sample_surroundings(rng: np.random.Generator) -> tuple[Table, TableCover, tuple, Room]:
    """Random table size, cover (pattern, colours, tile), 1–3 area lights and room colours."""
    table = Table(size_xy=(float(rng.uniform(1.0, 1.6)), float(rng.uniform(0.7, 1.0))),
                  height_m=float(rng.uniform(0.7, 0.8)))
    h = rng.random()
    cover = TableCover(pattern=str(rng.choice(COVER_KINDS)),
                       color_a=_hsv(h, rng.uniform(0, 0.6), rng.uniform(0.3, 0.9)),
                       color_b=_hsv(h + rng.uniform(-0.3, 0.3), rng.uniform(0, 0.7), rng.uniform(0.05, 0.6)),
                       tile_m=float(rng.uniform(0.05, 0.4)), texture_seed=int(rng.integers(1 << 30)),
                       glossy=bool(rng.random() < 0.3))
    lights = []
    for i in range(int(rng.integers(1, 4))):
        kelvin_mix = rng.uniform(0, 1)  # warm (0) to cool (1) white
        colour = np.array([1.0, 0.85 + 0.15 * kelvin_mix, 0.65 + 0.35 * kelvin_mix])
        power = rng.uniform(4, 20) / (i + 1)
        az, dist = rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 1.3)
        pos = (dist * np.cos(az), dist * np.sin(az), rng.uniform(1.0, 1.8))
        kind = "sphere" if rng.random() < 0.25 else "rect"
        size = rng.uniform(0.15, 0.3) if kind == "sphere" else rng.uniform(0.6, 1.2)
        area_ratio = 0.36 / (np.pi * size ** 2) if kind == "sphere" else 0.36 / size ** 2
        lights.append(Light(kind, tuple(float(p) for p in pos),
                            tuple(float(t) for t in rng.uniform(-0.3, 0.3, 3) * [1, 1, 0]),
                            float(size), tuple(float(c) for c in colour * power * area_ratio)))
    g = rng.uniform(0.4, 0.85)
    room = Room(size_xy=(float(rng.uniform(3.0, 5.0)), float(rng.uniform(3.0, 5.0))),
                height_m=float(rng.uniform(2.5, 3.2)),
                wall_color=_hsv(rng.random(), rng.uniform(0, 0.25), g),
                floor_color=_hsv(rng.uniform(0.02, 0.15), rng.uniform(0.2, 0.6), rng.uniform(0.15, 0.5)),
                ceiling_color=_hsv(0.1, 0.05, rng.uniform(0.7, 0.9)))
    return table, cover, tuple(lights), room


def _problem(specs, result, table: Table) -> dict:
    """What is wrong with a settled arrangement: object names under "moving", "off the table",
    "unsupported", pairs under "penetrating"; an empty dict when it is a valid resting scene."""
    names = [str(s.name) for s in specs]
    if not result.settled:
        return {"moving": [names[i] for i in result.restless]}
    half = np.asarray(table.size_xy) / 2
    off = [n for n, T in zip(names, result.poses) if np.any(np.abs(T[:2, 3]) > half - 0.01) or T[2, 3] < -0.05]
    if off:
        return {"off the table": off}
    report = rest_report(specs, result.poses, table.size_xy, TOL_M)
    problem = {}
    if report.max_penetration_m > TOL_M:
        problem["penetrating"] = [f"{a}/{b}" for a, b, _ in report.penetrating_pairs]
    if not all(report.supported):
        problem["unsupported"] = [n for n, ok in zip(names, report.supported) if not ok]
    return problem


def _explain(seed, specs, table: Table, problems: list[dict]) -> str:
    """One line: why every attempt failed and what to change."""
    w, h = table.size_xy
    counts: dict[str, dict[str, int]] = {}
    for problem in problems:
        for kind, what in problem.items():
            for name in what:
                counts.setdefault(kind, {})[name] = counts.setdefault(kind, {}).get(name, 0) + 1
    why = "; ".join(f"{kind}: " + ", ".join(f"{n} ({c}×)" for n, c in sorted(d.items(), key=lambda x: -x[1]))
                    for kind, d in counts.items())
    text = (f"seed {seed}: no settled arrangement of {len(specs)} objects on the {w:.2f} × {h:.2f} m table in "
            f"{len(problems)} attempts ({why or 'no attempt'}); use fewer objects or a larger table")
    never = sorted(n for n, c in counts.get("moving", {}).items() if c >= len(problems) - 1)
    if never:
        text += (f"; {', '.join(never)} never came to rest in the orientations tried (a rounded underside "
                 "rocks on its collision hull): leave it out or give it a flat base")
    return text


def make_scene(seed: int, scene_type: str = "isolated", split: str = "train", objects=None,
               settle_config: SettleConfig | None = None,
               trajectory: TrajectoryConfig | None = None) -> Scene:
    """Build a settled scene from ``seed`` (same seed and arguments -> identical scene).

    Args:
        seed: the scene's seed (>= 0).
        scene_type: ``"isolated"`` or ``"cluttered"``; split: ``"train"`` or ``"test"``.
        objects: specs to place instead of a random choice from the library (each needs
            ``id``, ``name``, ``kind``, ``mesh()``, ``collision_parts()``, ``mass_kg``,
            ``inertia``, ``center_of_mass``, ``size_m``, ``material``/``friction``).
        settle_config: settling tolerances; trajectory: the scene's default viewpoints.

    Raises:
        ValueError: bad arguments (e.g. a test object in a train scene).
        SceneGenerationError: no valid resting arrangement in ``MAX_ATTEMPTS`` tries (a ValueError;
            the message says what kept failing and what to change).
    """
    if scene_type not in SCENE_TYPES or split not in SPLITS:
        raise ValueError(f"scene_type must be in {SCENE_TYPES} and split in {SPLITS}, "
                         f"got {scene_type!r}, {split!r}")
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    rng = np.random.default_rng(int(seed))
    specs = list(objects) if objects is not None else choose_objects(rng, scene_type, split)
    _check_split(specs, split)
    table, cover, lights, room = sample_surroundings(rng)
    radius, faces, problems = REGION_RADIUS_M[scene_type], [0] * len(specs), []
    for attempt in range(MAX_ATTEMPTS):
        poses = (initial_poses(rng, specs, radius) if attempt < LEGACY_ATTEMPTS
                 else packed_poses(rng, specs, radius, table.size_xy, faces))
        if poses is None:
            problems.append({"no room": ["the footprints"]})
            continue
        result = settle(specs, poses, table.size_xy, settle_config)
        problem = _problem(specs, result, table)
        if not problem:
            placed = [PlacedObject(int(s.id), T, i + 1, str(s.name), getattr(s, "material", None))
                      for i, (s, T) in enumerate(zip(specs, result.poses))]
            return Scene(int(seed), scene_type, split, tuple(placed), table, cover, lights, room,
                         trajectory or TrajectoryConfig())
        problems.append(problem)
        if attempt >= LEGACY_ATTEMPTS - 1:
            for i in result.restless:  # drop what kept moving on another face next time
                faces[i] += 1
    raise SceneGenerationError(_explain(seed, specs, table, problems))


def _check_split(specs, split: str) -> None:
    tgt = [s for s in specs if s.kind == "target"]
    if split == "train" and any(getattr(s, "split", "train") == "test" for s in tgt):
        raise ValueError("a train scene may hold only train targets; got test objects "
                         f"{[s.name for s in tgt if s.split == 'test']}")
    if split == "test" and specs and not any(getattr(s, "split", "train") == "test" for s in tgt):
        raise ValueError("a test scene must hold at least one test target")
    ids = [int(s.id) for s in specs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"object ids in a scene must be unique, got {ids}")
