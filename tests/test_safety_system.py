"""Riemannian safety regions as Drake systems, and the safety_region scenario on the Panda,
with the bundled 6-D pose latent skill (reach.skill, or pose.skill where reach is absent)."""

from pathlib import Path

import numpy as np
import pytest
import torch
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from ncds_drake.errors import NCDSError
from ncds_drake.safety.field import SafetyField
from ncds_drake.skills.plain import Skill
from ncds_drake.systems.pose import POSE_CENTRE
from ncds_drake.systems.safety_region import (build_safety_region, default_obstacle_W, make_safety_field,
                                              obstacle_clearance, run_safety_region)
from ncds_drake.systems.safety_system import RiemannianModulationSystem, SafeLatentSkillSystem

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"
C_W = np.asarray(POSE_CENTRE)
FAR_OFF = np.array([0.0, 0.0, 0.3])       # an obstacle this far above the path leaves the field unmodulated
DURATION, MOVE_AT, ON_PATH_AT = 2.5, 0.5, 1.5


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def skill():
    path = SKILLS / "reach.skill" if (SKILLS / "reach.skill").exists() else SKILLS / "pose.skill"
    return Skill.load(path)


@pytest.fixture(scope="module")
def field(skill):
    """Made once, at the default obstacle (halfway along demo 0); moved by each test."""
    return make_safety_field(skill, default_obstacle_W(skill))


@pytest.fixture(scope="module")
def runs(skill, field):
    """Two eager 2.5 s runs from demo 0: ``nominal`` with the obstacle far above the path
    (unmodulated), and ``moved`` whose obstacle jumps at t = 0.5 s onto the point the nominal
    TCP reached at t = 1.5 s, ahead of the robot."""
    far = default_obstacle_W(skill) + FAR_OFF
    nominal = run_safety_region(build_safety_region(skill, DURATION, obstacle=far, field=field))
    times, path = np.array(nominal["times"]), np.array(nominal["tcp_path"])
    on_path = path[np.argmin(np.abs(times - ON_PATH_AT))]
    moved = run_safety_region(build_safety_region(skill, DURATION, obstacle=far, schedule=[(MOVE_AT, on_path)],
                                                  field=field))
    return {"nominal": nominal, "moved": moved, "on_path": on_path, "far": far}


def band_point(skill, field, lo=1.2, hi=3.0):
    """The first code on demo 0 deep in the obstacle guard's band (ρ < S_O < 3), approaching it."""
    field.move((default_obstacle_W(skill) - C_W)[None])
    z = torch.as_tensor(skill.encode(skill.dataset.positions[0]), dtype=torch.float32)
    with torch.no_grad():
        S_O = field.guards(z)[:, 1].numpy()
    i = int(np.flatnonzero((S_O > lo) & (S_O < hi))[0])
    return z[i].numpy().astype(np.float64)


