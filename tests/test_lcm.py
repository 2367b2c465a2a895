"""The Panda over LCM (``hardware: lcm``): the station and the stand-in driver end to end, in
one process on memq:// (the two Simulators in lockstep) and, slow, over UDP with the
stand-in in a second process; every safety case of the link."""

import base64
import dataclasses
import logging
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.geometry import Meshcat
from pydrake.manipulation import PandaControlMode
from pydrake.systems.analysis import Simulator

from ncds_drake.cli import main
from ncds_drake.errors import NCDSError
from ncds_drake.skills import load_skill
from ncds_drake.systems import load_scenario, simulate
from ncds_drake.systems.fault import STOP_DAMPING
from ncds_drake.systems.stations.lcm_station import build_lcm_station, open_lcm, raise_if_stopped
from ncds_drake.systems.stations.scenario import Lcm
from ncds_drake.systems.stations.sim_driver import (
    EXPIRE_SEC,
    Lockstep,
    build_sim_driver,
    command_stats,
    steps_of,
)
from ncds_drake.systems.stations.simulate import build_run, run_scenario
from ncds_drake.systems.stations.station import build_station

ROOT = Path(__file__).resolve().parent.parent
ANGLE = ROOT / "models" / "skills" / "angle.skill"
DT = 1e-3


@pytest.fixture(scope="module")
def angle():
    return load_skill(ANGLE)


def over_lcm(name="draw_lasa", **link):
    """A bundled scenario with ``hardware: lcm`` on the in-process URL (``link``: lcm fields)."""
    return dataclasses.replace(load_scenario(name), hardware="lcm", compile=False,
                               lcm=Lcm(**{"url": "memq://", **link}))


class Wire:
    """Everything that crosses an in-process LCM on the Panda channels, in order."""

    def __init__(self, lcm):
        self.raw = {"PANDA_STATUS": [], "PANDA_COMMAND": []}
        self._subscriptions = [lcm.Subscribe(channel, self.raw[channel].append) for channel in self.raw]

    @property
    def statuses(self):
        return [lcmt_panda_status.decode(b) for b in self.raw["PANDA_STATUS"]]

    @property
    def commands(self):
        return [lcmt_panda_command.decode(b) for b in self.raw["PANDA_COMMAND"]]


def linked(scenario, skill, q_start=None):
    """A built LCM run, a Wire on its LCM and the Lockstep with its stand-in (started)."""
    run = build_run(scenario, skill)
    wire = Wire(run.station.lcm)
    lock = Lockstep(run.diagram, build_sim_driver(run.station.world, run.station.lcm), q_start)
    return run, wire, lock


def link_state(run, lock):
    st = run.station
    return st.link.link_state(st.link.GetMyContextFromRoot(lock.station_simulator.get_context()))


def test_the_lcm_path_follows_the_simulated_path(angle):
    """1 s of draw_lasa through LCM beside the all-in-one simulation: the same path, every
    status answered once, each command applied half a step after its status."""
    ref = simulate("draw_lasa", angle, duration=1.0)
    run = build_run(over_lcm(), angle)
    r = run_scenario(run, 1.0)
    gap = np.linalg.norm(np.array(r["tcp_path"]) - np.array(ref["tcp_path"]), axis=1)
    moved = np.linalg.norm(np.array(ref["tcp_path"][-1]) - np.array(ref["tcp_path"][0]))
    assert moved > 0.05                                   # the hand really drew for a second
    assert gap.max() < 5e-4, f"the paths part by {1e3 * gap.max():.3f} mm"
    stats = run.station.lockstep.command_stats()
    assert stats["steps"] == 1000 and stats["fresh_share"] == 1.0          # plant steps 0 … 999
    assert stats["command_age_p99_ms"] == pytest.approx(0.5, abs=0.002)    # the utime is whole µs
    assert r["hardware"] == "lcm" and r["statuses"] == 1001 and r["stopped_at"] is None


def test_each_command_carries_the_utime_of_the_status_it_answers(angle):
    run, wire, lock = linked(over_lcm(), angle)
    lock.advance_to(0.05)
    assert len(wire.commands) == len(wire.statuses) == 51
    assert [c.utime for c in wire.commands] == [s.utime for s in wire.statuses]
    c = wire.commands[0]
    assert (c.control_mode_expected, c.num_joint_torque, c.num_joint_position, c.num_joint_velocity) == \
        (PandaControlMode.kTorque, 7, 0, 0)


