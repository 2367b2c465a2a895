"""Conditional skills in Drake: the condition port, the image-conditioned vision_grasp scenario
with the bundled skills, the image encoder trained on a small rendered set, and bad input."""

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from ncds_drake.data.conditional import ConditionalDataset, lasa_target_conditioning
from ncds_drake.data.vision import load_vision_set
from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.skills.conditional import ConditionalSkill
from ncds_drake.skills.plain import Skill
from ncds_drake.systems import load_scenario, simulate
from ncds_drake.systems.conditional_system import ConditionalSkillSystem
from ncds_drake.systems.stations.panda import models_dir
from ncds_drake.systems.stations.vision_scene import (
    OBJECT_POSITIONS_W,
    SceneVariation,
    render_snapshot,
    sample_variation,
)
from ncds_drake.training.conditional import train_conditional_skill
from ncds_drake.training.loop import TrainConfig

SKILLS = models_dir() / "skills"


def vision(duration, **options):
    """The bundled vision_grasp scenario, grasp only unless a drop skill is given."""
    import dataclasses
    sc = load_scenario("vision_grasp")
    return dataclasses.replace(sc, duration=duration, vision=dataclasses.replace(sc.vision, drop_skill="", **options))


@pytest.fixture(scope="module")
def grasp():
    return Skill.load(SKILLS / "vision_grasp.skill")


@pytest.fixture(scope="module")
def target_skill():
    return Skill.load(SKILLS / "lasa_target.skill")


def _vector_diagram(skill, condition, state, connect=True):
    builder = DiagramBuilder()
    sys = builder.AddSystem(ConditionalSkillSystem(skill, rate=100.0))
    x = builder.AddSystem(ConstantVectorSource(np.asarray(state, float)))
    builder.Connect(x.get_output_port(), sys.GetInputPort("state"))
    if connect:
        c = builder.AddSystem(ConstantVectorSource(np.asarray(condition, float)))
        builder.Connect(c.get_output_port(), sys.GetInputPort("condition"))
    return builder.Build(), sys


def test_condition_port_gives_the_skills_velocity(target_skill):
    state, condition = [-20.0, 6.0], [4.0, -3.0]
    diagram, sys = _vector_diagram(target_skill, condition, state)
    sim = Simulator(diagram)
    sim.Initialize()
    sim.AdvanceTo(0.02)
    ctx = sys.GetMyContextFromRoot(sim.get_context())
    assert np.allclose(sys.GetOutputPort("velocity").Eval(ctx), target_skill.velocity(state, condition=condition),
                       atol=1e-5)
    assert np.allclose(sys.GetOutputPort("equilibrium").Eval(ctx), condition, atol=1e-5)


def test_a_live_condition_is_encoded_once_a_frame(target_skill):
    """A target ramping from (4, −3) to (8, −3) over 1 s, read live by a 100 Hz field: every
    update without a frame rate, only at frames k/10 s with ``condition_rate=10`` (the held
    equilibrium is the target of the last frame)."""
    ramp = PiecewisePolynomial.FirstOrderHold([0.0, 1.0], np.array([[4.0, 8.0], [-3.0, -3.0]]))
    for condition_rate in (None, 10.0):
        builder = DiagramBuilder()
        sys = builder.AddSystem(ConditionalSkillSystem(target_skill, rate=100.0, hold="live",
                                                       condition_rate=condition_rate))
        x = builder.AddSystem(ConstantVectorSource(np.array([-20.0, 6.0])))
        builder.Connect(x.get_output_port(), sys.GetInputPort("state"))
        builder.Connect(builder.AddSystem(TrajectorySource(ramp)).get_output_port(), sys.GetInputPort("condition"))
        log = LogVectorOutput(sys.GetOutputPort("equilibrium"), builder, 0.01)
        diagram = builder.Build()
        sim = Simulator(diagram)
        sim.AdvanceTo(0.995)
        data = log.FindLog(sim.get_context())
        updated = np.maximum(data.sample_times() - 0.01, 0.0)   # a sample shows the update one period before
        held = data.data()[0]
        read_at = updated if condition_rate is None else np.floor(updated * condition_rate + 1e-9) / condition_rate
        np.testing.assert_allclose(held, 4.0 + 4.0 * read_at, atol=1e-4)
        assert len(np.unique(np.round(held, 6))) == (99 if condition_rate is None else 10)


