"""The robustness campaign's disturbances on real Drake diagrams, and its quick subset
(benchmarks/bench_robustness.py --quick) as a slow test."""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from ncds_drake.errors import NCDSError
from ncds_drake.systems import load_scenario
from ncds_drake.systems.controller import CartesianImpedanceController
from ncds_drake.systems.joint_noise import JointMeasurementNoise
from ncds_drake.systems.moving_obstacle import PlanarCylinders, PursuingObstacles
from ncds_drake.systems.stations.disturbed import disturbed_station, scale_effort_limit
from ncds_drake.systems.stations.station import build_station
from ncds_drake.systems.table_map import TableMap

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def noise_samples(seed, sigma_q=1e-4, sigma_v=1e-3, seconds=1.0):
    builder = DiagramBuilder()
    state = np.arange(6.0)
    source = builder.AddSystem(ConstantVectorSource(state))
    noise = builder.AddSystem(JointMeasurementNoise(3, 3, sigma_q, sigma_v))
    builder.Connect(source.get_output_port(), noise.get_input_port())
    logger = LogVectorOutput(noise.get_output_port(), builder, 1e-3)
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    noise.seed(context, seed)
    simulator.AdvanceTo(seconds)
    return logger.FindLog(context).data().T - state


def test_joint_noise_has_its_standard_deviations_and_is_seeded():
    e = noise_samples(3)
    assert e.shape == (1001, 6)
    np.testing.assert_allclose(e.std(axis=0), [1e-4] * 3 + [1e-3] * 3, rtol=0.1)
    assert np.all(np.abs(e.mean(axis=0)) < 4 * np.array([1e-4] * 3 + [1e-3] * 3) / np.sqrt(len(e)))
    np.testing.assert_array_equal(e, noise_samples(3))
    assert not np.allclose(e, noise_samples(4))
    assert np.all(noise_samples(3, 0.0, 0.0) == 0.0)


def test_joint_noise_refuses_negative_sigma():
    with pytest.raises(NCDSError, match="standard deviations"):
        JointMeasurementNoise(3, 3, -1e-4)


def pursue(hand, centre, speed, start, stop, seconds, planar=False, keep=((0.0, 0.0, 0.0), -1.0)):
    builder = DiagramBuilder()
    hand_source = builder.AddSystem(ConstantVectorSource(np.asarray(hand, dtype=float)))
    obstacles = builder.AddSystem(PursuingObstacles([centre], period=1e-3, planar=planar))
    builder.Connect(hand_source.get_output_port(), obstacles.get_input_port())
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    obstacles.set_motion(obstacles.GetMyMutableContextFromRoot(context), [centre], speed, start, stop, *keep)
    simulator.AdvanceTo(seconds)
    return obstacles.GetOutputPort("centres").Eval(obstacles.GetMyContextFromRoot(context))


