"""Backends behind the env and the trials: ``sim`` (default) and ``real``.

Both implement :class:`grasping.trials.GraspTable` plus ``reset(seed)``, ``view()`` and ``close()``;
the env and ``scripts/grasp_trials.py`` see nothing else.
"""

from __future__ import annotations

import dataclasses

BACKENDS = ("sim", "real")

#: The simulated cell camera's image (width, height), 16:9 like TransCG's 1280×720. At the 0.70 m
#: view a small object needs this many pixels: at 320×180 the oracle grasped the PP cup alone 1 of
#: 3 times and cleared 36 of 38 attempts in the paper run; at 640×360, 3 of 3 and 36 of 36
#: (docs/trials.md). The D435-like sensor's IR is 640×360 either way.
SIM_IMAGE_SIZE = (640, 360)


def make_backend(name: str, config):
    """Build the backend ``name`` from its config (``SimBackendConfig`` or ``RealBackendConfig``)."""
    if name == "sim":
        from envs.backends.sim import SimBackend

        return SimBackend(config)
    if name == "real":
        from envs.backends.real import RealBackend

        return RealBackend(config)
    raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")


def backend_from_options(name: str, *, real_config=None, execute: bool = False, num_objects=None,
                         object_names=None, drop_xyz=None, home_joints=None, T_world_tracker=None,
                         guarded_retry_m=None, guarded_approach_n=None, guarded_recenter_m=None,
                         preshape_margin_m=None, **sim_options):
    """A backend from the env's plain options, and its camera image size (width, height).

    ``sim_options`` are :class:`envs.backends.sim.SimBackendConfig` fields; ``real_config`` (a
    config file path) and ``execute`` are for the real backend, which takes ``num_objects`` as
    the count the operator placed (default 8). ``drop_xyz`` (world, metres) overrides where
    grasped objects are released (both backends); ``home_joints`` (6,) and ``T_world_tracker``
    (4×4) override the real config file's ``cell`` (checked against its workspace).
    ``guarded_retry_m``, ``guarded_approach_n`` and ``guarded_recenter_m`` (sim) set those
    ``ExecuteConfig`` fields of the sim's execution. ``preshape_margin_m`` (metres, both backends)
    sets how much wider than the grasp the gripper opens before the approach
    (``ExecuteConfig.preshape_margin_m``): the planner checks the fingers at that opening, so the two
    must be the same number (``--planner preshape_margin_m=M`` sets both).
    """
    preshape = {} if preshape_margin_m is None else {"preshape_margin_m": float(preshape_margin_m)}
    guards = {k: v for k, v in (("guarded_retry_m", guarded_retry_m), ("guarded_approach_n", guarded_approach_n),
                                ("guarded_recenter_m", guarded_recenter_m)) if v is not None}
    if name == "real":
        if guards:
            raise ValueError(f"{', '.join(guards)} needs the sim backend: the real arm offers no guarded move yet")
        from envs.backends.real import RealBackendConfig

        count = num_objects if isinstance(num_objects, int) else (num_objects or (8, 8))[-1]
        tracker = None if T_world_tracker is None else tuple(map(tuple, T_world_tracker))
        real = RealBackendConfig(
            config_path=real_config, execute=execute, num_objects=int(count),
            drop_xyz_m=None if drop_xyz is None else tuple(drop_xyz),
            home_joints=None if home_joints is None else tuple(home_joints), T_world_tracker=tracker)
        if preshape:
            real = dataclasses.replace(real, execute_config=dataclasses.replace(real.execute_config, **preshape))
        backend = make_backend("real", real)
        return backend, tuple(backend.real_config.camera.color_size)
    if execute:
        raise ValueError("execute applies to backend='real' only")
    if home_joints is not None or T_world_tracker is not None:
        raise ValueError("home_joints and T_world_tracker apply to backend='real' only")
    from envs.backends.sim import SimBackendConfig

    if drop_xyz is not None:
        sim_options["drop_xyz"] = tuple(drop_xyz)
    config = SimBackendConfig(num_objects=num_objects, object_names=None if object_names is None else tuple(object_names),
                              **sim_options)
    if guards or preshape:
        config = dataclasses.replace(config, execute=dataclasses.replace(config.execute, **guards, **preshape))
    return make_backend(name, config), tuple(config.image_size)
