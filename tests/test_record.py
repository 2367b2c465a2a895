"""The demonstration recorder on the real station (systems/teleop.py, systems/stations/record.py):
scripted and Meshcat-driven recordings, the file they write, what is refused before a run,
and where ``simulate`` draws a skill in metres (``Planar.fit``)."""

import dataclasses
import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_MODEL, SMALL_TRAIN
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from ncds_drake.cli import main
from ncds_drake.data import load_demonstrations
from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.systems import TableMap, build_station, load_scenario
from ncds_drake.systems.stations.panda import TCP_FRAME
from ncds_drake.systems.stations.record import (
    FINISH,
    START_STOP,
    RecordingSession,
    build_recorder,
    record_interactive,
    record_scripted,
    run_interactive,
    scripted_strokes,
)
from ncds_drake.systems.stations.station import table_map_for
from ncds_drake.systems.teleop import DemoRecorder, ScheduledClicks, check_schedule
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

ROOT = Path(__file__).resolve().parent.parent
RATE = 100.0
# The impedance law has no inertial feed-forward, so the TCP lags a target that accelerates:
PLANAR_TRACKING = 3e-3            # m, while the scripted target moves at up to 0.14 m/s
POSE_TRACKING = (3e-3, 0.01)      # m, rad: a pose target at up to 0.15 m/s and 0.75 rad/s
AT_REST = 1e-3                    # m: a recorded end from the stroke's end, 0.25 s after the target stopped
END = [0.03, -0.03]               # m about the centre; stroke 0 starts at the centre, where the TCP does
STROKES = [[[0.0, 0.0], [0.03, 0.0], END], [[-0.03, 0.0], [-0.02, -0.03], END]]


def pack(message: dict) -> bytes:
    """A browser's websocket message to Meshcat: a msgpack map of short strings and floats."""
    out = bytes([0x80 | len(message)])
    for key, value in message.items():
        for text in (key, value) if isinstance(value, str) else (key,):
            raw = text.encode()
            assert len(raw) < 32          # a msgpack fixstr
            out += bytes([0xA0 | len(raw)]) + raw
        if not isinstance(value, str):
            out += b"\xcb" + struct.pack(">d", float(value))
    return out


def click(meshcat, button: str) -> None:
    meshcat._InjectWebsocketMessage(pack({"type": "button", "name": button}))


def slide(meshcat, slider: str, value: float) -> None:
    meshcat._InjectWebsocketMessage(pack({"type": "slider", "name": slider, "value": value}))


@pytest.fixture(scope="module")
def planar(tmp_path_factory):
    """Two scripted strokes in draw_lasa, written to a file: (target, schedule, recording)."""
    target, schedule = scripted_strokes(STROKES, home=np.zeros(2), travel=0.6, hold=0.5, stroke=1.0)
    out = tmp_path_factory.mktemp("record") / "demos.npz"
    return target, schedule, record_scripted("draw_lasa", target, schedule, out=out)


def test_a_scripted_recording_has_one_demo_per_schedule_entry(planar):
    _target, schedule, rec = planar
    assert len(rec.positions) == len(schedule) == 2 and rec.too_short == 0
    assert rec.columns == ["x", "y"] and rec.units == "m" and rec.rotation_columns == ()
    for (start, stop), t, x, first in zip(schedule, rec.times, rec.positions, rec.start_times):
        assert x.shape == (len(t), 2) and abs(len(t) - (stop - start) * RATE) <= 1
        assert t[0] == 0.0 and np.allclose(np.diff(t), 1 / RATE)
        assert start < first <= start + 1.5 / RATE          # the samples after the start click


def test_the_tcp_follows_the_scripted_target(planar):
    target, _schedule, rec = planar
    for stroke, first, t, x in zip(STROKES, rec.start_times, rec.times, rec.positions):
        scripted = np.array([target(first + ti) for ti in t])
        assert np.linalg.norm(x - scripted, axis=1).max() < PLANAR_TRACKING
        assert np.linalg.norm(x[-1] - stroke[-1]) < AT_REST
    moved = np.linalg.norm(rec.positions[0][-1] - rec.positions[0][0])
    assert moved > 0.03                      # the stroke was recorded, not a TCP at rest


