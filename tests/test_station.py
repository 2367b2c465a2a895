"""The station and the skill chain, one piece at a time: real plant, real trained skill."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ncds_drake.errors import NCDSError
from ncds_drake.systems import TableMap, VelocityFieldSystem, add_skill_chain, build_station, load_scenario, simulate
from ncds_drake.systems.stations.scenario import Cylinder, Planar, Pose, Scenario, Sphere


def test_table_map_round_trip():
    tm = TableMap.centred([-50.0, -5.0], [0.0, 45.0], centre_W=(0.5, 0.1), width=0.15, yaw=0.3)
    x = np.array([[-20.0, 10.0], [0.0, 0.0]])
    np.testing.assert_allclose(tm.to_skill(tm.to_world(x)), x, atol=1e-12)
    assert tm.to_world(x).shape == (2, 3)
    np.testing.assert_allclose(np.linalg.norm(tm.velocity_to_world(np.array([10.0, 0.0]))), 10 * tm.scale)
    with pytest.raises(NCDSError, match="scale"):
        TableMap(scale=0.0)


def test_the_station_exports_its_named_ports(line_skill):
    station = build_station("draw_lasa", line_skill)
    d = station.diagram
    outputs = {d.get_output_port(i).get_name() for i in range(d.num_output_ports())}
    inputs = {d.get_input_port(i).get_name() for i in range(d.num_input_ports())}
    assert outputs == {"plant_state", "tcp_pose", "tcp_position"} and inputs == {"actuation"}
    assert d.GetOutputPort("plant_state").size() == station.plant.num_multibody_states()
    assert d.GetInputPort("actuation").size() == station.plant.num_actuated_dofs()
    # the start: the TCP at the skill's start, by inverse kinematics
    context = station.plant.CreateDefaultContext()
    station.plant.SetPositions(context, station.q0)
    p = station.plant.GetFrameByName("panda_tcp").CalcPoseInWorld(context).translation()
    np.testing.assert_allclose(p, station.skill_map.to_world(station.x_start), atol=2e-4)


def test_a_user_wires_their_own_controller_to_the_station(line_skill):
    """The station alone, in the user's Diagram: zero torque, the arm sags under gravity."""
    station = build_station("draw_lasa", line_skill)
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(station.plant.num_actuated_dofs())))
    builder.Connect(zero.get_output_port(), station.diagram.GetInputPort("actuation"))
    simulator = Simulator(builder.Build())
    station.plant.SetPositions(station.plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()),
                               station.q0)
    z0 = station.diagram.GetOutputPort("tcp_position").Eval(
        station.diagram.GetMyContextFromRoot(simulator.get_context()))[2]
    simulator.AdvanceTo(0.3)
    z1 = station.diagram.GetOutputPort("tcp_position").Eval(
        station.diagram.GetMyContextFromRoot(simulator.get_context()))[2]
    assert z1 < z0 - 0.005


def test_the_chain_on_top_draws_toward_the_target(line_skill):
    result = simulate(dataclasses.replace(load_scenario("draw_lasa"), duration=1.5), line_skill)
    path = np.array(result["tcp_path"])
    tm = TableMap.centred(*line_skill.dataset.bounds(), centre_W=(0.45, 0.0), width=0.15)
    skill_path = tm.to_skill(path)
    d = np.linalg.norm(skill_path - line_skill.target, axis=1)
    assert d[-1] < 0.8 * d[0]                      # it moved toward the target
    step = skill_path[-1] - skill_path[len(skill_path) // 2]
    v = line_skill.velocity(skill_path[len(skill_path) // 2])
    assert step @ v / (np.linalg.norm(step) * np.linalg.norm(v)) > 0.9   # along the field
    assert abs(path[:, 2] - tm.to_world(line_skill.target)[2]).max() < 0.01   # height held


def test_the_chain_names_its_systems(line_skill):
    station = build_station("obstacle", line_skill)
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    chain = add_skill_chain(builder, station, line_skill)
    assert set(chain.systems) == {"skill_state", "skill", "modulation", "command", "controller"}
    assert chain.systems["skill"].get_input_port().get_name() == "state"
    assert {"state", "velocity", "saturated", "update_seconds"} <= set(chain.ports)


def test_skill_of_wrong_dimension(pose_latent):
    with pytest.raises(NCDSError, match="needs a planar skill .* D=6"):
        build_station("draw_lasa", pose_latent)
    with pytest.raises(NCDSError, match="6-D pose skill"):
        build_station("full_pose", pose_latent.latent)


def test_obstacle_on_the_start_is_refused(line_skill):
    scenario = Scenario(space=Planar(obstacles=[Cylinder(radius=0.03, on_demo=0.0)]))
    with pytest.raises(NCDSError, match="start"):
        simulate(scenario, line_skill, 0.1)


def test_start_out_of_reach(line_skill):
    with pytest.raises(NCDSError, match="out of the Panda's reach"):
        build_station(Scenario(space=Planar(centre=[1.6, 0.0])), line_skill)


def test_bad_scenario_numbers_are_refused():
    with pytest.raises(NCDSError, match="radius and height > 0"):
        Scenario(space=Planar(obstacles=[Cylinder(radius=-0.01)]))
    # an obstacle placed beyond its demonstration (found by tests/test_fuzz.py: -2 was an IndexError)
    with pytest.raises(NCDSError, match=r"obstacle 0 on_demo must be a fraction in \[0, 1\].*got 1.5"):
        Scenario(space=Planar(obstacles=[Cylinder(on_demo=1.5)]))
    with pytest.raises(NCDSError, match=r"obstacle 0 on_demo must be a fraction in \[0, 1\].*got -2.0"):
        Scenario(space=Pose(obstacles=[Sphere(on_demo=-2.0)]))
    Scenario(space=Pose(obstacles=[Sphere(centre=[0.4, 0.0, 0.3], on_demo=-2.0)]))   # a centre needs no on_demo
    with pytest.raises(NCDSError, match="duration must be a positive"):
        Scenario(duration=0.0)


def test_field_system_holds_the_velocity_and_stops_on_nan(line_skill):
    x = np.array([20.0, 30.0])
    for state, ok in ((x, True), (np.array([np.nan, 0.0]), False)):
        builder = DiagramBuilder()
        src = builder.AddSystem(ConstantVectorSource(state))
        field = builder.AddSystem(VelocityFieldSystem(line_skill, rate=100.0))
        builder.Connect(src.get_output_port(), field.get_input_port())
        simulator = Simulator(builder.Build())
        if ok:
            simulator.AdvanceTo(0.05)
            ctx = field.GetMyContextFromRoot(simulator.get_context())
            np.testing.assert_allclose(field.GetOutputPort("velocity").Eval(ctx), line_skill.velocity(x), rtol=1e-6)
        else:
            with pytest.raises(RuntimeError, match="NaN or inf"):
                simulator.AdvanceTo(0.05)
    with pytest.raises(NCDSError, match="rate"):
        VelocityFieldSystem(line_skill, rate=0.0)
