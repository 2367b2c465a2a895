"""Run a station and measure what the issue asks for: the TCP path, the final error, the
paper's metric against the mapped demonstration, obstacle clearance, real-time factor."""

import time

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from ncds_drake.errors import NCDSError
from ncds_drake.metrics import paper_dtwd
from ncds_drake.systems.scenario import Scenario, load_scenario
from ncds_drake.systems.station import Station, build_station
from ncds_drake.systems.visualization import draw_trace, save_replay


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
    if not (np.isfinite(duration) and duration > 0):
        raise NCDSError(f"duration must be a positive number of seconds, got {duration}")
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    station.plant.SetPositions(station.plant.GetMyMutableContextFromRoot(context), station.q0)
    meshcat = station.meshcat
    if meshcat is not None:
        meshcat.StartRecording(frames_per_second=32.0)
    start = time.perf_counter()
    try:
        simulator.Initialize()
        simulator.AdvanceTo(duration)
    except RuntimeError as exc:
        raise NCDSError(f"simulation stopped at t={context.get_time():.3f} s: {exc}") from None
    wall = time.perf_counter() - start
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
    if meshcat is not None:
        draw_trace(meshcat, times, positions)
        meshcat.StopRecording()
        meshcat.PublishRecording()
        if html:
            result["html"] = str(save_replay(meshcat, html))
    return result


def simulate(skill, scenario, duration: float | None = None, html=None, meshcat: bool = False) -> dict:
    """Build the station for ``skill`` in ``scenario`` (a Scenario or a name/path) and run it.

    Meshcat is started when it is asked for or when a replay ``html`` file is wanted; its
    address is in the result (``meshcat_url``). Nothing waits for a browser.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    viewer = None
    if meshcat or html:
        viewer = Meshcat()
    result = run(build_station(skill, scenario, meshcat=viewer), duration, html=html)
    if viewer is not None:
        result["meshcat_url"] = viewer.web_url()
    return result