def test_the_file_is_the_demonstration_layout_and_trains_in_metres(planar):
    _target, _schedule, rec = planar
    with np.load(rec.path, allow_pickle=False) as npz:
        assert sorted(npz.files) == ["columns", "demo_0", "demo_1", "rotation_columns", "t_0", "t_1", "units"]
        assert str(npz["units"]) == "m" and npz["columns"].tolist() == ["x", "y"] and npz["rotation_columns"].size == 0
        for k in range(2):
            assert np.array_equal(npz[f"demo_{k}"], rec.positions[k]) and np.array_equal(npz[f"t_{k}"], rec.times[k])
    data = load_demonstrations(rec.path, log=lambda line: None)
    assert data.units == "m" and data.dim == 2 and data.n_demos == 2


def test_recorded_xy_is_table_metres_about_the_centre_in_the_table_frame():
    scenario = load_scenario("draw_lasa")
    scenario = dataclasses.replace(scenario, space=dataclasses.replace(scenario.space, centre=[0.5, 0.1],
                                                                       yaw=np.pi / 2))
    recorder = build_recorder(scenario, target=lambda t: np.array([0.02, -0.01]), schedule=[(0.4, 0.6)])
    session = RecordingSession(recorder)
    session.advance(0.62)
    x = session.recording().positions[0][-1]
    plant = recorder.station.plant
    p_WE = plant.GetFrameByName(TCP_FRAME).CalcPoseInWorld(plant.GetMyContextFromRoot(session.context)).translation()
    assert np.allclose(x, [0.02, -0.01], atol=AT_REST)
    assert np.allclose(p_WE, [0.5 + 0.01, 0.1 + 0.02, 0.03], atol=AT_REST)     # table axes turned by the yaw


def test_a_pose_recording_is_the_6d_pose_state():
    end = np.array([0.04, -0.03, -0.04, 0.1, -0.15, 0.25])
    target, schedule = scripted_strokes([[np.zeros(6), end]], home=np.zeros(6), travel=0.2, hold=0.4, stroke=0.8)
    rec = record_scripted("full_pose", target, schedule)
    assert rec.columns == ["x", "y", "z", "rx", "ry", "rz"] and rec.units == "m, rad" and rec.rotation_columns == (3,)
    (first,), (t,), (x,) = rec.start_times, rec.times, rec.positions
    error = np.abs(x - np.array([target(first + ti) for ti in t]))
    assert error[:, :3].max() < POSE_TRACKING[0] and error[:, 3:].max() < POSE_TRACKING[1]
    assert np.abs(x[-1] - end).max() < 3 * AT_REST      # 0.2 s after the target stopped


def test_two_clicks_in_one_period_end_one_demo_and_start_the_next():
    builder = DiagramBuilder()
    clicks = builder.AddSystem(ScheduledClicks([(0.1, 0.3), (0.3, 0.5)]))
    state = builder.AddSystem(ConstantVectorSource([1.0, 2.0]))
    recorder = builder.AddSystem(DemoRecorder(2, RATE))
    builder.Connect(clicks.get_output_port(), recorder.GetInputPort("clicks"))
    builder.Connect(state.get_output_port(), recorder.GetInputPort("state"))
    logger = LogVectorOutput(recorder.GetOutputPort("sample"), builder, 1 / RATE)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.6)
    log = logger.FindLog(simulator.get_context())
    demos = DemoRecorder.split(log.sample_times(), log.data().T)
    assert [k for k, *_ in demos] == [0, 1]
    assert [len(t) for _, _, t, _ in demos] == [20, 20]
    assert recorder.status(simulator.get_context()) == (False, 1)


@pytest.mark.parametrize("schedule", [[(0.5, 0.2)], [(0.1, 0.5), (0.4, 0.6)], [(-1.0, 1.0)], [(0.0, np.nan)],
                                      "soon", []])
def test_bad_schedules_are_refused(schedule):
    with pytest.raises(NCDSError, match="schedule"):
        check_schedule(schedule)


def test_a_bad_scripted_target_is_one_error():
    with pytest.raises(NCDSError, match="2 finite numbers"):
        record_scripted("draw_lasa", lambda t: np.zeros(3), [(0.1, 0.2)])
    with pytest.raises(NCDSError, match=r"target\(0.1"):
        record_scripted("draw_lasa", lambda t: np.array([np.nan if t > 0.095 else 0.0, 0.0]), [(0.1, 0.2)])


