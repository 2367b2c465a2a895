"""The vision scene: a soft object on the table, seen by a fixed camera rendered with VTK.

The paper's vision-conditioned grasp-and-drop skill ("a soft object at three table
positions, a camera captures an image of the scene") in Drake:

* the object is a plush-looking toy (an ellipsoid body with a small sphere for a head,
  so its yaw shows in the image), welded to the world on the table top (z = 0) at one of
  ``OBJECT_POSITIONS_W``, shifted and turned a little by a :class:`SceneVariation`;
* the camera is fixed in front of the table, looking back at the objects from above at
  about 45°, so the robot (behind the objects, at the world origin) never hides them;
* images come from ``RenderEngineVtk`` (headless), lit by the variation's lights; in a
  station the camera renders its own SceneGraph, a posed copy of the scene
  (:func:`add_camera_scene`), so the simulated plant's steps never update the renderer.

Drake camera frame C: +z forward, +x right, +y down.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    Ellipsoid,
    LightParameter,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    Rgba,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.rendering import MultibodyPositionToGeometryPose
from pydrake.systems.sensors import CameraInfo, RgbdSensor, RgbdSensorDiscrete

from ncds_drake.errors import NCDSError
from ncds_drake.systems.stations.panda import HOME_Q, add_panda, add_table

#: Nominal object centres on the table top (world xy) [m]: left, centre, right.
OBJECT_POSITIONS_W = np.array([[0.50, -0.20], [0.50, 0.0], [0.50, 0.20]])
OBJECT_POSITIONS_W.setflags(write=False)
#: The body's semi-axes (x, y, z) [m]: a 8 × 6 × 5 cm ellipsoid resting on the table.
OBJECT_SIZE = (0.04, 0.03, 0.025)
OBJECT_HEAD_RADIUS = 0.018                 # the head sphere [m], at the body's +x end
OBJECT_CENTRE_Z = OBJECT_SIZE[2]           # the body's centre height above the table [m]
OBJECT_RGBA = (0.85, 0.35, 0.45, 1.0)      # the base colour: a pink plush toy
OFFSET_RANGE = 0.015                       # the object's xy offset is uniform in ± this [m]
YAW_RANGE = np.pi                          # its yaw is uniform in ± this [rad]
COLOUR_RANGE = 0.06                        # each of r, g, b varies by ± this
INTENSITY_RANGE = (0.9, 1.1)               # the key light's intensity
LIGHT_TILT = np.deg2rad(10.0)              # the key light's direction varies within this of straight down
LIGHT_TINT = 0.06                          # each of the key light's r, g, b is 1 − U(0, this)

IMAGE_SIZE = (64, 64)                      # (width, height) [pixels]
CAMERA_FOV_Y = np.deg2rad(46.0)            # vertical field of view [rad]
CAMERA_EYE_W = np.array([1.00, 0.0, 0.80])     # camera position, world [m]
CAMERA_LOOK_AT_W = np.array([0.40, 0.0, 0.17])  # the point in the image centre, world [m]
RENDERER = "vtk"
CLIPPING = (0.05, 5.0)                     # colour near/far planes [m]
DEPTH = (0.1, 4.0)                         # depth camera range [m]


def look_at(eye_W, target_W, up_W=(0.0, 0.0, 1.0)) -> RigidTransform:
    """X_WC of a Drake camera at ``eye_W`` with ``target_W`` in the image centre (C: z forward, y down)."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye_W, target_W, up_W))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise NCDSError("look_at: the viewing direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), eye)


#: The fixed camera: in front of the table (x = 1.0 m), 0.8 m high, looking back at the robot
#: 46° down (the objects' row in the lower third of the image); the Panda stands behind the
#: objects, so its base and fingertips are in view but never hide them.
CAMERA_X_WC = look_at(CAMERA_EYE_W, CAMERA_LOOK_AT_W)