def test_gravity_subtract_takes_gravity_off_the_wire(angle):
    """The first command (at rest at the start) with gravity 'include' minus 'subtract' is the
    gravity compensation τ_g(q0); the stand-in adds it back, so both runs move alike."""
    first, paths = {}, {}
    for gravity in ("subtract", "include"):
        run, wire, lock = linked(over_lcm(gravity=gravity), angle)
        lock.advance_to(0.05)
        first[gravity] = np.array(wire.commands[0].joint_torque)
        paths[gravity] = np.array([s.joint_position for s in wire.statuses])
    plant = run.station.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, run.station.q0)
    tau_g = -plant.CalcGravityGeneralizedForces(context)[:7]
    assert np.abs(tau_g).max() > 1.0
    np.testing.assert_allclose(first["include"] - first["subtract"], tau_g, atol=1e-9)
    # the same up to the fingers, which the link holds at the start and the stand-in's plant moves
    np.testing.assert_allclose(paths["include"], paths["subtract"], atol=1e-6)


def test_no_status_within_the_start_timeout_is_an_error_and_nothing_is_sent(angle):
    run = build_run(over_lcm(start_timeout=0.05), angle)
    wire = Wire(run.station.lcm)
    simulator = Simulator(run.diagram)
    simulator.AdvanceTo(0.049)                           # still waiting, silently
    assert wire.commands == []
    with pytest.raises(NCDSError, match=r"no lcmt_panda_status on PANDA_STATUS \(memq://\) within 0.05 s"):
        simulator.AdvanceTo(0.1)
    assert wire.commands == []


def test_a_first_status_away_from_the_start_posture_is_refused(angle):
    q = np.array(build_station("draw_lasa", angle).q0)
    q[3] += 0.2
    run = build_run(over_lcm(), angle)
    wire = Wire(run.station.lcm)
    with pytest.raises(NCDSError, match=r"puts panda_joint4 at .* 0.200 rad from the start posture .* nothing was "
                                        r"sent"):
        Lockstep(run.diagram, build_sim_driver(run.station.world, run.station.lcm), q)
    assert len(wire.statuses) == 1 and wire.commands == []
    q[3] -= 0.15                                          # 0.05 rad off: within the 0.1 rad tolerance
    run, wire, lock = linked(over_lcm(), angle, q_start=q)
    lock.advance_to(0.01)
    assert len(wire.commands) == 11


def test_a_silent_driver_latches_stopped_once_and_nothing_is_sent_again(angle, caplog):
    run, wire, lock = linked(over_lcm(), angle)
    lock.advance_to(0.02)
    sent = len(wire.commands)
    with caplog.at_level(logging.WARNING):
        lock.station_simulator.AdvanceTo(0.2)            # the driver falls silent
    state = link_state(run, lock)
    assert state.status_time + 0.05 - 1e-9 <= state.stopped_at <= state.status_time + 0.05 + 1.5 * DT
    assert len([r for r in caplog.records if "LCM link stopped" in r.message]) == 1
    stopped = run.station.diagram.GetOutputPort("stopped")
    assert stopped.Eval(run.station.diagram.GetMyContextFromRoot(lock.station_simulator.get_context()))[0] == 1.0
    for k in range(200, 260):                             # the driver speaks again: the link stays stopped
        lock.driver_simulator.AdvanceTo((k + 0.75) * DT)
        lock.station_simulator.AdvanceTo((k + 1.25) * DT)
    assert len(wire.commands) == sent and len(wire.statuses) > sent + 50
    with pytest.raises(NCDSError, match=r"the LCM link stopped at t=0\.0[67]\d s: no status on PANDA_STATUS "
                                        r"for 0.05 s .* it sent nothing since"):
        raise_if_stopped(run.station, lock.station_simulator.get_context())


def test_the_stand_in_drops_an_expired_command_for_gravity_compensation_and_damping(angle):
    """As drake-franka-driver: a command is used until it is expire_sec old, then the arm
    gets τ_g(q) − K_d q̇ (here checked against the plant's own gravity)."""
    run, wire, lock = linked(over_lcm(), angle)
    lock.advance_to(0.3)
    last = wire.commands[-1].utime * 1e-6
    d = lock.driver
    simulator = lock.driver_simulator
    simulator.AdvanceTo(last + EXPIRE_SEC - 0.5 * DT)
    info = d.torque.GetOutputPort("command_info").Eval(d.torque.GetMyContextFromRoot(simulator.get_context()))
    assert info[2] == 1.0 and info[0] == pytest.approx(last)
    simulator.AdvanceTo(last + EXPIRE_SEC + 2 * DT)
    context = simulator.get_context()
    torque_context = d.torque.GetMyContextFromRoot(context)
    assert d.torque.GetOutputPort("command_info").Eval(torque_context)[2] == 0.0
    plant = d.world.plant
    plant_context = plant.GetMyContextFromRoot(context)
    v = plant.GetVelocities(plant_context)[:7]
    expected = -plant.CalcGravityGeneralizedForces(plant_context)[:7] - STOP_DAMPING * v
    np.testing.assert_allclose(d.torque.GetOutputPort("actuation").Eval(torque_context)[:7], expected, atol=1e-9)
    assert np.linalg.norm(v) > 1e-3                      # it was moving, and the damping slows it
    simulator.AdvanceTo(last + 0.6)
    assert np.linalg.norm(plant.GetVelocities(plant.GetMyContextFromRoot(simulator.get_context()))[:7]) < \
        0.2 * np.linalg.norm(v)


