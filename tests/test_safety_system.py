"""Riemannian safety regions as Drake systems, and the safety_region scenario on the Panda,
with the bundled 6-D pose latent skill (reach.skill)."""

import numpy as np
import pytest
import torch
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from ncds_drake.errors import NCDSError
from ncds_drake.safety.field import SafetyField
from ncds_drake.safety.riemann import GaussianObstacle
from ncds_drake.skills import ModulatedSkill
from ncds_drake.systems import ModulatedSkillSystem, RiemannianModulationSystem, simulate
from ncds_drake.systems.pose import POSE_CENTRE
from ncds_drake.systems.stations.results import clearance_to_spheres
from ncds_drake.systems.stations.scenario import Pose, Scenario, Sphere

C_W = np.asarray(POSE_CENTRE)
FAR_OFF = np.array([0.0, 0.0, 0.3])       # an obstacle this far above the path leaves the field unmodulated
# The sphere appears 1 s ahead of the hand. Closer ahead it is entered: with it appearing at
# 0.3 s on the point reached at 1.0 s the TCP went 2.9 mm in at 100 Hz (3.7 mm at 50 Hz).
DURATION, MOVE_AT, ON_PATH_AT, RATE = 2.5, 0.5, 1.5, 100.0


@pytest.fixture(scope="module")
def skill(bundled):
    return bundled["reach"]