def test_missing_condition_is_a_clear_error(target_skill):
    diagram, _ = _vector_diagram(target_skill, None, [0.0, 0.0], connect=False)
    with pytest.raises(RuntimeError, match="condition port is not connected"):
        Simulator(diagram).Initialize()


def test_system_refuses_unconditional_skill(line_skill):
    with pytest.raises(NCDSError, match="needs a task-conditional skill, got a plain skill"):
        ConditionalSkillSystem(line_skill)
    with pytest.raises(NCDSError, match="condition_rate must be a positive number of Hz, got 0"):
        ConditionalSkillSystem(Skill.load(SKILLS / "lasa_target.skill"), hold="live", condition_rate=0.0)
    with pytest.raises(NCDSError, match="hold"):
        ConditionalSkillSystem(Skill.load(SKILLS / "lasa_target.skill"), hold="sometimes")


def test_bundled_vision_skill_classifies_fresh_renders(grasp):
    rng = np.random.default_rng(123)
    for k in range(3):
        image = render_snapshot(sample_variation(rng, k))
        assert int(np.argmax(grasp.classify(image))) == k
        assert np.linalg.norm(grasp.target_for(image)[:3] - grasp.tasks[k].target[:3]) < 0.01


@pytest.mark.parametrize("position", [0, 2])
def test_vision_grasp_runs_and_heads_for_the_right_object(grasp, position):
    r = simulate(vision(2.0, position=position, seed=7), grasp)
    path = np.array(r["tcp_path"])
    obj = np.array(r["object_xy"])
    d = np.linalg.norm(path[:, :2] - obj, axis=1)
    assert r["predicted_at_start"] == position
    assert d[-1] < 0.6 * d[0]                         # two seconds in, well on the way
    others = [np.linalg.norm(path[-1, :2] - p) for k, p in enumerate(OBJECT_POSITIONS_W) if k != position]
    assert d[-1] < min(others)


def test_the_station_camera_sees_what_the_snapshot_scene_renders(grasp):
    """The camera renders its own scene (``add_camera_scene``), posed from the simulated
    plant: pixel for pixel the image of the one-plant snapshot scene the skill was trained
    on, at the start and moved postures; the simulated plant's SceneGraph holds no renderer."""
    from ncds_drake.systems import build_station
    from ncds_drake.systems.stations.vision_scene import RENDERER
    station = build_station(vision(1.0, position=1, seed=2), grasp)
    assert not station.scene_graph.HasRenderer(RENDERER)
    context = station.diagram.CreateDefaultContext()
    plant_context = station.plant.GetMyMutableContextFromRoot(context)
    rng = np.random.default_rng(4)
    for q in (station.q0, station.q0 + np.r_[rng.normal(0, 0.3, 7), 0.02, 0.02]):
        station.plant.SetPositions(plant_context, q)
        image = station.diagram.GetOutputPort("camera_image").Eval(context).data[:, :, :3]
        np.testing.assert_array_equal(image, render_snapshot(station.variation, q))


def test_live_condition_follows_a_moved_object(grasp):
    """The image swapped mid-run for one of position 2: a live skill turns to it, a skill
    conditioned on the first image keeps going to position 0."""
    ends = {}
    for hold in ("live", "first"):
        r = simulate(vision(2.5, position=0, seed=3, hold=hold, swap_time=0.3, swap_position=2), grasp)
        ends[hold] = np.array(r["tcp_path"])[-1, :2]
        assert r["swap"] == {"time": 0.3, "to_position": 2}
    d = lambda xy, k: np.linalg.norm(xy - OBJECT_POSITIONS_W[k])  # noqa: E731
    assert d(ends["live"], 2) < d(ends["live"], 0)
    assert d(ends["first"], 0) < d(ends["first"], 2)