def test_the_stand_ins_statistics_read_piece_by_piece_are_those_of_the_whole_log():
    """A long serve() reads its command log in pieces: freshness carries over the cut."""
    nan = math.nan
    info = np.array([[nan, nan, 0], [0.0005, 0.0005, 1], [0.0005, 0.0015, 1], [0.0025, 0.0005, 1],
                     [0.0025, 0.0015, 1], [nan, nan, 0]])
    first, last = steps_of(info[:3])
    second, _ = steps_of(info[3:], last)
    assert command_stats(np.r_[first, second]) == command_stats(steps_of(info)[0])
    stats = command_stats(steps_of(info)[0])
    assert (stats["steps"], stats["commanded_steps"], stats["applied_share"]) == (6, 4, 1.0)
    assert stats["fresh_share"] == pytest.approx(0.5) and stats["command_age_mean_ms"] == pytest.approx(1.0)


def status_message(joints: int, position: float = 0.0) -> bytes:
    message = lcmt_panda_status()
    message.utime, message.num_joints = 1000, joints
    for name in ("joint_position", "joint_position_desired", "joint_velocity", "joint_velocity_desired",
                 "joint_acceleration_desired", "joint_torque", "joint_torque_desired", "joint_torque_external"):
        setattr(message, name, [0.0] * joints)
    message.joint_position = [position] * joints
    return message.encode()


@pytest.mark.parametrize("data, match", [
    (status_message(6), r"PANDA_STATUS: the status has 6 joints, the Panda arm has 7"),
    (lcmt_panda_command().encode(), r"PANDA_STATUS carried a message that is not an lcmt_panda_status"),
    (status_message(7) + b"\0\0", r"PANDA_STATUS: a lcmt_panda_status with 2 bytes too many"),
    (status_message(7)[:60], r"PANDA_STATUS: a truncated or corrupt lcmt_panda_status"),
    (status_message(7, math.nan), r"PANDA_STATUS: the status's joint_position holds NaN"),
])
def test_a_bad_status_is_a_clear_error_not_an_abort(angle, data, match):
    """Drake's PandaStatusReceiver would abort the process on a wrong joint count, its C++
    serializer on a message of another type or with bytes to spare; the link checks first."""
    run = build_run(over_lcm(), angle)
    wire = Wire(run.station.lcm)
    simulator = Simulator(run.diagram)
    simulator.AdvanceTo(0.002)
    run.station.lcm.Publish("PANDA_STATUS", data)
    with pytest.raises(NCDSError, match=match):
        simulator.AdvanceTo(0.01)
    assert wire.commands == []


def test_the_stand_in_refuses_a_command_the_driver_would_refuse(angle):
    world = build_station("draw_lasa", angle)
    driver = build_sim_driver(world, open_lcm("memq://"))
    simulator = Simulator(driver.diagram)
    driver.start(simulator.get_mutable_context())
    simulator.AdvanceTo(0.002)
    command = lcmt_panda_command()
    command.num_joint_velocity, command.joint_velocity = 7, [0.0] * 7
    command.control_mode_expected = PandaControlMode.kVelocity
    driver.lcm.Publish("PANDA_COMMAND", command.encode())
    with pytest.raises(NCDSError, match=r"PANDA_COMMAND: the command expects control mode 2, the driver runs in "
                                        r"torque mode \(4\)"):
        simulator.AdvanceTo(0.01)


def test_an_lcm_url_that_cannot_be_opened_is_an_error(angle):
    with pytest.raises(NCDSError, match=r"the LCM URL udpm://999\.1\.1\.1:7667 cannot be opened"):
        open_lcm("udpm://999.1.1.1:7667")
    with pytest.raises(NCDSError, match=r"the LCM URL nowhere://x cannot be opened"):
        build_lcm_station(over_lcm(url="nowhere://x"), angle)


def test_joint_space_runs_over_lcm_as_simulated():
    """The chain is the same for every space: a joint skill for 0.2 s, measured alike."""
    skill = load_skill(ROOT / "models" / "skills" / "panda_v.skill")
    scenario = dataclasses.replace(load_scenario("joint_space"), compile=False)
    ref = simulate(scenario, skill, duration=0.2)
    r = simulate(over_lcm("joint_space"), skill, duration=0.2)
    assert r["final_joint_error_rad"] == pytest.approx(ref["final_joint_error_rad"], abs=1e-3)
    assert np.abs(np.array(r["tcp_path"]) - np.array(ref["tcp_path"])).max() < 5e-4


