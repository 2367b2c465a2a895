"""Run a station and measure what the issue asks for: the TCP path, the final error, the
paper's metric against the mapped demonstration, obstacle clearance, real-time factor."""


import numpy as np
from pydrake.geometry import Meshcat

from ncds_drake.metrics import paper_dtwd
from ncds_drake.systems.scenario import Scenario, load_scenario
from ncds_drake.systems.station import Station, build_station
from ncds_drake.systems.run_loop import advance, publish_replay


def cylinder_clearance(positions: np.ndarray, obstacles_world: list) -> float | None:
    """Smallest horizontal distance from the TCP to any cylinder's surface [m] (None if none)."""
    if not obstacles_world:
        return None
    return float(min(np.min(np.linalg.norm(positions[:, :2] - xy, axis=1)) - r
                     for xy, r, _h, _m in obstacles_world))


def run(station: Station, duration: float | None = None, html=None) -> dict:
    """Simulate ``duration`` seconds (the scenario's by default) and return the results.

    A system that fails inside the run (a NaN, a state inside an obstacle) stops it with an
    NCDSError naming the time and the cause.
    """
    duration = float(station.scenario.duration if duration is None else duration)
    context, wall = advance(station, duration)
    log_p = station.loggers["position"].FindLog(context)
    times, positions = log_p.sample_times(), log_p.data().T
    tm = station.table_map
    demo_W = tm.to_world(station.skill.dataset.positions[station.scenario.start_demo])
    target_W = tm.to_world(station.skill.target)
    result = {
        "scenario": station.scenario.name, "skill": station.skill.metadata.get("dataset"),
        "duration": duration, "wall_seconds": wall, "real_time_factor": duration / wall,
        "final_error_mm": 1e3 * float(np.linalg.norm(positions[-1, :2] - target_W[:2])),
        "final_height_error_mm": 1e3 * float(abs(positions[-1, 2] - target_W[2])),
        "path_paper_dtwd_mm": 1e3 * paper_dtwd(positions[:, :2], demo_W[:, :2]),
        "min_clearance_m": cylinder_clearance(positions, station.obstacles_world),
        "scale_m_per_unit": tm.scale, "times": times.tolist(), "tcp_path": positions.tolist(),
        "mapped_demo": demo_W.tolist(), "mapped_target": target_W.tolist(),
    }
    result.update(publish_replay(station.meshcat, times, positions, html))
    return result


ROBOT_SCENARIOS = ("full_pose", "joint_space", "safety_region")
# A latent skill's query (encode, latent field, decoded JVP) takes several milliseconds even
# compiled (the metric model's chart Jacobian stays eager), so the robot scenarios hold it
# longer than a plain skill's 200 Hz. Measured (benchmarks/bench_latent_sim.py, bundled
# skills): full_pose runs at real-time factor 0.69 at 50 Hz and 1.12 at 25 Hz; joint_space
# at 25 Hz ends 178 mm off its target (the hold destabilises the return to the manifold),
# at 50 Hz within 2.1 mm at real-time factor 1.17.
# safety_region holds the modulated latent skill at 100 Hz (systems/safety_region.py); it is
# latent by definition (a plain skill is refused).
LATENT_FIELD_RATE = {"full_pose": 25.0, "joint_space": 50.0, "safety_region": 100.0}


def run_robot_scenario(skill, name: str, duration=None, html=None, meshcat=None, compile=None) -> dict:
    """``full_pose`` (a 6-D pose skill, position and orientation tracked), ``joint_space`` (a
    7-D joint skill) or ``safety_region`` (a 6-D pose latent skill in its Riemannian safety
    region, an obstacle on the demos' path). A latent skill is compiled with ``torch.compile``
    unless ``compile=False``."""
    from ncds_drake.latent_skill import LatentSkill
    from ncds_drake.systems.joint_station import build_joint_station, run_joint
    from ncds_drake.systems.pose import build_pose_station, run_pose
    latent = isinstance(skill, LatentSkill)
    compile = latent if compile is None else compile
    duration = 10.0 if duration is None else duration
    rate = LATENT_FIELD_RATE[name] if latent else 200.0
    if name == "full_pose":
        return run_pose(build_pose_station(skill, duration, rate, meshcat=meshcat, compile=compile), html=html)
    if name == "safety_region":
        from ncds_drake.systems.safety_region import build_safety_region, run_safety_region
        return run_safety_region(build_safety_region(skill, duration, rate, meshcat=meshcat, compile=compile),
                                 html=html)
    return run_joint(build_joint_station(skill, duration, rate, meshcat=meshcat, compile=compile), html=html)


def simulate(skill, scenario, duration: float | None = None, html=None, meshcat: bool = False) -> dict:
    """Build the station for ``skill`` in ``scenario`` (a Scenario or a name/path) and run it.

    Meshcat is started when it is asked for or when a replay ``html`` file is wanted; its
    address is in the result (``meshcat_url``). Nothing waits for a browser.
    """
    viewer = Meshcat() if (meshcat or html) else None
    if scenario in ROBOT_SCENARIOS:
        result = run_robot_scenario(skill, scenario, duration, html, viewer)
    else:
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        result = run(build_station(skill, scenario, meshcat=viewer), duration, html=html)
    if viewer is not None:
        result["meshcat_url"] = viewer.web_url()
    return result