@dataclass
class SceneVariation:
    """One snapshot's scene: which position, and the small variations of object and light."""

    label: int                              # 0..2, index into OBJECT_POSITIONS_W
    offset_xy: np.ndarray                   # the object's shift from its nominal position [m]
    yaw: float                              # the object's yaw about world z [rad]
    rgba: np.ndarray                        # the object's colour (4,)
    light_intensity: float = 1.0            # the key light's intensity
    light_rgb: np.ndarray = None            # the key light's colour (3,)
    light_direction: np.ndarray = None      # the key light's direction, world (3,), pointing down

    def __post_init__(self):
        self.label = int(self.label)
        if not 0 <= self.label < len(OBJECT_POSITIONS_W):
            raise NCDSError(f"scene label must be in 0..{len(OBJECT_POSITIONS_W) - 1}, got {self.label}")
        self.offset_xy = np.asarray(self.offset_xy, dtype=float).reshape(2)
        self.rgba = np.asarray(self.rgba, dtype=float).reshape(4)
        self.light_rgb = np.ones(3) if self.light_rgb is None else np.asarray(self.light_rgb, float).reshape(3)
        self.light_direction = (np.array([0.0, 0.0, -1.0]) if self.light_direction is None
                                else np.asarray(self.light_direction, float).reshape(3))

    @property
    def object_xy(self) -> np.ndarray:
        """The object's actual centre, world xy [m]."""
        return OBJECT_POSITIONS_W[self.label] + self.offset_xy

    @classmethod
    def nominal(cls, label: int) -> "SceneVariation":
        """The object at its nominal position, yaw 0, base colour, white light from above."""
        return cls(label, np.zeros(2), 0.0, np.array(OBJECT_RGBA))


def sample_variation(rng: np.random.Generator, label: int) -> SceneVariation:
    """A random variation at position ``label``: offset, yaw, colour and key light (ranges above)."""
    offset = rng.uniform(-OFFSET_RANGE, OFFSET_RANGE, 2)
    yaw = rng.uniform(-YAW_RANGE, YAW_RANGE)
    rgba = np.r_[np.clip(np.array(OBJECT_RGBA[:3]) + rng.uniform(-COLOUR_RANGE, COLOUR_RANGE, 3), 0, 1), 1.0]
    intensity = rng.uniform(*INTENSITY_RANGE)
    light_rgb = 1.0 - rng.uniform(0.0, LIGHT_TINT, 3)
    tilt, heading = rng.uniform(0.0, LIGHT_TILT), rng.uniform(-np.pi, np.pi)
    direction = np.array([np.sin(tilt) * np.cos(heading), np.sin(tilt) * np.sin(heading), -np.cos(tilt)])
    return SceneVariation(label, offset, yaw, rgba, intensity, light_rgb, direction)


def object_pose(variation: SceneVariation) -> RigidTransform:
    """X_WO: the object's body centre on the table top at the variation's xy and yaw."""
    xy = variation.object_xy
    return RigidTransform(RollPitchYaw(0.0, 0.0, variation.yaw), [xy[0], xy[1], OBJECT_CENTRE_Z])


def add_soft_object(plant, variation: SceneVariation) -> RigidTransform:
    """Register the toy's visual geometry (illustration and perception roles) welded to the
    world at :func:`object_pose`; returns X_WO. Call before ``plant.Finalize()``."""
    X_WO = object_pose(variation)
    world = plant.world_body()
    # The diffuse-colour overload gives the geometry both the illustration and the perception role.
    plant.RegisterVisualGeometry(world, X_WO, Ellipsoid(*OBJECT_SIZE), "soft_object_body", variation.rgba)
    X_OH = RigidTransform([OBJECT_SIZE[0] * 0.9, 0.0, OBJECT_SIZE[2] * 0.6])
    head_rgba = np.r_[variation.rgba[:3] * 0.85, 1.0]
    plant.RegisterVisualGeometry(world, X_WO @ X_OH, Sphere(OBJECT_HEAD_RADIUS), "soft_object_head", head_rgba)
    return X_WO


def _lights(variation: SceneVariation | None) -> list:
    """A key light in the world (the variation's) and a dim fill light from the camera."""
    v = variation if variation is not None else SceneVariation.nominal(0)
    key = LightParameter(type="directional", frame="world", direction=v.light_direction,
                         intensity=float(v.light_intensity), color=Rgba(*v.light_rgb, 1.0))
    fill = LightParameter(type="directional", frame="camera", direction=[0.0, 0.0, 1.0], intensity=0.35)
    return [key, fill]


