"""The vision grasp-and-drop set: the bundled npz, its loader's checks, the Drake scene."""

import numpy as np
import pytest

from ncds_drake.data.dataset import Dataset
from ncds_drake.data.vision import FORMAT, REGENERATE, default_path, load_vision_set, read_vision_set
from ncds_drake.errors import NCDSError


@pytest.fixture(scope="module")
def vision():
    return load_vision_set()


@pytest.fixture(scope="module")
def raw():
    return read_vision_set()


def _object_columns(images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel count and mean column of the pink object (red well above green) in each image."""
    rgb = images.astype(np.int64)
    mask = rgb[..., 0] - rgb[..., 1] > 70
    columns = np.arange(images.shape[2])
    count = mask.sum(axis=(1, 2))
    return count, (mask * columns).sum(axis=(1, 2)) / np.maximum(count, 1)


def test_bundled_set_shapes(vision, raw):
    assert default_path().is_file()
    assert vision.images.shape == (150, 64, 64, 3) and vision.images.dtype == np.uint8
    assert vision.labels.dtype == np.int64 and np.bincount(vision.labels).tolist() == [50, 50, 50]
    assert vision.n_tasks == 3 and vision.positions_W.shape == (3, 3)
    assert vision.object_xy.shape == (150, 2)
    assert raw["object_yaw"].shape == (150,) and raw["colours"].shape == (150, 4)
    assert vision.camera["X_WC"].shape == (4, 4) and vision.camera["size"] == (64, 64)
    assert 0 < vision.camera["fov_y"] < np.pi
    for k in range(3):
        for task, target in (("grasp", raw["grasp_targets"][k]), ("drop", raw["drop_target"])):
            data = getattr(vision, task)[k]
            assert isinstance(data, Dataset) and data.name == f"vision-{task}:{k}"
            assert data.n_demos == 7 and data.dim == 6 and data.units == "m, rad" and data.orientation == (3,)
            np.testing.assert_array_equal(data.target, target)
    # each snapshot's object lies within 2 cm of its position's nominal grasp point
    offsets = vision.object_xy - vision.positions_W[vision.labels, :2]
    assert np.abs(offsets).max() <= 0.0151


def test_images_differ_more_between_positions_than_within(vision):
    x = vision.images.reshape(len(vision.images), -1).astype(np.float64)
    distance = np.stack([np.abs(x - row).mean(axis=-1) for row in x])
    same = vision.labels[:, None] == vision.labels[None]
    within = distance[same & ~np.eye(len(x), dtype=bool)].mean()
    between = distance[~same].mean()
    assert between > within
    # the object is visible in every snapshot, and its image column tells the position apart
    count, column = _object_columns(vision.images)
    assert count.min() >= 4
    ranges = [(column[vision.labels == k].min(), column[vision.labels == k].max()) for k in range(3)]
    assert ranges[0][1] < ranges[1][0] and ranges[1][1] < ranges[2][0]


def test_demos_start_and_end_where_they_should(vision, raw):
    from ncds_drake.systems.generators.vision_set import GRASP_STARTS_W
    from ncds_drake.systems.pose import POSE_CENTRE

    starts = GRASP_STARTS_W - np.asarray(POSE_CENTRE)
    for k in range(3):
        grasp, drop = vision.grasp[k], vision.drop[k]
        np.testing.assert_allclose(vision.positions_W[k], grasp.target[:3] + POSE_CENTRE, atol=1e-12)
        np.testing.assert_allclose(vision.positions_W[k][:2], np.median(vision.object_xy[vision.labels == k], 0),
                                   atol=0.01)
        for i in range(7):
            for data in (grasp, drop):
                np.testing.assert_array_equal(data.positions[i][-1], data.target)
                np.testing.assert_array_equal(data.velocities[i][-1], 0.0)
                assert 3.0 <= data.times[i][-1] <= 4.0 and 200 <= len(data.times[i]) <= 300
            np.testing.assert_allclose(grasp.positions[i][0, :3], starts[i], atol=1e-8)
            np.testing.assert_allclose(drop.positions[i][0], grasp.target, atol=1e-8)
            # the grasp comes down onto the object from above: the height falls throughout
            assert np.all(np.diff(grasp.positions[i][:, 2]) <= 1e-9)
            # the drop first lifts: mostly up over the first quarter of its time
            lift = drop.positions[i][len(drop.times[i]) // 4] - drop.positions[i][0]
            assert lift[2] > 0.03 and np.linalg.norm(lift[:2]) < 0.5 * lift[2]
        np.testing.assert_array_equal(drop.target, raw["drop_target"])
    # the velocities are the derivative of the states (chain rule, checked against differences)
    for data in vision.grasp + vision.drop:
        for x, v, t in zip(data.positions, data.velocities, data.times):
            np.testing.assert_allclose(np.gradient(x, t, axis=0)[5:-5], v[5:-5], atol=2e-3)


def test_demo_states_are_forward_kinematics(raw):
    from ncds_drake.systems.generators.vision_set import PoseIK
    from ncds_drake.systems.pose import PoseMap

    ik = PoseIK()
    pick = np.linspace(0, len(raw["grasp_t"]) - 1, 9).astype(int)
    for task in ("grasp", "drop"):
        x, q = raw[f"{task}_x"][pick], raw[f"{task}_q"][pick]
        np.testing.assert_allclose(ik.pose_states(q), x, atol=1e-8)
        pose_map = PoseMap()
        for state in x:
            np.testing.assert_allclose(pose_map.to_state(pose_map.to_transform(state)), state, atol=1e-12)
        heights = raw[f"{task}_x"][:, 2] + 0.35
        assert heights.min() >= 0.02      # never below the grasp height, above the table


def _write(path, data):
    np.savez(path, **data)
    return path


def test_bad_files(tmp_path, raw):
    with pytest.raises(NCDSError, match="no such vision set file.*" + REGENERATE.split()[-1]):
        read_vision_set(tmp_path / "missing.npz")
    foreign = _write(tmp_path / "foreign.npz", {**raw, "format": np.array("something-else")})
    with pytest.raises(NCDSError, match="not a vision grasp set"):
        read_vision_set(foreign)
    version = _write(tmp_path / "version.npz", {**raw, "version": np.array(99)})
    with pytest.raises(NCDSError, match="version 99"):
        read_vision_set(version)
    whole = default_path().read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(NCDSError, match="truncated or corrupt"):
        load_vision_set(truncated)
    bad_x = raw["grasp_x"].copy()
    bad_x[3, 1] = np.nan
    with pytest.raises(NCDSError, match="NaN"):
        read_vision_set(_write(tmp_path / "nan.npz", {**raw, "grasp_x": bad_x}))
    with pytest.raises(NCDSError, match="inconsistent shapes"):
        read_vision_set(_write(tmp_path / "shape.npz", {**raw, "labels": raw["labels"][:-1]}))
    with pytest.raises(NCDSError, match="missing: drop_q"):
        read_vision_set(_write(tmp_path / "missing_key.npz", {k: v for k, v in raw.items() if k != "drop_q"}))
    with pytest.raises(NCDSError, match="images must be"):
        read_vision_set(_write(tmp_path / "float.npz", {**raw, "images": raw["images"].astype(np.float32)}))
    assert str(read_vision_set()["format"]) == FORMAT


def test_render_snapshot_shows_the_object():
    from ncds_drake.systems.stations.vision_scene import SceneVariation, render_snapshot, sample_variation

    rng = np.random.default_rng(123)
    variation = sample_variation(rng, 0)
    image = render_snapshot(variation)
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    moved = SceneVariation(2, variation.offset_xy, variation.yaw, variation.rgba, variation.light_intensity,
                           variation.light_rgb, variation.light_direction)
    other = render_snapshot(moved)
    assert np.abs(image.astype(int) - other.astype(int)).max() > 50
    count, column = _object_columns(np.stack([image, other]))
    assert count.min() >= 4 and column[0] + 15 < column[1]    # y = −0.2 m is left in the image


def test_scene_variation_and_camera_checks():
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.sensors import RgbdSensorDiscrete

    from ncds_drake.systems.stations.vision_scene import (
        OBJECT_POSITIONS_W,
        SceneVariation,
        add_camera,
        sample_variation,
    )

    rng = np.random.default_rng(0)
    for label in range(3):
        v = sample_variation(rng, label)
        assert np.linalg.norm(v.object_xy - OBJECT_POSITIONS_W[label]) < 0.025
        assert v.rgba.shape == (4,) and v.light_direction[2] < -0.9
    with pytest.raises(NCDSError, match="label must be in 0..2"):
        SceneVariation(3, np.zeros(2), 0.0, np.ones(4))
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    plant.Finalize()
    with pytest.raises(NCDSError, match="period"):
        add_camera(builder, scene_graph, period=-1.0)
    sensor = add_camera(builder, scene_graph, period=0.1)
    assert isinstance(sensor, RgbdSensorDiscrete) and scene_graph.HasRenderer("vtk")
