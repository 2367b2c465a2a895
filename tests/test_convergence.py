"""Turning the field towards its target near obstacles (ncds_drake.safety.convergence)."""

from pathlib import Path

import numpy as np
import pytest

from ncds_drake.errors import NCDSError
from ncds_drake.safety.convergence import turned_towards, turning_weight
from ncds_drake.safety.modulation import Cylinder, Sphere, clearance, modulate
from ncds_drake.skills import load_skill
from ncds_drake.systems.modulation_system import ModulationSystem

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"
DATA = Path(__file__).resolve().parent / "data"


def test_the_turn_keeps_the_speed_and_goes_from_f_to_the_target_direction():
    rng = np.random.default_rng(0)
    x, f, target = rng.normal(size=(50, 3)), rng.normal(size=(50, 3)), np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(turned_towards(x, f, target, np.zeros(50)), f, rtol=1e-12, atol=1e-12)
    full = turned_towards(x, f, target, np.ones(50))
    c = (target - x) / np.linalg.norm(target - x, axis=1, keepdims=True)
    np.testing.assert_allclose(full, np.linalg.norm(f, axis=1, keepdims=True) * c, rtol=1e-9, atol=1e-12)
    half = turned_towards(x, f, target, np.full(50, 0.5))
    np.testing.assert_allclose(np.linalg.norm(half, axis=1), np.linalg.norm(f, axis=1), rtol=1e-12)
    a = f / np.linalg.norm(f, axis=1, keepdims=True)
    h = half / np.linalg.norm(half, axis=1, keepdims=True)            # halfway along the great circle
    np.testing.assert_allclose(np.sum(h * a, axis=1), np.sum(h * c, axis=1), rtol=1e-9, atol=1e-12)
    # opposite directions (the saddle's line), a zero velocity and the target itself: f as it is
    f_edge = np.array([[-0.6, -0.8], [0.0, 0.0], [1.0, 0.0]])
    edge = turned_towards(np.array([[0.0, 0.0], [1.0, 1.0], [3.0, 4.0]]), f_edge, np.array([3.0, 4.0]), np.ones(3))
    np.testing.assert_array_equal(edge, f_edge)
    with pytest.raises(NCDSError, match="target must be 2 finite numbers"):
        turned_towards(x[:, :2], f[:, :2], [np.nan, 0.0], np.ones(50))


def test_the_weight_is_one_on_every_boundary_and_fades_away():
    gammas = np.array([[1.0, 2.0, 10.0, 50.0], [30.0, 1.0, 10.0, 80.0]])
    b = turning_weight(gammas, reactivity=1.0)
    np.testing.assert_allclose(b, [1.0, 1.0, 0.01, 1 / 2500])


def test_obstacles_stay_impenetrable_with_the_turn():
    """On the boundary an inward velocity keeps no inward normal part, turned or not."""
    cylinder = Cylinder(center=np.zeros(2), radius=1.0, margin=0.5)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    x = 1.5 * np.stack([np.cos(ang), np.sin(ang)], 1)
    n = x / 1.5
    for f in (-n, -n + 0.4 * np.stack([-n[:, 1], n[:, 0]], 1), np.tile([1.0, 0.3], (24, 1))):
        out = modulate([cylinder], x, f, target=np.array([6.0, 1.0]))
        assert np.all(np.sum(out * n, axis=1) >= -1e-9)


def modulated_ends(skill, steps: int = 1500) -> dict:
    """The obstacle scenario's cylinder on Angle's demo 0 (45 % along it, 40 mm inflated,
    3.0756 mm per skill unit): Euler steps of the modulated field from demo 0's start, as it
    is (key False) and turned towards the target (True): (distance to the target at the end,
    least clearance)."""
    demo = skill.dataset.positions[0]
    scale = 3.0756e-3
    cylinder = Cylinder(center=demo[int(0.45 * (len(demo) - 1))], radius=0.015 / scale, margin=0.025 / scale)
    ends = {}
    for target in (None, skill.target):
        x, least = demo[0].astype(float), np.inf
        for _ in range(steps):
            x = x + 0.01 * modulate([cylinder], x, skill.velocity(x), 1.0, None, target)
            least = min(least, float(clearance([cylinder], x)))
        ends[target is not None] = (float(np.linalg.norm(x - skill.target)), least)
    return ends


def test_a_field_that_stalls_on_its_obstacle_is_freed_by_the_turn():
    """The Angle skill bundled before the radial term (tests/data, the linear chart field):
    as it is, the modulated field stops on the cylinder's upstream boundary; turned towards
    the target first, it goes round and reaches the target, never inside the cylinder."""
    ends = modulated_ends(load_skill(DATA / "angle_linear_chart.skill"))
    assert ends[False][0] > 30.0 and ends[False][1] >= -1e-6     # held on the boundary, ~100 mm off
    assert ends[True][0] < 0.5 and ends[True][1] >= -1e-6        # round the cylinder and home


def test_the_bundled_angle_field_goes_round_its_obstacle():
    """The bundled skill (radial term on) reaches the target round the cylinder, turned or
    not, never inside it."""
    for distance, least in modulated_ends(load_skill(SKILLS / "angle.skill")).values():
        assert distance < 0.5 and least >= -1e-6


def test_the_system_takes_the_target():
    cylinder = Sphere([0.0, 0.0], 1.0)
    system = ModulationSystem([cylinder], 2, target=[5.0, 0.5])
    context = system.CreateDefaultContext()
    x, f = np.array([-1.5, 0.01]), np.array([1.0, 0.0])
    system.GetInputPort("state").FixValue(context, x)
    system.GetInputPort("velocity").FixValue(context, f)
    np.testing.assert_array_equal(system.GetOutputPort("velocity").Eval(context),
                                  modulate([cylinder], x, f, 1.0, None, np.array([5.0, 0.5])))
    with pytest.raises(NCDSError, match="the target must be 2 finite numbers"):
        ModulationSystem([cylinder], 2, target=[1.0, np.inf])