def add_camera(builder, scene_graph, variation: SceneVariation | None = None, size=IMAGE_SIZE,
               X_WC: RigidTransform = CAMERA_X_WC, period: float | None = None, fov_y: float = CAMERA_FOV_Y):
    """Add the VTK renderer ``"vtk"`` (once per scene graph, lit by ``variation``) and an
    RgbdSensor at ``X_WC`` fixed in the world, wired to the scene graph's query output.

    Returns the sensor; its ``color_image_output_port()`` gives the (H, W, 4) RGBA image.
    With ``period`` the sensor is an ``RgbdSensorDiscrete`` that renders every ``period`` s
    (same port names, images held between updates)."""
    width, height = (int(s) for s in size)
    if width < 1 or height < 1:
        raise NCDSError(f"image size must be positive (width, height), got {size}")
    if not 0.0 < float(fov_y) < np.pi:
        raise NCDSError(f"camera fov_y must be in (0, π) rad, got {fov_y}")
    if period is not None and not (np.isfinite(period) and period > 0):
        raise NCDSError(f"camera period must be a positive number of seconds, got {period}")
    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams(lights=_lights(variation))))
    core = RenderCameraCore(RENDERER, CameraInfo(width, height, float(fov_y)), ClippingRange(*CLIPPING),
                            RigidTransform())
    sensor = RgbdSensor(scene_graph.world_frame_id(), X_WC, ColorRenderCamera(core, False),
                        DepthRenderCamera(core, DepthRange(*DEPTH)))
    if period is not None:
        sensor = RgbdSensorDiscrete(sensor, float(period), render_label_image=False)
    builder.AddNamedSystem("camera", sensor)
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def add_camera_scene(builder, plant, variation: SceneVariation):
    """The camera's own SceneGraph: the bundled Panda, the table and the variation's object
    in a second, never simulated plant, posed from ``plant``'s state output (which must hold
    the same models) by ``MultibodyPositionToGeometryPose``. Returns (scene graph, that plant).

    Why not the simulated plant's SceneGraph: its contact query at every step updates the
    poses of every render engine registered there (about 0.1 ms a step with VTK), while this
    one is posed only when the camera renders."""
    scene_graph = builder.AddNamedSystem("camera_scene_graph", SceneGraph())
    posed = MultibodyPlant(0.0)
    posed.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(posed)
    add_panda(posed, parser)
    add_table(posed, parser)
    add_soft_object(posed, variation)
    posed.Finalize()
    if posed.num_multibody_states() != plant.num_multibody_states():
        raise NCDSError(f"the camera's scene poses the Panda and table alone ({posed.num_multibody_states()} states), "
                        f"the simulated plant has {plant.num_multibody_states()}")
    poses = builder.AddNamedSystem("camera_scene_poses", MultibodyPositionToGeometryPose(posed, True))
    builder.Connect(plant.get_state_output_port(), poses.get_input_port())
    builder.Connect(poses.get_output_port(), scene_graph.get_source_pose_port(posed.get_source_id()))
    return scene_graph, posed


@dataclass
class SnapshotScene:
    """A built scene (Panda, table, object, camera) that renders one image per call."""

    diagram: object
    plant: object
    sensor: object
    context: object

    def render(self, q=None) -> np.ndarray:
        """The (H, W, 3) uint8 RGB image with the Panda at ``q`` (9, default ``HOME_Q``)."""
        q = np.asarray(HOME_Q if q is None else q, dtype=float)
        if q.shape != (self.plant.num_positions(),):
            raise NCDSError(f"q must have {self.plant.num_positions()} entries (7 arm joints, 2 fingers), "
                            f"got shape {q.shape}")
        self.plant.SetPositions(self.plant.GetMyContextFromRoot(self.context), q)
        sensor_context = self.sensor.GetMyContextFromRoot(self.context)
        image = self.sensor.color_image_output_port().Eval(sensor_context)
        return np.array(image.data[:, :, :3], dtype=np.uint8, copy=True)


def build_snapshot_scene(variation: SceneVariation, size=IMAGE_SIZE) -> SnapshotScene:
    """The diagram behind :func:`render_snapshot`: a finalized plant (bundled Panda, table,
    the variation's object) with its scene graph and the camera."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    parser = Parser(plant)
    add_panda(plant, parser)
    add_table(plant, parser)
    add_soft_object(plant, variation)
    plant.Finalize()
    sensor = add_camera(builder, scene_graph, variation, size)
    diagram = builder.Build()
    return SnapshotScene(diagram, plant, sensor, diagram.CreateDefaultContext())


def render_snapshot(variation: SceneVariation, q=None, size=IMAGE_SIZE) -> np.ndarray:
    """One (H, W, 3) uint8 RGB image of the scene of ``variation`` with the Panda at ``q``."""
    return build_snapshot_scene(variation, size).render(q)