def test_vision_grasp_bad_input(grasp, target_skill, bundled):
    import dataclasses
    with pytest.raises(NCDSError, match="conditions the skill on a camera image"):
        simulate(vision(0.1), bundled["pose"])
    with pytest.raises(NCDSError, match="needs a 6-D pose skill"):
        simulate(vision(0.1), target_skill)
    with pytest.raises(NCDSError, match="position must be 0, 1 or 2"):
        vision(0.1, position=3)
    with pytest.raises(NCDSError, match="field_rate"):
        dataclasses.replace(vision(0.1), field_rate=0.0)


def test_wrong_image_size_through_the_port(grasp):
    """A camera of another size than the skill was trained on stops the run with the shape."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    from ncds_drake.systems.stations.panda import add_table
    from ncds_drake.systems.stations.vision_scene import add_camera
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 1e-3)
    add_table(plant, Parser(plant))
    plant.Finalize()
    camera = add_camera(builder, scene_graph, size=(32, 24))
    sys = builder.AddSystem(ConditionalSkillSystem(grasp, 30.0))
    builder.Connect(camera.color_image_output_port(), sys.GetInputPort("condition"))
    x = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(x.get_output_port(), sys.GetInputPort("state"))
    with pytest.raises(RuntimeError, match=r"shape \(24, 32, 3\)"):
        Simulator(builder.Build()).Initialize()


def test_image_encoder_trains_on_a_small_rendered_set():
    """Ten fresh renders per position, a few epochs: the head and the field train end to end
    (L_vel + L_ε + L_CE) and the classifier separates the positions."""
    vision = load_vision_set()
    rng = np.random.default_rng(5)
    images, labels = [], []
    for k in range(3):
        for _ in range(10):
            images.append(render_snapshot(sample_variation(rng, k)))
            labels.append(k)
    data = ConditionalDataset("small", [_thin(t) for t in vision.grasp], "image", images=np.stack(images),
                              image_labels=np.array(labels))
    torch.manual_seed(0)
    sk = train_conditional_skill(data, FieldConfig(dim=6, hidden=(32,), anchor="target", epsilon=1.0),
                                 TrainConfig(epochs=60, subsample=4, batch_size=64, progress=False), holdout=0.0)
    losses = sk.metadata["loss_history"]
    assert losses[-1] < 0.5 * losses[0]
    assert (sk.classify(np.stack(images)).argmax(1) == np.array(labels)).mean() >= 0.9
    nominal = render_snapshot(SceneVariation.nominal(1))
    assert np.allclose(sk.velocity(sk.tasks[1].target, condition=nominal)[:3], 0.0, atol=0.05)
    assert sk.task_images.shape == (3, 64, 64, 3)                         # one example image per task, kept
    assert [int(np.argmax(sk.classify(sk.condition_of(k)))) for k in range(3)] == [0, 1, 2]


def _thin(task):
    from ncds_drake.data.dataset import Dataset
    keep = slice(None, 3)
    return Dataset(task.name, task.positions[keep], task.velocities[keep], task.times[keep], task.target,
                   task.units, task.orientation)


def test_conditional_skill_file_kinds(tmp_path, target_skill):
    assert isinstance(target_skill, ConditionalSkill)
    assert target_skill.condition_config.kind == "vector"
    assert len(lasa_target_conditioning().tasks) == target_skill.n_tasks


def test_vision_grasp_replay(grasp, tmp_path):
    """With Meshcat: the demos and the true position's grasp point are drawn, the replay is written."""
    from pydrake.geometry import Meshcat
    drop = Skill.load(SKILLS / "vision_drop.skill")
    r = simulate(vision(0.5, position=1, seed=0), grasp, drop=drop, meshcat=Meshcat(port=0), html=tmp_path / "v.html")
    assert (tmp_path / "v.html").stat().st_size > 10000 and r["predicted_at_start"] == 1