# ---------------------------------------------------------------------------- the systems
def test_modulation_system_is_the_field_modulation_and_follows_the_obstacle(skill, field):
    system = RiemannianModulationSystem(field)
    assert [system.get_input_port(i).size() for i in range(3)] == [2, 2, 3]
    z = band_point(skill, field)
    with torch.no_grad():
        f = skill.latent.field(torch.as_tensor(z[None], dtype=torch.float32))[0].double().numpy()
    o = default_obstacle_W(skill) - C_W
    context = system.CreateDefaultContext()
    system.GetInputPort("latent_state").FixValue(context, z)
    system.GetInputPort("latent_velocity").FixValue(context, f)
    system.GetInputPort("obstacle_position").FixValue(context, o)

    def outputs():
        return (system.GetOutputPort("modulated_velocity").Eval(context).copy(),
                system.GetOutputPort("safety").Eval(context).copy())

    def expected(centre):
        field.move(centre[None])
        with torch.no_grad():
            f_hat, S = field.modulate(torch.as_tensor(z[None], dtype=torch.float32),
                                      torch.as_tensor(f[None], dtype=torch.float32))
        return f_hat[0].double().numpy(), S[0].double().numpy()

    f_hat, S = outputs()
    e_f, e_S = expected(o)
    np.testing.assert_allclose(f_hat, e_f, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(S, e_S, rtol=1e-6)
    assert field.config.rho < S[1] < field.config.nu
    assert np.linalg.norm(f_hat - f) > 0.05 * np.linalg.norm(f)          # bent by the obstacle guard
    # The obstacle input moves the region: far away, the field passes unmodulated.
    system.GetInputPort("obstacle_position").FixValue(context, o + FAR_OFF)
    f_far, S_far = outputs()
    np.testing.assert_allclose(f_far, expected(o + FAR_OFF)[0], rtol=1e-6, atol=1e-9)
    assert S_far[1] > field.config.nu and np.linalg.norm(f_far - f_hat) > 0.05 * np.linalg.norm(f)
    np.testing.assert_allclose(f_far, f, rtol=1e-5, atol=1e-7)


def test_safe_latent_skill_system_holds_the_query_in_world_obstacle_coordinates(skill, field):
    system = SafeLatentSkillSystem(field, rate=100.0)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    x = skill.dataset.positions[0][150]
    o_W = default_obstacle_W(skill) + np.array([0.0, 0.02, 0.0])
    system.GetInputPort("state").FixValue(context, x)
    system.GetInputPort("obstacle_position").FixValue(context, o_W)
    simulator.Initialize()                                               # the initialization update
    field.move((o_W - C_W)[None])                                         # o_skill = o_W − c_W
    with torch.no_grad():
        v, u, S = (t[0].double().numpy() for t in field.query(torch.as_tensor(x[None], dtype=torch.float32)))
    np.testing.assert_allclose(system.GetOutputPort("velocity").Eval(context), v, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(system.GetOutputPort("latent_state").Eval(context), u[:2], rtol=1e-6)
    np.testing.assert_allclose(system.GetOutputPort("safety").Eval(context), S, rtol=1e-6)
    np.testing.assert_allclose(system.GetOutputPort("manifold_distance").Eval(context), [np.linalg.norm(u[2:])],
                               rtol=1e-6)
    assert len(system.update_seconds) == 1


# ---------------------------------------------------------------------------- the scenario
def test_tcp_stays_out_of_an_obstacle_that_appears_on_its_path(runs, field):
    """The nominal TCP passes through the sphere's centre; with the sphere there (from t = 0.5 s)
    the real Panda's TCP enters the guard's band but never the sphere, and S_O stays ≥ ρ."""
    nominal, moved, radius = runs["nominal"], runs["moved"], field.obstacles[0].radius
    path_n, path_m = np.array(nominal["tcp_path"]), np.array(moved["tcp_path"])
    assert np.all(np.isfinite(path_m)) and len(path_m) > 200
    would = obstacle_clearance(path_n, np.tile(runs["on_path"], (len(path_n), 1)), [radius])
    assert would.min() < -0.9 * radius                                    # unmodulated: straight through
    assert nominal["safety_min_S_O"] > field.config.nu                    # far away: inactive
    assert moved["min_obstacle_clearance_m"] >= 0.0 and not moved["entered_obstacle"]
    assert moved["min_obstacle_clearance_m"] < 2 * radius                 # it did come close,
    assert field.config.rho <= moved["safety_min_S_O"] < field.config.nu  # into the guard's band
    clearance = np.array(moved["clearance_m"])
    np.testing.assert_allclose(clearance, obstacle_clearance(path_m, np.array(moved["obstacle_path"]), [radius]))
    for key in ("final_position_error_mm", "final_orientation_error_deg", "real_time_factor", "wall_seconds",
                "manifold_distance_max", "field_update_ms_mean"):
        assert np.isfinite(moved[key]) and moved[key] > 0
    assert abs(moved["field_updates"] - (DURATION * 100 + 1)) <= 1 and moved["saturated_fraction"] == 0.0


def test_moving_the_obstacle_mid_run_changes_the_trajectory(runs):
    nominal, moved = runs["nominal"], runs["moved"]
    times = np.array(nominal["times"])
    np.testing.assert_array_equal(times, moved["times"])
    obstacle = np.array(moved["obstacle_path"])
    before, after = times < MOVE_AT - 1e-6, times > MOVE_AT + 1e-6
    np.testing.assert_allclose(obstacle[before], np.tile(runs["far"], (np.sum(before), 1)))
    np.testing.assert_allclose(obstacle[after], np.tile(runs["on_path"], (np.sum(after), 1)))
    gap = np.linalg.norm(np.array(nominal["tcp_path"]) - np.array(moved["tcp_path"]), axis=1)
    assert gap[times <= MOVE_AT].max() < 1e-9                             # the same run until the move
    assert gap[times > MOVE_AT + 0.3].max() > 0.01                        # then a different path


def test_replay_shows_the_obstacle_and_the_latent_safety_map(skill, field, tmp_path):
    meshcat = Meshcat(port=0)
    far = default_obstacle_W(skill) + FAR_OFF
    station = build_safety_region(skill, 0.2, obstacle=far, schedule=[(0.1, default_obstacle_W(skill))],
                                  field=field, meshcat=meshcat)
    result = run_safety_region(station, html=tmp_path / "safety.html", png=tmp_path / "map.png")
    assert (tmp_path / "safety.html").read_text().startswith("<!DOCTYPE html>")
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and result["png"].endswith("map.png")
    for path in ("/ncds/obstacles/0", "/ncds/safety_map/S/0", "/ncds/safety_map/S/1", "/ncds/safety_map/demos/0",
                 "/ncds/safety_map/trajectory", "/ncds/safety_map/state", "/ncds/target"):
        assert meshcat.HasPath(path), path


# ---------------------------------------------------------------------------- bad input
def test_bad_input_is_refused_clearly(skill, field, line_skill):
    target_W = skill.target[:3] + C_W
    start_W = skill.dataset.positions[0][0][:3] + C_W
    with pytest.raises(NCDSError, match=r"obstacle 0 at t=0 .* covers the target .* unreachable"):
        build_safety_region(skill, obstacle=target_W + [0.01, 0.0, 0.0])
    with pytest.raises(NCDSError, match=r"covers the start .* start inside it"):
        build_safety_region(skill, obstacle=start_W, field=field)
    with pytest.raises(NCDSError, match=r"at t=1 s .* covers the target"):
        build_safety_region(skill, field=field, schedule=[(1.0, target_W)])
    with pytest.raises(NCDSError, match="schedule times must be"):
        build_safety_region(skill, field=field, schedule=[(1.0, start_W + 0.2), (0.5, start_W + 0.2)])
    with pytest.raises(NCDSError, match=r"start demo must be in 0\.\.\d"):
        build_safety_region(skill, start=99, field=field)
    with pytest.raises(NCDSError, match="a demo index or a 6-D pose state"):
        build_safety_region(skill, start=[0.1, 0.2], field=field)
    # A plain (non-latent) skill has no decoder, so no latent safety region.
    with pytest.raises(NCDSError, match="needs a latent skill"):
        build_safety_region(line_skill)
    with pytest.raises(NCDSError, match="needs a latent skill"):
        SafetyField(line_skill)
    with pytest.raises(NCDSError, match="needs a SafetyField"):
        SafeLatentSkillSystem(line_skill)
    with pytest.raises(NCDSError, match="needs a SafetyField"):
        RiemannianModulationSystem(skill)
    # An obstacle input moved onto the target during a run stops it, naming the cause.
    system = RiemannianModulationSystem(field)
    context = system.CreateDefaultContext()
    system.GetInputPort("latent_state").FixValue(context, np.zeros(2))
    system.GetInputPort("latent_velocity").FixValue(context, np.zeros(2))
    system.GetInputPort("obstacle_position").FixValue(context, skill.target[:3])
    with pytest.raises(RuntimeError, match="covers the skill's target"):
        system.GetOutputPort("modulated_velocity").Eval(context)