def test_pursuing_obstacle_moves_towards_the_hand_at_its_speed_in_its_window():
    c = pursue([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.2, 0.1, 0.6, 1.0)
    np.testing.assert_allclose(c, [0.1, 0.0, 0.0], atol=1e-9)        # 0.5 s at 0.2 m/s
    c = pursue([0.3, 0.4, 1.0], [0.0, 0.0, 0.0], 0.1, 0.0, 0.5, 1.0, planar=True)
    np.testing.assert_allclose(c, [0.03, 0.04, 0.0], atol=1e-9)      # in the plane only
    c = pursue([0.01, 0.0, 0.0], [0.0, 0.0, 0.0], 0.2, 0.0, 1.0, 1.0)
    np.testing.assert_allclose(c, [0.01, 0.0, 0.0], atol=1e-12)      # stops at the hand


def test_pursuing_obstacle_reports_its_velocity():
    builder = DiagramBuilder()
    hand_source = builder.AddSystem(ConstantVectorSource(np.array([0.0, 1.0, 0.0])))
    obstacles = builder.AddSystem(PursuingObstacles([[0.0, 0.0, 0.0]], period=1e-3))
    builder.Connect(hand_source.get_output_port(), obstacles.get_input_port())
    simulator = Simulator(builder.Build())
    context = obstacles.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    obstacles.set_motion(context, [[0.0, 0.0, 0.0]], 0.15, 0.0, 0.5)
    simulator.AdvanceTo(0.3)
    np.testing.assert_allclose(obstacles.GetOutputPort("velocities").Eval(context), [0.0, 0.15, 0.0], atol=1e-9)
    simulator.AdvanceTo(0.7)                                          # the window has closed
    np.testing.assert_array_equal(obstacles.GetOutputPort("velocities").Eval(context), 0.0)


def test_pursuing_obstacle_keeps_clear_of_the_target():
    c = pursue([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.2, 0.0, 1.0, 1.0, keep=((0.5, 0.0, 0.0), 0.4))
    assert 0.099 < c[0] <= 0.1 + 1e-12


def test_planar_cylinders_are_the_centres_in_skill_coordinates():
    tm = TableMap(scale=0.002, origin=(0.45, 0.0), height=0.03)
    builder = DiagramBuilder()
    centres = builder.AddSystem(ConstantVectorSource(np.r_[tm.to_world(np.array([10.0, -5.0]))]))
    discs = builder.AddSystem(PlanarCylinders(tm, [0.02], [0.01]))
    velocities = builder.AddSystem(ConstantVectorSource(tm.velocity_to_world(np.array([3.0, -1.0]))))
    builder.Connect(centres.get_output_port(), discs.GetInputPort("centres"))
    builder.Connect(velocities.get_output_port(), discs.GetInputPort("velocities"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    (disc,) = discs.GetOutputPort("obstacles").Eval(discs.GetMyContextFromRoot(context))
    np.testing.assert_allclose(disc.center, [10.0, -5.0], atol=1e-9)
    assert disc.radius == pytest.approx(10.0) and disc.margin == pytest.approx(5.0)
    np.testing.assert_allclose(discs.GetOutputPort("velocities").Eval(discs.GetMyContextFromRoot(context)),
                               [3.0, -1.0], atol=1e-9)


def test_halved_effort_limit_is_what_the_controller_clips_to():
    station = build_station(load_scenario("draw_lasa"), None)
    plant = station.plant
    before = CartesianImpedanceController(plant)
    assert scale_effort_limit(plant, 5, 0.5) == pytest.approx(6.0)       # joint 6: 12 → 6 N·m
    after = CartesianImpedanceController(plant)
    q = np.array(station.q0)
    x = np.r_[q, np.zeros(plant.num_velocities())]
    x[plant.num_positions() + 5] = 20.0           # joint 6 spinning: the damping asks for a large torque
    torques = []
    for ctrl in (before, after):
        context = ctrl.CreateDefaultContext()
        ctrl.GetInputPort("plant_state").FixValue(context, x)
        ctrl.GetInputPort("desired_pose").FixValue(context, plant.GetFrameByName("panda_tcp").CalcPoseInWorld(
            plant.CreateDefaultContext()))
        ctrl.GetInputPort("desired_velocity").FixValue(context, np.zeros(6))
        torques.append(ctrl.GetOutputPort("torque").Eval(context)[5])
    assert abs(torques[0]) > 6.0 + 1e-6
    assert abs(torques[1]) == pytest.approx(6.0)
    with pytest.raises(NCDSError, match="actuator must be in"):
        scale_effort_limit(plant, 9, 0.5)


def test_disturbed_station_measures_noisily_and_exports_the_truth():
    scenario = load_scenario("safety_region")
    sphere = dataclasses.replace(scenario.space.obstacles[0], centre=[0.5, 0.1, 0.3])
    scenario = dataclasses.replace(scenario, space=dataclasses.replace(scenario.space, obstacles=[sphere]))
    station = build_station(scenario, None)
    disturbed = disturbed_station(station, 1e-3, 1e-2, moving_obstacles=True)
    diagram = disturbed.station.diagram
    context = diagram.CreateDefaultContext()
    station.plant.SetPositions(station.plant.GetMyMutableContextFromRoot(context), station.q0)
    disturbed.noise.seed(context, 1)
    true_x = diagram.GetOutputPort("true_plant_state").Eval(context)
    measured = diagram.GetOutputPort("plant_state").Eval(context)
    assert 0 < np.abs(measured - true_x).max() < 0.1
    np.testing.assert_allclose(diagram.GetOutputPort("obstacles").Eval(context), station.spheres.centres.ravel())
    p_true = diagram.GetOutputPort("true_tcp_position").Eval(context)
    assert 0 < np.linalg.norm(diagram.GetOutputPort("tcp_position").Eval(context) - p_true) < 0.01


def load_bench():
    sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location("bench_robustness", BENCHMARKS / "bench_robustness.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_quick_campaign_has_no_nan_no_limit_violation_no_entry():
    bench = load_bench()
    records = bench.campaign(quick=True, workers=1, progress=False)
    summary = bench.summary(records)
    assert sum(s["runs"] for s in summary.values()) == len(bench.tasks_for(True))
    for name, s in summary.items():
        assert s["nonfinite_torque_runs"] == 0, name
        assert s["torque_limit_runs"] == 0, (name, s["max_torque_ratio"])
        assert s["joint_limit_runs"] == 0 and s["velocity_limit_runs"] == 0, (name, s)
        assert not s["entries"], (name, s["min_clearance_m"])
    curve = bench.push_curve(records)
    assert [r["magnitude_n"] for r in curve["rows"]] == [0.0, 30.0, 60.0]
    assert curve["rows"][0]["returned"] == 1          # no push: the hand reaches the target


def test_campaign_starts_are_drawn_out_of_contact():
    """A joint-space start 46 mm into the table (run 37's first draw) is in contact and drawn
    again; the station's home configuration is not; the run prepared is contact-free."""
    bench = load_bench()
    built = bench.build("joint_space", -1)
    into_table = np.array(built.station.q0, dtype=float)
    into_table[:7] = [-0.698, 0.869, 0.511, -1.967, -0.405, 2.459, -1.423]
    assert bench.in_contact(built, into_table)
    assert not bench.in_contact(built, built.station.q0)
    task = next(t for t in bench.tasks_for(False) if t[0] == "joint_space" and t[1]["index"] == 37)
    bench.prepare("joint_space", task[1])
    assert not bench.in_contact(built, task[1]["q0"])
    assert not np.allclose(task[1]["q0"][:7], into_table[:7], atol=1e-3)
