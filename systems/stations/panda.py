"""The simulated Franka Panda: where its model lives and how it enters a plant.

The default model is the one bundled in ``models/`` (primitive geometry, published
franka_description inertias and limits, a ``panda_tcp`` frame); it needs no network.
Drake's official meshes (``package://drake_models/...``) are opt-in only, because Drake
downloads that package on first use.
"""

from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.tree import FixedOffsetFrame

PACKAGE_NAME = "ncds_drake_models"
PANDA_URL = f"package://{PACKAGE_NAME}/panda/panda_arm_hand.urdf"
OFFICIAL_PANDA_URL = "package://drake_models/franka_description/urdf/panda_arm_hand.urdf"
TABLE_URL = f"package://{PACKAGE_NAME}/scene/table.sdf"

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
TCP_FRAME = "panda_tcp"
# The tool centre point lies this far along the hand's z axis (between the fingertips).
P_HAND_TCP_Z = 0.1034

#: Home posture: 7 arm joints, then the two fingers (closed). The hand points down with
#: the TCP at (0.307, 0, 0.487) in the base frame.
HOME_Q = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4, 0.0, 0.0])
HOME_Q.setflags(write=False)


def models_dir() -> Path:
    """The repository's ``models/`` folder (holds ``package.xml``)."""
    return Path(__file__).resolve().parents[2] / "models"


def register_models(parser: Parser) -> None:
    """Make ``package://ncds_drake_models/...`` resolvable for ``parser`` (idempotent)."""
    package_map = parser.package_map()
    if not package_map.Contains(PACKAGE_NAME):
        package_map.AddPackageXml(str(models_dir() / "package.xml"))


def add_panda(plant, parser: Parser | None = None, official: bool = False):
    """Add a Panda (arm and hand) to ``plant``, ``panda_link0`` welded at the world origin.

    ``official=False`` (the default) loads the bundled model. ``official=True`` loads
    Drake's ``drake_models`` Franka description with meshes instead; Drake downloads that
    package on first use, so it needs network access, and a ``panda_tcp`` frame is added
    to the hand so that controllers work with either model.

    Returns the model instance. The plant is not finalized.
    """
    parser = parser if parser is not None else Parser(plant)
    register_models(parser)
    if official:
        try:
            (panda,) = parser.AddModels(url=OFFICIAL_PANDA_URL)
        except Exception as err:  # the download failure surfaces as a parser error
            raise RuntimeError(
                f"could not load the official Panda from {OFFICIAL_PANDA_URL}: Drake fetches "
                "the drake_models package over the network on first use, and that failed. "
                "Use add_panda(plant) (official=False) for the bundled, offline model."
            ) from err
        if not plant.HasFrameNamed(TCP_FRAME, panda):
            plant.AddFrame(FixedOffsetFrame(
                TCP_FRAME, plant.GetFrameByName("panda_hand", panda),
                RigidTransform([0.0, 0.0, P_HAND_TCP_Z]), panda))
    else:
        (panda,) = parser.AddModels(url=PANDA_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0", panda))
    return panda


def add_table(plant, parser: Parser | None = None):
    """Add the static work table with its top surface at world z = 0.

    The table's model frame is on its top surface and Drake welds a static SDFormat model
    at its (identity) model pose, so with the Panda base at the origin the robot stands
    near the table's back edge and the slab spans x in [-0.2, 0.8], y in [-0.6, 0.6].
    Returns the model instance.
    """
    parser = parser if parser is not None else Parser(plant)
    register_models(parser)
    (table,) = parser.AddModels(url=TABLE_URL)
    return table


def add_panda_on_table(builder, time_step: float = 1e-3):
    """A finalized MultibodyPlant (discrete, ``time_step``) with the bundled Panda and the
    table, and its SceneGraph, added to ``builder``: the scene of the robot scenarios."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=time_step)
    parser = Parser(plant)
    add_panda(plant, parser)
    add_table(plant, parser)
    plant.Finalize()
    return plant, scene_graph
