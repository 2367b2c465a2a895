"""The Drake station end to end: real plant, real trained skill, short simulations."""

import numpy as np
import pytest

from ncds_drake.errors import NCDSError
from ncds_drake.systems.scenario import ObstacleSpec, Scenario, load_scenario, scenario_names
from ncds_drake.systems.simulate import run
from ncds_drake.systems.station import build_station
from ncds_drake.systems.table_map import TableMap


def test_table_map_round_trip():
    tm = TableMap.centred([-50.0, -5.0], [0.0, 45.0], centre_W=(0.5, 0.1), width=0.15, yaw=0.3)
    x = np.array([[-20.0, 10.0], [0.0, 0.0]])
    np.testing.assert_allclose(tm.to_skill(tm.to_world(x)), x, atol=1e-12)
    assert tm.to_world(x).shape == (2, 3)
    np.testing.assert_allclose(np.linalg.norm(tm.velocity_to_world(np.array([10.0, 0.0]))), 10 * tm.scale)
    with pytest.raises(NCDSError, match="scale"):
        TableMap(scale=0.0)


def test_scenarios_load():
    assert {"draw_lasa", "push_recovery", "obstacle"} <= set(scenario_names())
    assert load_scenario("obstacle").obstacles[0].on_demo == pytest.approx(0.45)
    with pytest.raises(NCDSError, match="unknown scenario"):
        load_scenario("juggle")


def test_draw_moves_along_the_field_toward_the_target(line_skill):
    station = build_station(line_skill, Scenario(duration=1.5))
    names = {station.diagram.GetSubsystemByName(n).get_name() for n in
             ("end_effector_state", "velocity_field", "end_effector_command", "controller")}
    assert len(names) == 4
    field = station.diagram.GetSubsystemByName("velocity_field")
    assert field.get_input_port().get_name() == "state" and field.get_input_port().size() == 2
    assert field.get_output_port().get_name() == "velocity"
    result = run(station)
    path = np.array(result["tcp_path"])
    skill_path = station.table_map.to_skill(path)
    target = line_skill.target
    d = np.linalg.norm(skill_path - target, axis=1)
    assert d[-1] < 0.8 * d[0]                      # it moved toward the target
    step = skill_path[-1] - skill_path[len(skill_path) // 2]
    v = line_skill.velocity(skill_path[len(skill_path) // 2])
    assert step @ v / (np.linalg.norm(step) * np.linalg.norm(v)) > 0.9   # along the field
    assert abs(path[:, 2] - station.table_map.to_world(target)[2]).max() < 0.01   # height held
    assert result["real_time_factor"] > 0


def test_skill_of_wrong_dimension(line_skill):
    from ncds_drake.data import load_dataset
    from ncds_drake.fields.config import FieldConfig
    from ncds_drake.training.loop import TrainConfig
    from ncds_drake.training.plain import train_skill
    skill4 = train_skill(load_dataset("lasa:Line,Sine"), FieldConfig(dim=4, hidden=(8,)),
                         TrainConfig(epochs=1, subsample=50, progress=False))
    with pytest.raises(NCDSError, match="D=4"):
        build_station(skill4, Scenario())


def test_obstacle_on_the_start_is_refused(line_skill):
    scenario = Scenario(obstacles=[ObstacleSpec(radius=0.03, on_demo=0.0)])
    with pytest.raises(NCDSError, match="start"):
        build_station(line_skill, scenario)


def test_start_out_of_reach(line_skill):
    with pytest.raises(NCDSError, match="out of the Panda's reach"):
        build_station(line_skill, Scenario(centre=[1.6, 0.0]))


def test_bad_obstacle_size(line_skill):
    with pytest.raises(NCDSError, match="radius"):
        build_station(line_skill, Scenario(obstacles=[ObstacleSpec(radius=-0.01)]))


def test_field_system_holds_the_velocity_and_stops_on_nan(line_skill):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from ncds_drake.systems.field_system import VelocityFieldSystem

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
            np.testing.assert_allclose(field.get_output_port().Eval(ctx), line_skill.velocity(x), rtol=1e-6)
        else:
            with pytest.raises(RuntimeError, match="NaN or inf"):
                simulator.AdvanceTo(0.05)
    with pytest.raises(NCDSError, match="rate"):
        VelocityFieldSystem(line_skill, rate=0.0)
