"""One way to run every scenario: ``simulate(scenario, skill)``.

It builds the station (``station.build_station``), adds the skill chain
(``chain.add_skill_chain``) and the loggers, simulates from the start configuration, and
measures what the scenario is about (``results``): final errors, the paper's "DTWD" of the
TCP path against the demonstration, clearances, the image's task, the real-time factor.
With Meshcat (``meshcat=True`` or a replay ``html`` file) the run is recorded and the
standalone replay written. A scenario with ``hardware: lcm`` runs the same chain on the
station over LCM (``lcm_station``): against the in-process stand-in driver on memq://,
else paced to the wall clock against the driver on its URL.
"""

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from ncds_drake.errors import NCDSError
from ncds_drake.skills.base import load_skill
from ncds_drake.systems.stations import results
from ncds_drake.systems.stations.chain import Chain, add_skill_chain, field_rate
from ncds_drake.systems.stations.lcm_station import advance_paced, build_lcm_station, link_report, measured_run
from ncds_drake.systems.stations.safety_map import SafetyMapView, SafetyVisual
from ncds_drake.systems.stations.scenario import Joint, Planar, load_scenario
from ncds_drake.systems.stations.sim_driver import advance_lockstep
from ncds_drake.systems.stations.station import Station, build_station
from ncds_drake.systems.stations.visualization import draw_paths, draw_planar, draw_trace, save_replay
from ncds_drake.threads import choose_threads, parameters_of, torch_threads

LOG_PERIOD = 0.01          # s: the loggers' sampling period
REPO = Path(__file__).resolve().parents[2]


def resolve(path) -> Path:
    """A file a scenario names: as given (absolute, or relative to the working directory), else
    relative to the repository (the bundled scenarios name ``models/skills/...``)."""
    p = Path(path)
    return p if p.is_absolute() or p.exists() else REPO / p


@dataclass
class Run:
    """A built simulation: the whole Diagram, its station and chain, and the loggers."""

    diagram: object
    station: Station
    chain: Chain
    loggers: dict = field(default_factory=dict)
    view: SafetyMapView | None = None

    @property
    def skill(self):
        return self.chain.skill


def build_run(scenario, skill, meshcat=None, drop=None) -> Run:
    """The Diagram of ``skill`` in ``scenario``: station, chain, loggers (and Meshcat drawings)."""
    scenario = load_scenario(scenario)
    if scenario.vision is not None and drop is None and scenario.vision.drop_skill:
        drop = load_skill(resolve(scenario.vision.drop_skill))
    builder = DiagramBuilder()
    if scenario.hardware == "lcm":
        station = build_lcm_station(scenario, skill, meshcat)
    else:
        station = build_station(scenario, skill, meshcat)
    builder.AddSystem(station.diagram)
    chain = add_skill_chain(builder, station, skill, drop)
    run = Run(None, station, chain)
    run.loggers["position"] = LogVectorOutput(station.diagram.GetOutputPort("tcp_position"), builder, LOG_PERIOD)
    saturation_period = scenario.time_step if isinstance(scenario.space, Joint) else LOG_PERIOD
    for name, port in chain.ports.items():
        if name == "update_seconds":
            period = 1.0 / field_rate(scenario, chain.skill)
        else:
            period = saturation_period if name == "saturated" else LOG_PERIOD
        run.loggers[name] = LogVectorOutput(port, builder, period)
    if station.spheres is not None:
        run.loggers["obstacle"] = LogVectorOutput(station.diagram.GetOutputPort("obstacles"), builder, LOG_PERIOD)
    if meshcat is not None:
        run.view = draw(builder, run, meshcat)
    run.diagram = builder.Build()
    return run


def draw(builder, run: Run, meshcat) -> SafetyMapView | None:
    """The skill's drawings in Meshcat: demonstrations and target (and the field on the table,
    the safety region's spheres and latent map, the vision toy's true grasp point)."""
    st, skill = run.station, run.skill
    sp = st.scenario.space
    if isinstance(sp, Planar):
        draw_planar(meshcat, skill, st.skill_map)
        return None
    if isinstance(sp, Joint):
        draw_paths(meshcat, [results.joint_tcp(st, p) for p in skill.dataset.positions],
                   results.joint_tcp(st, skill.target)[0])
        return None
    target = skill.tasks[st.scenario.vision.position].target if st.scenario.vision is not None else skill.target
    draw_paths(meshcat, [st.skill_map.to_world_positions(p) for p in skill.dataset.positions],
               st.skill_map.to_world_positions(target), camera_at=st.skill_map.centre_W)
    if st.spheres is None:
        return None
    view = SafetyMapView(meshcat, skill.field, st.skill_map.centre_W) if skill.latent_dim == 2 else None
    visual = builder.AddNamedSystem("safety_visual", SafetyVisual(meshcat, st.spheres.radii, view, skill.latent_dim))
    builder.Connect(st.diagram.GetOutputPort("obstacles"), visual.GetInputPort("obstacles"))
    builder.Connect(run.chain.ports["latent_state"], visual.GetInputPort("latent_state"))
    return view


