"""The scripted expert: where it puts a second object into an occupied region, and that it solves
tasks it used to fail (from an official init state: measurement only, never a demo layout)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from wizard_core.sim.scripted import Box, ScriptedExpert


def _expert_with(positions: dict[str, tuple[float, float, float]]) -> ScriptedExpert:
    ex = ScriptedExpert.__new__(ScriptedExpert)  # geometry only: no simulator
    ex.scene = SimpleNamespace(env=SimpleNamespace(objects_dict=dict.fromkeys(positions)),
                               pos=lambda n: np.asarray(positions[n], dtype=float))
    return ex


def test_free_spot_is_the_centre_of_an_empty_region_and_away_from_an_occupant():
    region = Box(np.array([0.0, 0.0, 0.9]), np.array([0.16, 0.16, 0.91]))
    ex = _expert_with({"pot_1": (0.5, 0.5, 0.9), "pot_2": (0.3, 0.3, 0.9)})
    assert ex.free_spot("pot_1", region) is None  # nothing in the region: aim at its centre
    ex = _expert_with({"pot_1": (0.5, 0.5, 0.9), "pot_2": (0.04, 0.05, 0.9)})
    spot = ex.free_spot("pot_1", region)
    # inside the region, `margin` from its edges, in the corner farthest from pot_2
    assert np.all(spot >= 0.035 - 1e-9) and np.all(spot <= 0.16 - 0.035 + 1e-9)
    assert np.allclose(spot, [0.125, 0.125])
    assert np.linalg.norm(spot - np.array([0.04, 0.05])) > 0.1


@pytest.mark.sim
@pytest.mark.parametrize("task_id", ["libero_object/07", "libero_10/08"])
def test_scripted_expert_solves(task_id):
    """The milk carton (swept into the basket's rim before) and both moka pots on the stove
    (the second was put on top of the first)."""
    from wizard_core.sim.config import SimConfig
    from wizard_core.sim.env import LiberoSim
    from wizard_core.sim.libero_setup import load_init_states, parse_task_id

    task = parse_task_id(task_id)
    with LiberoSim(task, SimConfig(image_size=32)) as sim:
        tr = ScriptedExpert(sim).run(init_state=load_init_states(task)[0])
    assert tr.success, tr.reason
    assert 0 < len(tr.actions) <= 600