def test_the_meshcat_sliders_and_buttons_record_a_demo(tmp_path):
    meshcat, said = Meshcat(port=0), []
    session = RecordingSession(build_recorder("draw_lasa", meshcat), say=said.append)
    assert meshcat.GetSliderNames() == ["x", "y"]              # planar: height and orientation held
    session.advance(0.1)
    x0 = meshcat.GetSliderValue("x")
    click(meshcat, START_STOP)
    session.advance(0.2)
    slide(meshcat, "x", x0 + 0.03)
    session.advance(0.6)
    click(meshcat, START_STOP)
    session.advance(0.1)
    click(meshcat, FINISH)
    rec = run_interactive(session, tmp_path / "demos.npz", say=said.append)
    assert rec.path.is_file() and len(rec.positions) == 1
    assert np.allclose(rec.positions[0][0], [0.0, 0.0], atol=AT_REST)
    assert np.allclose(rec.positions[0][-1], [0.03, 0.0], atol=1e-3)
    assert any(line.startswith("recording demo 1") for line in said)
    assert any(line.startswith("demo 1: ") for line in said) and said[-1].startswith("wrote 1 demonstration")


def test_record_interactive_says_where_and_what_to_press_and_writes(tmp_path):
    """The whole interactive entry point, a 'user' answering its lines: Space when told the
    keys, Enter once a demo is recording (that demo is kept)."""
    meshcat, said = Meshcat(port=0), []

    def user(line):
        said.append(line)
        if line.startswith("move the TCP"):
            click(meshcat, START_STOP)
        if line.startswith("recording demo 1"):
            click(meshcat, FINISH)
    rec = record_interactive("draw_lasa", tmp_path / "demos.npz", meshcat=meshcat, realtime_rate=0.0, say=user)
    assert said[0] == f"Meshcat: {meshcat.web_url()}"
    assert all(key in said[1] for key in ("Space", "Enter", "Ctrl-C", "x and y"))
    assert len(rec.positions) == 1 and (tmp_path / "demos.npz").is_file()
    assert any("still being recorded" in line for line in said)


def test_the_pose_sliders_move_the_whole_pose(tmp_path):
    meshcat = Meshcat(port=0)
    session = RecordingSession(build_recorder("full_pose", meshcat))
    assert sorted(meshcat.GetSliderNames()) == ["pitch", "roll", "x", "y", "yaw", "z"]
    click(meshcat, START_STOP)
    slide(meshcat, "z", meshcat.GetSliderValue("z") - 0.02)
    slide(meshcat, "yaw", meshcat.GetSliderValue("yaw") + 0.1)
    session.advance(0.6)
    x = session.recording().positions[0][-1]
    assert np.allclose(x, [0.0, 0.0, -0.02, 0.0, 0.0, 0.1], atol=3 * AT_REST)   # r = Log(Rz(0.1))


def test_finish_without_a_demo_writes_nothing(tmp_path):
    meshcat = Meshcat(port=0)
    session = RecordingSession(build_recorder("draw_lasa", meshcat))
    click(meshcat, FINISH)
    with pytest.raises(NCDSError, match="no demonstration was recorded"):
        run_interactive(session, tmp_path / "demos.npz", say=lambda line: None)
    assert not (tmp_path / "demos.npz").exists()


def test_ctrl_c_keeps_what_was_recorded(tmp_path):
    def target(t):
        if t > 0.4:
            raise KeyboardInterrupt
        return np.array([0.1 * t, 0.0])
    meshcat, said = Meshcat(port=0), []
    session = RecordingSession(build_recorder("draw_lasa", meshcat, target=target), say=said.append)
    click(meshcat, START_STOP)
    rec = run_interactive(session, tmp_path / "demos.npz", say=said.append)
    assert len(rec.positions) == 1 and len(rec.times[0]) >= 30
    assert "interrupted: keeping what was recorded" in said
    assert any("still being recorded" in line for line in said)


def test_a_demo_under_two_samples_writes_nothing(tmp_path):
    with pytest.raises(NCDSError, match="no demonstration was recorded .1 too short"):
        record_scripted("draw_lasa", lambda t: np.zeros(2), [(0.2, 0.205)], out=tmp_path / "demos.npz")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name, match", [("", "is a folder"), ("demos.csv", "ending in .npz"),
                                         ("a_file/demos.npz", "is a file, not a folder"),
                                         ("/proc/ncds-demos.npz", "cannot be written")])
def test_the_out_path_is_refused_before_anything_runs(tmp_path, name, match):
    (tmp_path / "a_file").write_text("not a folder")
    calls = []
    with pytest.raises(NCDSError, match=match):
        record_scripted("draw_lasa", lambda t: calls.append(t) or np.zeros(2), [(0.1, 0.3)], out=tmp_path / name)
    assert calls == [] and sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_joint_scenarios_and_obstacles_on_a_demo_are_refused():
    with pytest.raises(NCDSError, match="joint space"):
        record_scripted("joint_space", lambda t: np.zeros(7), [(0.1, 0.3)])
    with pytest.raises(NCDSError, match="on_demo"):
        build_recorder("obstacle", target=lambda t: np.zeros(2), schedule=[(0.1, 0.3)])


