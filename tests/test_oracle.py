"""The ground-truth oracle grasps every test object alone on the table (issue 13's bar: 2 of 3)."""

from __future__ import annotations

import pytest

from sim.objects import targets

TEST_OBJECTS = [s.name for s in targets("test")]


@pytest.mark.slow
@pytest.mark.parametrize("name", TEST_OBJECTS)
def test_oracle_grasps_each_test_object_at_least_twice_in_three_scenes(name):
    pytest.importorskip("mitsuba")
    from envs.paper_table import per_object_oracle

    kinds = per_object_oracle("mujoco", tries=3, names=[name], progress=False)[name]
    assert kinds.count("success") >= 2, kinds
