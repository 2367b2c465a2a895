"""What a run is measured by, per scenario kind (``simulate.run_scenario`` calls ``measure``).

Common to all: scenario, skill, duration, wall seconds, real-time factor, the TCP path
(p_WE every 10 ms), for latent skills the distance to the decoder's manifold, the share of
samples in which the controller scaled the command down to the arm's limits (Franka's
Cartesian ones, 80 % of the joints': ``JOINT_SPEED_SHARE``; ``velocity_limited_fraction``),
and with ``on_fault: stop`` the systems that sent the safe stop, with when (``faults``). Then

- planar: final in-plane and height error to the mapped target [mm], the paper's "DTWD" of
  the path against the mapped start demonstration [mm], cylinder clearance [m];
- pose: final position [mm] and orientation [deg] errors of the plant's own TCP pose, the
  path's "DTWD" against the start demo, the share of saturated control steps; with a
  safety region also the clearance to the spheres, the guards' least values and the time
  per field update; with a camera the task the image was read as and where the grasp ended;
- joint: final joint error [rad] and TCP error [mm] (forward kinematics of q*), the TCP
  path's "DTWD" against the demo's, the saturated control steps.
"""

import numpy as np

from ncds_drake.evaluation.metrics import paper_dtwd
from ncds_drake.systems.joint import N_ARM
from ncds_drake.systems.stations.panda import TCP_FRAME
from ncds_drake.systems.stations.scenario import Joint, Planar
from ncds_drake.systems.stations.station import object_positions_W
from ncds_drake.systems.stations.vision_scene import OBJECT_SIZE

GRASP_REACHED = OBJECT_SIZE[1]   # vision: "reached" within the toy's smaller semi-axis (3 cm) of its centre, in xy


def joint_tcp(station, q_arm) -> np.ndarray:
    """Forward kinematics: TCP positions (T, 3) [m] of arm configurations (T, 7) or (7,)."""
    q_arm = np.atleast_2d(np.asarray(q_arm, dtype=np.float64))
    plant = station.plant
    context = plant.CreateDefaultContext()
    frame = plant.GetFrameByName(TCP_FRAME)
    q = np.array(station.q0, dtype=np.float64)
    out = np.zeros((len(q_arm), 3))
    for i, qa in enumerate(q_arm):
        q[:N_ARM] = qa
        plant.SetPositions(context, q)
        out[i] = frame.CalcPoseInWorld(context).translation()
    return out


def clearance_to_cylinders(positions: np.ndarray, cylinders: list) -> float | None:
    """Smallest horizontal distance from the TCP to any cylinder's surface [m] (None if none)."""
    if not cylinders:
        return None
    return float(min(np.min(np.linalg.norm(positions[:, :2] - xy, axis=1)) - r for xy, r, _h, _m in cylinders))


def clearance_to_spheres(positions: np.ndarray, obstacles: np.ndarray, radii) -> np.ndarray:
    """(N,): the TCP's distance to the nearest sphere surface at each sample [m] (< 0: inside);
    ``positions`` (N, 3), ``obstacles`` (N, 3·K) world centres at the same samples."""
    o = np.asarray(obstacles).reshape(len(positions), -1, 3)
    return (np.linalg.norm(np.asarray(positions)[:, None, :] - o, axis=-1) - np.asarray(radii)[None]).min(axis=1)


def log_of(run, context, name) -> np.ndarray:
    """Logged samples (N, n) of a logger."""
    return run.loggers[name].FindLog(context).data().T