def test_the_replay_over_lcm_shows_the_measured_robot_and_the_obstacle(angle, tmp_path):
    r = simulate(over_lcm("obstacle"), angle, duration=0.2, html=tmp_path / "replay.html", meshcat=Meshcat(port=0))
    html = (tmp_path / "replay.html").read_text()
    commands = b"".join(base64.b64decode(b) for b in re.findall(r"octet-binary;base64,([A-Za-z0-9+/=]+)\"", html))
    assert b"set_animation" in commands and b"panda_link7" in commands and b"obstacle_0" in commands
    assert b"/ncds/trace/0" in commands and r["statuses"] == 201


@pytest.mark.parametrize("text, match", [
    ("hardware: ros\n", r"hardware must be 'sim' or 'lcm', got 'ros'"),
    ("hardware: lcm\nlcm: {stale_timeout: 0.0}\n", r"lcm.stale_timeout must be a positive number"),
    ("hardware: lcm\nlcm: {start_tolerance: -1.0}\n", r"lcm.start_tolerance must be a positive number"),
    ("hardware: lcm\nlcm: {gravity: none}\n", r"lcm.gravity must be 'subtract'"),
    ("hardware: lcm\nlcm: {url: localhost}\n", r"lcm.url must be an LCM URL"),
    ("hardware: lcm\nlcm: {command_channel: PANDA_STATUS}\n", r"status_channel and lcm.command_channel must differ"),
    ("hardware: lcm\nlcm: {status: PANDA}\n", r"not a valid scenario file"),
])
def test_bad_lcm_settings_are_one_clear_error(tmp_path, text, match):
    path = tmp_path / "link.yaml"
    path.write_text("name: link\n" + text)
    with pytest.raises(NCDSError, match=match):
        load_scenario(path)


def test_an_lcm_scenario_file_loads(tmp_path):
    path = tmp_path / "link.yaml"
    path.write_text("name: link\nhardware: lcm\nlcm:\n  url: udpm://239.255.76.67:7690?ttl=0\n  gravity: include\n"
                    "space: !Planar {}\n")
    s = load_scenario(path)
    assert (s.hardware, s.lcm.url, s.lcm.gravity, s.lcm.status_channel) == \
        ("lcm", "udpm://239.255.76.67:7690?ttl=0", "include", "PANDA_STATUS")


def test_the_sim_driver_command_refuses_an_in_process_url(tmp_path, capsys):
    path = tmp_path / "link.yaml"
    path.write_text("name: link\nhardware: lcm\nlcm: {url: 'memq://'}\n")
    assert main(["sim-driver", "--skill", str(ANGLE), "--scenario", str(path)]) == 1
    assert "ncds-drake sim-driver: error: scenario 'link': lcm.url memq:// is in-process only" in capsys.readouterr().err


@pytest.mark.slow
def test_draw_lasa_over_lcm_lands_where_the_simulation_lands(angle):
    ref = simulate("draw_lasa", angle)
    r = simulate(over_lcm(), angle)
    gap = 1e3 * np.linalg.norm(np.array(r["tcp_path"][-1]) - np.array(ref["tcp_path"][-1]))
    assert gap <= 1.0, f"{gap:.4f} mm apart"
    assert r["final_error_mm"] <= 1.0


@pytest.mark.slow
def test_draw_lasa_over_udp_with_the_stand_in_in_a_second_process(angle, tmp_path):
    url = f"udpm://239.255.76.67:{7700 + os.getpid() % 200}?ttl=0"
    try:
        open_lcm(url)
    except NCDSError as exc:
        pytest.skip(f"no UDP multicast here: {exc}")
    path = tmp_path / "draw_lcm.yaml"
    path.write_text(f"name: draw_lasa_lcm\nhardware: lcm\nlcm: {{url: '{url}', stale_timeout: 0.5}}\n"
                    "space: !Planar {}\n")
    driver = subprocess.Popen([sys.executable, "-m", "ncds_drake.cli", "sim-driver", "--skill", str(ANGLE),
                               "--scenario", str(path), "--duration", "600", "--json", str(tmp_path / "driver.json")],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in driver.stdout:
            if "ready" in line:
                break
        else:
            pytest.fail("the stand-in never came up")
        r = simulate(path, angle)
    finally:
        driver.terminate()
        driver.wait(timeout=30)
    ref = simulate("draw_lasa", angle)
    gap = 1e3 * np.linalg.norm(np.array(r["tcp_path"][-1]) - np.array(ref["tcp_path"][-1]))
    assert gap <= 5.0, f"{gap:.3f} mm apart"
    assert r["stopped_at"] is None and r["statuses"] > 1000
