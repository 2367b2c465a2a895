"""The bundled assets in models/ load in Drake and carry the published Panda numbers."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

MODELS = Path(__file__).parent.parent / "models"
PANDA_URL = "package://ncds_drake_models/panda/panda_arm_hand.urdf"
Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
PI2 = np.pi / 2

# panda_facts.md: joint origin (xyz, rpy) in the parent frame.
JOINT_ORIGINS = {
    "panda_joint1": ([0, 0, 0.333], [0, 0, 0]),
    "panda_joint2": ([0, 0, 0], [-PI2, 0, 0]),
    "panda_joint3": ([0, -0.316, 0], [PI2, 0, 0]),
    "panda_joint4": ([0.0825, 0, 0], [PI2, 0, 0]),
    "panda_joint5": ([-0.0825, 0.384, 0], [-PI2, 0, 0]),
    "panda_joint6": ([0, 0, 0], [PI2, 0, 0]),
    "panda_joint7": ([0.088, 0, 0], [PI2, 0, 0]),
    "panda_joint8": ([0, 0, 0.107], [0, 0, 0]),
    "panda_hand_joint": ([0, 0, 0], [0, 0, -np.pi / 4]),
    "panda_finger_joint1": ([0, 0, 0.0584], [0, 0, 0]),
    "panda_finger_joint2": ([0, 0, 0.0584], [0, 0, 0]),
}

# panda_facts.md: mass, com, (ixx, ixy, ixz, iyy, iyz, izz) about the com.
INERTIALS = {
    "panda_link0": (2.92, [-0.025566, -2.88e-05, 0.057332],
                    [0.00782229, -1.5619e-05, -0.00126006, 0.0109028, 1.0823e-05, 0.0102356]),
    "panda_link1": (2.74, [0, -0.0324958, -0.0675818],
                    [0.0180417, 0, 0, 0.0159136, 0.00467584, 0.00620691]),
    "panda_link2": (2.74, [0, -0.06861, 0.0322285],
                    [0.0182856, 0, 0, 0.00621358, -0.00472844, 0.0161514]),
    "panda_link3": (2.38, [0.0469893, 0.0316374, -0.031704],
                    [0.00771377, -0.00248491, -0.00332148, 0.00989108, -0.00217796, 0.00811724]),
    "panda_link4": (2.38, [-0.0360446, 0.0336853, 0.031882],
                    [0.00799664, 0.00347096, -0.00241223, 0.00825391, 0.00235774, 0.0102515]),
    "panda_link5": (2.74, [0, 0.0610427, -0.104176],
                    [0.0303714, 6.5028e-07, -1.0513e-05, 0.0288753, -0.00775653, 0.00444134]),
    "panda_link6": (1.55, [0.0510509, 0.009108, 0.0106343],
                    [0.00303336, -0.000437277, 0.000629257, 0.0040448, 0.000130472, 0.00558234]),
    "panda_link7": (0.54, [0.0109695, 0.0107965, 0.0650411],
                    [0.000888869, -0.000122391, 3.987e-05, 0.000888001, -9.3383e-05, 0.000717683]),
    "panda_hand": (0.73, [0, 0.0015244, 0.0275912],
                   [0.0027856, 0, 0, 0.000400033, 0, 0.00256378]),
    "panda_leftfinger": (0.1, [0, 0.0145644, 0.0227941],
                         [3.0122e-05, 0, 0, 2.9587e-05, 0, 6.9513e-06]),
    # Mirror image of the left finger in the hand's y = 0 plane.
    "panda_rightfinger": (0.1, [0, -0.0145644, 0.0227941],
                          [3.0122e-05, 0, 0, 2.9587e-05, 0, 6.9513e-06]),
}

ROTOR_INERTIA = [6.057e-5, 6.057e-5, 4.625e-5, 4.625e-5, 2.055e-5, 2.055e-5, 2.055e-5]


def _builder(time_step=1e-3):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(MODELS / "package.xml"))
    return builder, plant, scene_graph, parser


def _add_panda(plant, parser):
    (panda,) = parser.AddModels(url=PANDA_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0", panda))
    return panda


@pytest.fixture(scope="module")
def panda():
    """A finalized plant holding only the Panda, and a context at the home posture."""
    _, plant, _, parser = _builder()
    instance = _add_panda(plant, parser)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, instance, np.r_[Q_HOME, 0.0, 0.0])
    return plant, instance, context


def test_package_resolves_to_models_folder():
    _, _, _, parser = _builder()
    assert Path(parser.package_map().GetPath("ncds_drake_models")).resolve() == MODELS.resolve()


def test_panda_dofs_and_actuators(panda):
    plant, instance, _ = panda
    assert plant.num_positions() == 9
    assert plant.num_velocities() == 9
    assert plant.num_actuators() == 9
    names = [plant.get_joint(j).name() for j in plant.GetJointIndices(instance)]
    for name in JOINT_ORIGINS:
        assert name in names


def test_panda_joint_origins_match_published_values(panda):
    plant, instance, _ = panda
    for name, (xyz, rpy) in JOINT_ORIGINS.items():
        X_PF = plant.GetJointByName(name, instance).frame_on_parent().GetFixedPoseInBodyFrame()
        expected = RigidTransform(RollPitchYaw(rpy), xyz)
        assert X_PF.IsNearlyEqualTo(expected, 1e-12), name


def test_panda_joint_limits(panda):
    plant, instance, _ = panda
    j4 = plant.GetJointByName("panda_joint4", instance)
    assert j4.position_lower_limits()[0] == pytest.approx(-3.0718)
    assert j4.position_upper_limits()[0] == pytest.approx(-0.0698)
    j6 = plant.GetJointByName("panda_joint6", instance)
    assert j6.position_lower_limits()[0] == pytest.approx(-0.0175)
    assert j6.position_upper_limits()[0] == pytest.approx(3.7525)
    assert j6.velocity_upper_limits()[0] == pytest.approx(2.610)
    assert plant.GetJointByName("panda_joint1", instance).velocity_upper_limits()[0] == pytest.approx(2.1750)
    for finger in ("panda_finger_joint1", "panda_finger_joint2"):
        joint = plant.GetJointByName(finger, instance)
        assert joint.position_lower_limits()[0] == 0.0
        assert joint.position_upper_limits()[0] == pytest.approx(0.04)


def test_panda_actuators_effort_rotor_inertia_gear_ratio(panda):
    plant, instance, _ = panda
    for i in range(7):
        actuator = plant.GetJointActuatorByName(f"panda_motor_{i + 1}", instance)
        assert actuator.joint().name() == f"panda_joint{i + 1}"
        assert actuator.default_rotor_inertia() == pytest.approx(ROTOR_INERTIA[i], rel=1e-12)
        assert actuator.default_gear_ratio() == 100.0
        assert actuator.effort_limit() == (87.0 if i < 4 else 12.0)
    assert plant.GetJointActuatorByName("panda_motor_1", instance).default_rotor_inertia() == 6.057e-5
    for i in (1, 2):
        assert plant.GetJointActuatorByName(f"panda_finger_motor_{i}", instance).effort_limit() == 20.0


def test_panda_masses_and_inertias_match_published_values(panda):
    plant, instance, _ = panda
    arm_mass = sum(plant.GetBodyByName(f"panda_link{i}", instance).default_mass() for i in range(8))
    assert arm_mass == pytest.approx(2.92 + 2.74 + 2.74 + 2.38 + 2.38 + 2.74 + 1.55 + 0.54, abs=1e-6)
    total = sum(plant.get_body(b).default_mass() for b in plant.GetBodyIndices(instance))
    assert total == pytest.approx(17.99 + 0.73 + 2 * 0.1, abs=1e-6)
    for name in ("panda_link8", "panda_tcp"):
        assert plant.GetBodyByName(name, instance).default_mass() == 0.0
    for name, (mass, com, (ixx, ixy, ixz, iyy, iyz, izz)) in INERTIALS.items():
        M_BBo_B = plant.GetBodyByName(name, instance).default_spatial_inertia()
        assert M_BBo_B.get_mass() == pytest.approx(mass, abs=1e-12), name
        np.testing.assert_allclose(M_BBo_B.get_com(), com, atol=1e-12, err_msg=name)
        I_BBcm = M_BBo_B.Shift(M_BBo_B.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
        expected = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        np.testing.assert_allclose(I_BBcm, expected, atol=1e-12, err_msg=name)


def test_panda_home_posture_forward_kinematics(panda):
    plant, instance, context = panda
    X_WF = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("panda_link8", instance))
    # Known Panda forward kinematics: flange at about (0.307, 0, 0.590) at q_home.
    np.testing.assert_allclose(X_WF.translation(), [0.307, 0.0, 0.590], atol=1e-3)

    X_WH = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("panda_hand", instance))
    assert X_WH.rotation().matrix()[:, 2] @ [0, 0, 1] < -0.99
    # Computed: p_WH = (0.3069, 0.0000, 0.5903), the same point as the flange.
    x, y, z = X_WH.translation()
    assert 0.25 < x < 0.6 and abs(y) < 0.05 and 0.3 < z < 0.7

    # Computed: p_WTcp = (0.3069, 0.0000, 0.4869), 0.1034 m below the hand origin.
    X_WT = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("panda_tcp", instance))
    np.testing.assert_allclose(X_WT.translation(), X_WH.translation() - [0, 0, 0.1034], atol=1e-9)


def test_panda_home_posture_has_no_self_collision():
    builder, plant, scene_graph, parser = _builder()
    instance = _add_panda(plant, parser)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    for fingers in (0.0, 0.04):
        plant.SetPositions(plant_context, instance, np.r_[Q_HOME, fingers, fingers])
        query = plant.get_geometry_query_input_port().Eval(plant_context)
        assert query.ComputePointPairPenetration() == []


def test_scene_models_parse_and_finalize():
    builder, plant, scene_graph, parser = _builder()
    _add_panda(plant, parser)
    for name in ("table", "obstacles/sphere", "obstacles/cylinder", "obstacles/box"):
        assert len(parser.AddModels(url=f"package://ncds_drake_models/scene/{name}.sdf")) == 1
    plant.Finalize()
    assert not plant.GetBodyByName("table_top").is_floating_base_body()
    for name in ("sphere_obstacle", "cylinder_obstacle", "box_obstacle"):
        assert plant.GetBodyByName(name).is_floating_base_body()
    inspector = scene_graph.model_inspector()
    assert inspector.num_geometries() > 0
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    # The table top is at z = 0 under the workspace: a point just above it is clear of it,
    # one just below is inside it.
    plant_context = plant.GetMyContextFromRoot(context)
    query = plant.get_geometry_query_input_port().Eval(plant_context)
    table_ids = [
        g for g in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(plant.GetBodyByName("table_top").index()))
        if inspector.GetProximityProperties(g) is not None
    ]
    above = [d for d in query.ComputeSignedDistanceToPoint([0.5, 0.0, 0.01]) if d.id_G in table_ids]
    below = [d for d in query.ComputeSignedDistanceToPoint([0.5, 0.0, -0.01]) if d.id_G in table_ids]
    assert above[0].distance == pytest.approx(0.01)
    assert below[0].distance == pytest.approx(-0.01)


def test_free_fall_simulation_stays_finite():
    builder, plant, _, parser = _builder(time_step=1e-3)
    instance = _add_panda(plant, parser)
    parser.AddModels(url="package://ncds_drake_models/scene/table.sdf")
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    plant.SetPositions(plant_context, instance, np.r_[Q_HOME, 0.0, 0.0])
    # Actuation left unconnected: zero torque, no gravity compensation, the arm just falls.
    Simulator(diagram, context).AdvanceTo(0.2)
    x = plant.GetPositionsAndVelocities(plant_context, instance)
    assert np.all(np.isfinite(x))
    assert not np.allclose(x[:7], Q_HOME, atol=1e-3)  # it really moved
