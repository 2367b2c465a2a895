"""Every bundled scenario loads from its YAML and runs for 1 s with a bundled skill; an
edited copy (another start, another obstacle, another placement) runs without code."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ncds_drake.errors import NCDSError
from ncds_drake.systems import load_scenario, scenario_names, simulate
from ncds_drake.systems.stations.scenario import SCENARIO_DIR, Joint, Planar, Pose

SKILL_OF = {"draw_lasa": "angle", "push_recovery": "angle", "obstacle": "angle", "full_pose": "pose",
            "joint_space": "panda_v", "safety_region": "reach", "vision_grasp": "vision_grasp"}


def test_the_seven_scenarios_are_bundled():
    assert set(scenario_names()) == set(SKILL_OF)
    spaces = {n: type(load_scenario(n).space) for n in SKILL_OF}
    assert spaces == {"draw_lasa": Planar, "push_recovery": Planar, "obstacle": Planar, "full_pose": Pose,
                      "joint_space": Joint, "safety_region": Pose, "vision_grasp": Pose}


@pytest.mark.parametrize("name", sorted(SKILL_OF))
def test_each_scenario_runs_for_one_second(name, bundled):
    scenario = dataclasses.replace(load_scenario(name), compile=False)     # eager: the test is about wiring
    r = simulate(scenario, bundled[SKILL_OF[name]], duration=1.0)
    path = np.array(r["tcp_path"])
    assert r["scenario"] == name and r["duration"] == 1.0 and path.shape == (101, 3)
    assert np.all(np.isfinite(path)) and np.linalg.norm(path[-1] - path[0]) > 0.005     # the hand moved
    assert np.all(np.linalg.norm(np.diff(path, axis=0), axis=1) < 0.02)                # and did not jump


def edited(name: str, tmp_path: Path, old: str, new: str) -> Path:
    text = (SCENARIO_DIR / f"{name}.yaml").read_text()
    assert old in text
    path = tmp_path / f"my_{name}.yaml"
    path.write_text(text.replace(old, new))
    return path


def test_an_edited_copy_with_another_start_and_placement_runs(tmp_path, bundled):
    path = edited("draw_lasa", tmp_path, "start_demo: 0", "start_demo: 3\nstart_offset: [2.0, -1.0]")
    path.write_text(path.read_text().replace("centre: [0.45, 0.0]", "centre: [0.5, 0.12]"))
    r = simulate(path, bundled["angle"], duration=0.5)
    demo = np.array(r["mapped_demo"])                  # demo 3, placed on the table around (0.5, 0.12)
    box_centre = 0.5 * (demo.min(axis=0) + demo.max(axis=0))
    assert np.allclose(demo[-1], r["mapped_target"]) and abs(box_centre[1] - 0.12) < 0.05
    start = np.array(r["tcp_path"][0])                 # the hand starts at demo 3's start + the offset
    np.testing.assert_allclose(start[:2], demo[0, :2] + r["scale_m_per_unit"] * np.array([2.0, -1.0]), atol=2e-3)


def test_an_edited_copy_with_another_obstacle_goes_around_it(tmp_path, bundled):
    path = edited("obstacle", tmp_path, "on_demo: 0.45", "on_demo: 0.3")
    r = simulate(path, bundled["angle"], duration=3.0)
    assert r["min_clearance_m"] > 0.0
    other = simulate("obstacle", bundled["angle"], duration=0.1)
    assert r["mapped_demo"] == other["mapped_demo"]


def test_an_edited_safety_region_moves_its_sphere(tmp_path, bundled):
    path = edited("safety_region", tmp_path, "      weight: 10.0", "      weight: 10.0\n      schedule: [[0.2, 0.5, 0.1, 0.3]]")
    scenario = dataclasses.replace(load_scenario(path), compile=False)
    r = simulate(scenario, bundled["reach"], duration=0.4)
    obstacle = np.array(r["obstacle_path"])
    assert np.allclose(obstacle[-1], [0.5, 0.1, 0.3]) and not np.allclose(obstacle[0], obstacle[-1])
    assert not r["entered_obstacle"]


@pytest.mark.parametrize("text, match", [
    ("name: x\nspeed: 2\n", "unknown to the schema"),
    ("name: x\nduration: fast\n", "not a valid scenario"),
    ("name: x\nduration: -1\n", "duration must be a positive"),
    ("name: x\nspace: !Planar\n  centre: [0.4]\n", "world .x, y."),
    ("name: x\nspace: !Pose\n  obstacles:\n    - {radius: 0}\n", "radius must be a positive"),
    ("name: x\nspace: !Hexapod {}\n", "not a valid scenario"),
])
def test_bad_yaml_is_one_clear_error(tmp_path, text, match):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(NCDSError, match=match):
        load_scenario(path)


def test_unknown_scenario_names_the_bundled_ones():
    with pytest.raises(NCDSError, match="unknown scenario 'juggle'.*draw_lasa"):
        load_scenario("juggle")