@pytest.fixture(scope="module")
def obstacle_W(skill):
    """Halfway along demo 0, in the world: where the bundled scenario puts its sphere."""
    demo = skill.dataset.positions[0]
    return demo[len(demo) // 2, :3] + C_W


@pytest.fixture(scope="module")
def modulated(skill, obstacle_W):
    return ModulatedSkill(SafetyField(skill, [GaussianObstacle(tuple(obstacle_W - C_W), 0.04, 10.0)]))


def scenario(duration=DURATION, **sphere) -> Scenario:
    return Scenario(name="safety", duration=duration, latent_field_rate=RATE, compile=False,
                    space=Pose(obstacles=[Sphere(**sphere)]))


@pytest.fixture(scope="module")
def runs(modulated, obstacle_W):
    """Two eager runs from demo 0: ``nominal`` with the sphere far above the path (unmodulated),
    and ``moved`` whose sphere jumps at t = MOVE_AT onto the point the nominal TCP reached at
    t = ON_PATH_AT, ahead of the robot."""
    far = obstacle_W + FAR_OFF
    nominal = simulate(scenario(centre=far.tolist()), modulated)
    times, path = np.array(nominal["times"]), np.array(nominal["tcp_path"])
    on_path = path[np.argmin(np.abs(times - ON_PATH_AT))]
    moved = simulate(scenario(centre=far.tolist(), schedule=[[MOVE_AT, *on_path]]), modulated)
    return {"nominal": nominal, "moved": moved, "on_path": on_path, "far": far}


def band_point(skill, field, lo=1.2, hi=3.0):
    """The first code on demo 0 deep in the obstacle guard's band (ρ < S_O < 3), approaching it."""
    z = torch.as_tensor(skill.encode(skill.dataset.positions[0]), dtype=torch.float32)
    with torch.no_grad():
        S_O = field.guards(z)[:, 1].numpy()
    i = int(np.flatnonzero((S_O > lo) & (S_O < hi))[0])
    return z[i].numpy().astype(np.float64)


# ---------------------------------------------------------------------------- the systems
def test_modulation_system_is_the_field_modulation_and_follows_the_obstacle(skill, modulated):
    field = modulated.field
    system = RiemannianModulationSystem(field)
    assert [system.get_input_port(i).size() for i in range(3)] == [2, 2, 3]
    z = band_point(skill, field)
    with torch.no_grad():
        f = skill.latent.field(torch.as_tensor(z[None], dtype=torch.float32))[0].double().numpy()
    o = field.centres()[0]
    context = system.CreateDefaultContext()
    system.GetInputPort("latent_state").FixValue(context, z)
    system.GetInputPort("latent_velocity").FixValue(context, f)
    system.GetInputPort("obstacles").FixValue(context, o)

    def outputs():
        return (system.GetOutputPort("modulated_velocity").Eval(context).copy(),
                system.GetOutputPort("safety").Eval(context).copy())

    def expected(centre):
        with torch.no_grad():
            f_hat, S = field.modulate(torch.as_tensor(z[None], dtype=torch.float32),
                                      torch.as_tensor(f[None], dtype=torch.float32), centre[None])
        return f_hat[0].double().numpy(), S[0].double().numpy()

    f_hat, S = outputs()
    e_f, e_S = expected(o)
    np.testing.assert_allclose(f_hat, e_f, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(S, e_S, rtol=1e-6)
    assert field.config.rho < S[1] < field.config.nu
    assert np.linalg.norm(f_hat - f) > 0.05 * np.linalg.norm(f)          # bent by the obstacle guard
    # The obstacle input moves the region: far away, the field passes unmodulated.
    system.GetInputPort("obstacles").FixValue(context, o + FAR_OFF)
    f_far, S_far = outputs()
    np.testing.assert_allclose(f_far, expected(o + FAR_OFF)[0], rtol=1e-6, atol=1e-9)
    assert S_far[1] > field.config.nu and np.linalg.norm(f_far - f_hat) > 0.05 * np.linalg.norm(f)
    np.testing.assert_allclose(f_far, f, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(field.centres()[0], o)                  # the shared field never moved


def test_modulated_skill_system_holds_the_query_at_the_obstacle_input(skill, modulated):
    system = ModulatedSkillSystem(modulated, rate=100.0)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    x = skill.dataset.positions[0][150]
    o = modulated.field.centres()[0] + np.array([0.0, 0.02, 0.0])       # skill coordinates
    system.GetInputPort("state").FixValue(context, x)
    system.GetInputPort("obstacles").FixValue(context, o)
    simulator.Initialize()                                               # the initialization update
    with torch.no_grad():      # the system answers in float64 (the numpy query), so the eager reference is float64
        v, u, S = (t[0].numpy() for t in modulated.to(torch.float64).query(torch.as_tensor(x[None]), o[None]))
    np.testing.assert_allclose(system.GetOutputPort("velocity").Eval(context), v, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(system.GetOutputPort("latent_state").Eval(context), u[:2], rtol=1e-6)
    np.testing.assert_allclose(system.GetOutputPort("safety").Eval(context), S, rtol=1e-6)
    np.testing.assert_allclose(system.GetOutputPort("manifold_distance").Eval(context), [np.linalg.norm(u[2:])],
                               rtol=1e-6)
    assert 0 < system.GetOutputPort("update_seconds").Eval(context)[0] < 5.0
    np.testing.assert_allclose(v, modulated.velocity(x, condition=o), rtol=1e-6, atol=1e-9)


# ---------------------------------------------------------------------------- the scenario
@pytest.mark.slow
def test_tcp_stays_out_of_an_obstacle_that_appears_on_its_path(runs, modulated):
    """The nominal TCP passes through the sphere's centre; with the sphere there (from MOVE_AT)
    the real Panda's TCP enters the guard's band but never the sphere, and S_O stays ≥ ρ."""
    nominal, moved, radius = runs["nominal"], runs["moved"], modulated.field.obstacles[0].radius
    config = modulated.field.config
    path_n, path_m = np.array(nominal["tcp_path"]), np.array(moved["tcp_path"])
    assert np.all(np.isfinite(path_m)) and len(path_m) == 251
    would = clearance_to_spheres(path_n, np.tile(runs["on_path"], (len(path_n), 1)), [radius])
    assert would.min() < -0.9 * radius                                    # unmodulated: straight through
    assert nominal["safety_min_S_O"] > config.nu                          # far away: inactive
    assert moved["min_obstacle_clearance_m"] >= 0.0 and not moved["entered_obstacle"]
    assert moved["min_obstacle_clearance_m"] < 2 * radius                 # it did come close,
    assert config.rho <= moved["safety_min_S_O"] < config.nu              # into the guard's band
    clearance = np.array(moved["clearance_m"])
    np.testing.assert_allclose(clearance, clearance_to_spheres(path_m, np.array(moved["obstacle_path"]), [radius]))
    assert moved["field_updates"] == DURATION * RATE and moved["saturated_fraction"] == 0.0
    assert 0 < moved["field_update_ms_median"] <= moved["field_update_ms_max"]


@pytest.mark.slow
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


def test_replay_shows_the_obstacle_and_the_latent_safety_map(modulated, obstacle_W, tmp_path):
    meshcat = Meshcat(port=0)
    far = (obstacle_W + FAR_OFF).tolist()
    result = simulate(scenario(0.2, centre=far, schedule=[[0.1, *obstacle_W]]), modulated, meshcat=meshcat,
                      html=tmp_path / "safety.html", png=tmp_path / "map.png")
    assert (tmp_path / "safety.html").read_text().startswith("<!DOCTYPE html>")
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and result["png"].endswith("map.png")
    for path in ("/ncds/obstacles/0", "/ncds/safety_map/S/0", "/ncds/safety_map/S/1", "/ncds/safety_map/demos/0",
                 "/ncds/safety_map/trajectory", "/ncds/safety_map/state", "/ncds/target"):
        assert meshcat.HasPath(path), path


# ---------------------------------------------------------------------------- bad input
def test_bad_input_is_refused_clearly(skill, modulated, line_skill):
    target_W = skill.target[:3] + C_W
    start_W = skill.dataset.positions[0][0][:3] + C_W
    with pytest.raises(NCDSError, match=r"obstacle 0 at t=0 .* covers the target .* unreachable"):
        simulate(scenario(centre=(target_W + [0.01, 0.0, 0.0]).tolist()), skill, 0.1)
    with pytest.raises(NCDSError, match=r"covers the start .* start inside it"):
        simulate(scenario(centre=start_W.tolist()), skill, 0.1)
    with pytest.raises(NCDSError, match=r"at t=1 s .* covers the target"):
        simulate(scenario(schedule=[[1.0, *target_W]]), skill, 0.1)
    with pytest.raises(NCDSError, match="schedule steps are"):
        scenario(schedule=[[1.0, *(start_W + 0.2)], [0.5, *(start_W + 0.2)]])
    with pytest.raises(NCDSError, match=r"start_demo must be in 0\.\.\d"):
        simulate(Scenario(name="s", start_demo=99, space=Pose(obstacles=[Sphere()])), skill, 0.1)
    # A plain (non-latent) skill has no decoder, so no latent safety region.
    with pytest.raises(NCDSError, match="6-D pose skill"):
        simulate("safety_region", line_skill, 0.1)
    with pytest.raises(NCDSError, match="needs a latent skill"):
        SafetyField(line_skill)
    with pytest.raises(NCDSError, match="needs a modulated skill"):
        ModulatedSkillSystem(line_skill)
    with pytest.raises(NCDSError, match="needs a SafetyField"):
        RiemannianModulationSystem(skill)
    # An obstacle input moved onto the target during a run stops it, naming the cause.
    system = RiemannianModulationSystem(modulated.field)
    context = system.CreateDefaultContext()
    system.GetInputPort("latent_state").FixValue(context, np.zeros(2))
    system.GetInputPort("latent_velocity").FixValue(context, np.zeros(2))
    system.GetInputPort("obstacles").FixValue(context, skill.target[:3])
    with pytest.raises(RuntimeError, match="covers the skill's target"):
        system.GetOutputPort("modulated_velocity").Eval(context)