def measure(run, context, duration: float, wall: float) -> dict:
    """The result dictionary of a finished run (module docstring)."""
    st, skill = run.station, run.skill
    log = run.loggers["position"].FindLog(context)
    times, positions = log.sample_times(), log.data().T
    out = {"scenario": st.scenario.name, "skill": skill.metadata.get("dataset"), "kind": skill.kind,
           "duration": duration, "wall_seconds": wall, "real_time_factor": duration / wall,
           "field_rate_hz": run.chain.systems["skill"].rate, "times": times.tolist(), "tcp_path": positions.tolist()}
    if "manifold_distance" in run.loggers:
        r = log_of(run, context, "manifold_distance").ravel()
        out.update({"manifold_distance_max": float(r.max()), "manifold_distance_final": float(r[-1])})
    if "limited" in run.loggers:    # the share of logged samples with the command scaled to the arm's limits
        out["velocity_limited_fraction"] = float(np.mean(log_of(run, context, "limited") > 0))
    faults = {name.split(":", 1)[1]: log_of(run, context, name).ravel() for name in run.loggers if name.startswith("fault:")}
    if faults:
        first = {name: float(times[np.argmax(f > 0)]) for name, f in faults.items() if np.any(f > 0)}
        out["faults"] = first          # system → the first logged time its fault output read 1
    sp = st.scenario.space
    if isinstance(sp, Planar):
        out.update(planar(run, positions))
    elif isinstance(sp, Joint):
        out.update(joint(run, context, positions))
    else:
        out.update(pose(run, context, positions))
        if st.spheres is not None:
            out.update(safety(run, context, times, positions))
        if st.scenario.vision is not None:
            out.update(vision(run, context, times, positions))
    return out


def planar(run, positions) -> dict:
    st, skill = run.station, run.skill
    tm = st.skill_map
    demo_W = tm.to_world(skill.dataset.positions[st.start_demo])
    target_W = tm.to_world(skill.target)
    return {"final_error_mm": 1e3 * float(np.linalg.norm(positions[-1, :2] - target_W[:2])),
            "final_height_error_mm": 1e3 * float(abs(positions[-1, 2] - target_W[2])),
            "path_paper_dtwd_mm": 1e3 * paper_dtwd(positions[:, :2], demo_W[:, :2]),
            "min_clearance_m": clearance_to_cylinders(positions, st.cylinders),
            "scale_m_per_unit": tm.scale, "mapped_demo": demo_W.tolist(), "mapped_target": target_W.tolist()}


def saturation(run, context) -> np.ndarray:
    return log_of(run, context, "saturated").ravel()


def pose(run, context, positions) -> dict:
    st, skill = run.station, run.skill
    pm = st.skill_map
    X_WE = st.plant.GetFrameByName(TCP_FRAME).CalcPoseInWorld(st.plant.GetMyContextFromRoot(context))
    demos = skill.tasks[st.scenario.vision.position] if st.scenario.vision is not None else skill.dataset
    X_target = pm.to_transform(demos.target)
    R_err = X_WE.rotation().inverse().multiply(X_target.rotation())
    demo_W = pm.to_world_positions(demos.positions[st.start_demo])
    saturated = saturation(run, context)
    return {"final_position_error_mm": 1e3 * float(np.linalg.norm(X_WE.translation() - X_target.translation())),
            "final_orientation_error_deg": float(np.degrees(R_err.ToAngleAxis().angle())),
            "path_paper_dtwd_mm": 1e3 * paper_dtwd(positions, demo_W), "reference_demo": st.start_demo,
            "saturated_fraction": float(np.mean(saturated > 0)) if saturated.size else 0.0,
            "states": log_of(run, context, "state").tolist(), "mapped_demo": demo_W.tolist(),
            "target_position": X_target.translation().tolist()}


def joint(run, context, positions) -> dict:
    st, skill = run.station, run.skill
    target = np.asarray(skill.target, dtype=np.float64)
    q_final = st.plant.GetPositions(st.plant.GetMyContextFromRoot(context))[:N_ARM]
    joints = log_of(run, context, "state")
    saturated = saturation(run, context)
    demo_W = joint_tcp(st, skill.dataset.positions[st.start_demo])
    target_W = joint_tcp(st, target)[0]
    return {"final_joint_error_rad": float(np.linalg.norm(q_final - target)),
            "final_tcp_error_mm": 1e3 * float(np.linalg.norm(joint_tcp(st, q_final)[0] - target_W)),
            "path_paper_dtwd_mm": 1e3 * paper_dtwd(positions, demo_W),
            "saturated_steps": int(np.count_nonzero(saturated > 0)), "control_steps": int(saturated.size),
            "joint_path": joints.tolist(), "joint_error": np.linalg.norm(joints - target, axis=1).tolist(),
            "demo_tcp_path": demo_W.tolist(), "target_tcp": target_W.tolist()}


