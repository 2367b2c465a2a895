"""What every scenario run shares: simulate a built station, then publish its Meshcat replay."""

import time

import numpy as np
from pydrake.systems.analysis import Simulator

from ncds_drake.errors import NCDSError
from ncds_drake.systems.visualization import draw_trace, save_replay


def advance(station, duration: float):
    """Simulate ``station`` (its ``diagram``, ``plant``, start ``q0``, optional ``meshcat``)
    for ``duration`` seconds from q0; returns (context, wall seconds). A failure inside the
    run (a NaN, a state inside an obstacle) becomes an NCDSError naming the time and cause."""
    duration = float(duration)
    if not (np.isfinite(duration) and duration > 0):
        raise NCDSError(f"duration must be a positive number of seconds, got {duration}")
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    station.plant.SetPositions(station.plant.GetMyMutableContextFromRoot(context), station.q0)
    if station.meshcat is not None:
        station.meshcat.StartRecording(frames_per_second=32.0)
    start = time.perf_counter()
    try:
        simulator.Initialize()
        simulator.AdvanceTo(duration)
    except RuntimeError as exc:
        raise NCDSError(f"simulation stopped at t={context.get_time():.3f} s: {exc}") from None
    return context, time.perf_counter() - start


def publish_replay(meshcat, times, positions, html=None) -> dict:
    """Draw the TCP trace, stop recording and publish; ``{"html": path}`` when a file is asked for."""
    if meshcat is None:
        return {}
    draw_trace(meshcat, times, positions)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    return {"html": str(save_replay(meshcat, html))} if html else {}