def simulation_threads(run: Run):
    """The torch threads a run's skill is queried on: one state per query (``ncds_drake.threads``)."""
    return choose_threads(parameters_of(run.skill), 1, "simulation")


def advance(run: Run, duration: float):
    """Simulate ``run`` for ``duration`` seconds from its start configuration; returns
    (context, wall seconds). A failure inside the run (a NaN, a state inside an obstacle)
    becomes an NCDSError naming the time and cause."""
    duration = float(duration)
    if not (np.isfinite(duration) and duration > 0):
        raise NCDSError(f"duration must be a positive number of seconds, got {duration}")
    simulator = Simulator(run.diagram)
    context = simulator.get_mutable_context()
    plant = run.station.plant
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), run.station.q0)
    meshcat = run.station.meshcat
    if meshcat is not None:
        meshcat.StartRecording(frames_per_second=32.0)
    threads = simulation_threads(run)
    start = time.perf_counter()
    try:
        with torch_threads(threads):
            simulator.Initialize()
            simulator.AdvanceTo(duration)
    except RuntimeError as exc:
        raise NCDSError(f"simulation stopped at t={context.get_time():.3f} s: {exc}") from None
    return context, time.perf_counter() - start


def advance_hardware(run: Run, duration: float):
    """``advance`` for a run over LCM: against the in-process stand-in driver on memq://,
    else paced to the wall clock against the driver on the scenario's URL."""
    if not (np.isfinite(duration) and duration > 0):
        raise NCDSError(f"duration must be a positive number of seconds, got {duration}")
    if run.station.meshcat is not None:
        run.station.meshcat.StartRecording(frames_per_second=32.0)
    with torch_threads(simulation_threads(run)):
        if run.station.lcm.get_lcm_url().startswith("memq://"):
            return advance_lockstep(run, duration)
        return advance_paced(run, duration)


def publish_replay(run: Run, times, positions, latent_path=None, html=None) -> dict:
    """Draw the TCP trace (and the latent path on the safety map), stop recording and publish;
    ``{"html": path}`` when a file is asked for."""
    meshcat = run.station.meshcat
    if meshcat is None:
        return {}
    draw_trace(meshcat, times, positions)
    if run.view is not None and latent_path is not None:
        run.view.draw_path(latent_path)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    return {"html": str(save_replay(meshcat, html))} if html else {}


def run_scenario(run: Run, duration: float | None = None, html=None, png=None) -> dict:
    """Simulate a built run and measure it (``results.measure``); ``png``: also save a safety
    region's latent map with the latent trajectory."""
    duration = float(run.station.scenario.duration if duration is None else duration)
    if run.station.scenario.hardware == "lcm":
        context, wall = advance_hardware(run, duration)
        result = results.measure(measured_run(run, context), context, duration, wall)
        result.update(link_report(run.station, context))
    else:
        context, wall = advance(run, duration)
        result = results.measure(run, context, duration, wall)
    result["torch_threads"] = simulation_threads(run).threads
    if png is not None and run.station.spheres is not None:
        result["png"] = str(results.safety_png(run, png, result))
    latent = np.asarray(result["latent_path"]) if "latent_path" in result else None
    result.update(publish_replay(run, np.asarray(result["times"]), np.asarray(result["tcp_path"]), latent, html))
    return result


def simulate(scenario, skill, duration: float | None = None, html=None, meshcat=False, drop=None,
             png=None) -> dict:
    """Runs a skill in a scenario on the simulated Panda and measures the run.

    Arguments:
        scenario: A ``Scenario``, a bundled scenario's name or a YAML file.
        skill: Any skill the scenario's space runs (``station.check_skill_for``).
        duration: Simulated seconds (default the scenario's).
        html: Write a standalone Meshcat replay here (starts a Meshcat).
        meshcat: True serves a Meshcat (its address is the result's ``meshcat_url``), or a
            ``Meshcat`` of your own. Nothing waits for a browser.
        drop: The vision scenario's drop skill (default: the scenario's ``drop_skill``).
        png: A safety region's latent map with the latent path, as a PNG.

    Returns:
        The result dictionary (``results.measure``): errors, paths, clearances, the
        real-time factor. A failure inside the run is an NCDSError naming the time.
    """
    viewer = meshcat if isinstance(meshcat, Meshcat) else (Meshcat() if (meshcat or html) else None)
    result = run_scenario(build_run(scenario, skill, viewer, drop), duration, html, png)
    if viewer is not None:
        result["meshcat_url"] = viewer.web_url()
    return result