def safety(run, context, times, positions) -> dict:
    st, skill = run.station, run.skill
    safety_log, latent = log_of(run, context, "safety"), log_of(run, context, "latent_state")
    obstacles = log_of(run, context, "obstacle")
    clearance = clearance_to_spheres(positions, obstacles, st.spheres.radii)
    updates = 1e3 * log_of(run, context, "update_seconds").ravel()[1:]    # the first sample is the initial state
    rho = skill.field.config.rho
    return {"start": f"demo {st.start_demo}" if not st.scenario.start_offset else "given pose",
            "min_obstacle_clearance_m": float(clearance.min()),
            "min_obstacle_clearance_time": float(times[np.argmin(clearance)]),
            "min_clearance_m": float(clearance.min()), "entered_obstacle": bool(clearance.min() < 0),
            "safety_min_S_D": float(safety_log[:, 0].min()), "safety_min_S_O": float(safety_log[:, 1].min()),
            "safety_unsafe_fraction": float(np.mean(safety_log.min(axis=1) < rho)),
            "field_update_ms_mean": float(updates.mean()), "field_update_ms_median": float(np.median(updates)),
            "field_update_ms_max": float(updates.max()), "field_updates": int(len(updates)),
            "latent_path": latent.tolist(), "safety": safety_log.tolist(), "clearance_m": clearance.tolist(),
            "obstacle_path": obstacles.tolist()}


def vision(run, context, times, positions) -> dict:
    """Where the grasp phase ended (the switch to the drop, or the end of the run) against
    where the toy really was, in xy; which object that is nearest to; what the image
    encoder predicted."""
    st = run.station
    probs = log_of(run, context, "task_probabilities")
    v = st.variation if st.swap is None else st.swap[1]     # judged against where it is last
    objects = object_positions_W(st)
    phase = log_of(run, context, "phase").ravel() if "phase" in run.loggers else None
    switched = np.flatnonzero(phase > 0) if phase is not None else np.array([], dtype=int)
    i_grasp = int(switched[0]) if len(switched) else len(times) - 1
    end = positions[i_grasp]
    d_xy = np.linalg.norm(objects - end[:2], axis=1)
    best = int(np.argmin(d_xy))
    out = {"position": int(v.label), "object_xy": v.object_xy.tolist(),
           "camera_rate_hz": st.scenario.vision.camera_rate, "hold": st.scenario.vision.hold,
           "swap": None if st.swap is None else {"time": st.swap[0], "to_position": int(v.label)},
           "predicted_at_start": int(np.argmax(probs[0])), "predicted_final": int(np.argmax(probs[-1])),
           "probability_true_min": float(probs[:, v.label].min()),
           "grasp_error_mm": 1e3 * float(d_xy[v.label]), "grasp_height_m": float(end[2]), "went_to": best,
           "reached_right_object": bool(best == v.label and d_xy[v.label] < GRASP_REACHED),
           "grasp_seconds": float(times[i_grasp]) if len(switched) else None}
    if len(switched):
        drop = run.chain.systems["drop_skill"].skill
        drop_W = st.skill_map.to_world_positions(drop.tasks[v.label].target)
        out["drop_final_error_mm"] = 1e3 * float(np.linalg.norm(positions[-1] - drop_W))
    return out


def safety_png(run, path, result):
    """The latent safety map at the final obstacle position, with the latent trajectory."""
    from ncds_drake.systems.stations.safety_map import save_safety_map
    st = run.station
    final = np.asarray(result["obstacle_path"][-1]).reshape(-1, 3) - np.asarray(st.skill_map.centre_W)
    return save_safety_map(path, run.skill.field, np.asarray(result["latent_path"]), centres=final)