# Planar.fit


def fitted(space, skill) -> TableMap:
    return TableMap.centred(*skill.dataset.bounds(), centre_W=space.centre, width=space.width, yaw=space.yaw,
                            height=space.height)


def test_fit_left_out_keeps_the_bundled_placements(bundled):
    for name in ("draw_lasa", "push_recovery", "obstacle"):
        space = load_scenario(name).space
        assert space.fit is None
        for skill in (bundled["angle"], bundled["lasa_shape"], bundled["lasa_target"]):      # all in mm
            assert table_map_for(space, skill) == fitted(space, skill)
    station = build_station("draw_lasa", bundled["angle"])
    assert station.skill_map == fitted(station.scenario.space, bundled["angle"]) and station.skill_map.scale < 0.01


@pytest.fixture(scope="module")
def recorded_skill(planar):
    """A small skill trained on the scripted recording: units "m"."""
    data = load_demonstrations(planar[2].path, log=lambda line: None)
    return train_skill(data, FieldConfig(dim=2, anchor="target", **SMALL_MODEL), TrainConfig(**SMALL_TRAIN))


def test_fit_follows_the_units_and_can_be_forced(recorded_skill, bundled):
    space = load_scenario("draw_lasa").space
    metres = table_map_for(space, recorded_skill)
    assert recorded_skill.units == "m" and metres == TableMap(scale=1.0, origin=(0.45, 0.0), height=0.03)
    assert table_map_for(dataclasses.replace(space, fit=True), recorded_skill) == fitted(space, recorded_skill)
    assert table_map_for(dataclasses.replace(space, fit=False), bundled["angle"]).scale == 1.0


def test_a_skill_in_metres_starts_where_its_demo_was_recorded(recorded_skill, planar):
    station = build_station("draw_lasa", recorded_skill)
    plant = station.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, station.q0)
    p_WE = plant.GetFrameByName(TCP_FRAME).CalcPoseInWorld(context).translation()
    start = recorded_skill.dataset.positions[0][0]
    assert np.linalg.norm(start - planar[2].positions[0][0]) < 0.01      # the prepared demo 0 begins near the recorded one
    assert np.allclose(p_WE, [0.45 + start[0], start[1], 0.03], atol=2e-4)


def test_fit_in_yaml(tmp_path):
    (tmp_path / "ok.yaml").write_text("name: mine\nspace: !Planar\n  fit: false\n")
    (tmp_path / "bad.yaml").write_text("name: mine\nspace: !Planar\n  fit: 3\n")
    assert load_scenario(tmp_path / "ok.yaml").space.fit is False
    with pytest.raises(NCDSError, match="fit"):
        load_scenario(tmp_path / "bad.yaml")


# the command line


def test_record_help(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["record", "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and all(flag in out for flag in ("--scenario", "--out", "--rate"))


@pytest.mark.parametrize("argv, match", [
    (["--scenario", "joint_space", "--out", "demos.npz"], "joint space"),
    (["--out", "."], "is a folder"),
    (["--out", "demos.txt"], "ending in .npz"),
    (["--scenario", "no_such_scenario", "--out", "demos.npz"], "unknown scenario"),
    (["--out", "demos.npz", "--rate", "0"], "rate must be a positive"),
])
def test_record_errors_are_one_line(tmp_path, monkeypatch, capsys, argv, match):
    monkeypatch.chdir(tmp_path)
    assert main(["record", *argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ncds-drake record: error: ") and match in err[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_record_train_certify_simulate_example(tmp_path):
    """The loop end to end (examples/record_and_train.py --quick): 3 recorded demos train a
    skill that draw_lasa replays to within 5 mm of the recorded target."""
    subprocess.run([sys.executable, str(ROOT / "examples" / "record_and_train.py"), "--out", str(tmp_path),
                    "--quick"], check=True, capture_output=True, cwd=tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["recording"]["demos"] == 3 and summary["certify"]["violations"] == 0
    assert summary["simulate"]["scale_m_per_unit"] == 1.0
    assert summary["simulate"]["final_error_mm"] < 5.0 and summary["simulate"]["final_height_error_mm"] < 5.0
