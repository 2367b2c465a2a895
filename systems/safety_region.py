"""The ``safety_region`` scenario: a 6-D pose latent skill on the Panda inside its Riemannian
safety region (paper Fig. real_robot_riemannian_modulation).

The chain is full_pose's (``pose.py``) with the field system replaced:

    PoseState → SafeLatentSkillSystem → PoseCommand → CartesianImpedanceController → plant
                      ↑ obstacle_position (world centres o_W, from a source)

so the TCP follows the modulated latent skill ẋ = J_Φ(u) [s(‖z_e‖) f̂(z); −k z_e]
(``ncds_drake.safety``): the data guard S_D keeps the motion on the demonstrations' region
(a start outside it may move in, never further out), the obstacle guard S_O keeps the
decoded motion out of a sphere. The sphere is a ``GaussianObstacle`` of the ambient metric
in the skill's coordinates, o = o_W − c_W (c_W the pose map's centre). Its centre is an
input port fed by a source: constant by default, or piecewise constant from a
``schedule`` of (time, o_W) steps, so the region is reshaped during a run without
recalibrating or retraining anything.

Meshcat (optional) shows the robot, the demonstrations, the target, the obstacle sphere
following the port and, for a 2-D latent space, the latent safety map: S = min(S_D, S_O)
on an n×n latent grid over the encoded demonstrations' box (grown by ``pad``, as
``metrics.enlarge``), drawn as a vertex-coloured panel standing beside the robot
(``MAP_ORIGIN_W``, ``MAP_SIZE``) with the encoded demonstrations, the current latent state
and, after the run, the latent trajectory on it. The map is evaluated once per obstacle
position (one batched ``SafetyField.guards`` call); in a replay each position's map is
shown from the time the obstacle got there. ``save_safety_map`` draws the same map to PNG.
"""

from dataclasses import dataclass, field as dataclass_field

import numpy as np
import torch
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from ncds_drake.errors import NCDSError
from ncds_drake.metrics import enlarge, paper_dtwd
from ncds_drake.riemann import GaussianObstacle, fit_decoder_variance
from ncds_drake.safety import SafetyConfig, SafetyField
from ncds_drake.systems.controller import ImpedanceGains
from ncds_drake.systems.latent_system import manifold_report
from ncds_drake.systems.panda import add_panda_on_table
from ncds_drake.systems.pose import (POSE_CENTRE, R_HOME, PoseMap, _add_pose_visualization, check_pose_skill,
                                     wire_pose_loop)
from ncds_drake.systems.run_loop import advance, publish_replay
from ncds_drake.systems.safety_system import SafeLatentSkillSystem, move_obstacles
from ncds_drake.systems.station import TCP, solve_start
from ncds_drake.systems.visualization import ROOT

SAFETY_FIELD_RATE = 100.0          # Hz, the modulated latent skill's update rate
OBSTACLE_RADIUS = 0.04             # m
OBSTACLE_WEIGHT = 10.0             # w of the ambient metric's Gaussian
MAP_ORIGIN_W = (-0.45, 0.5, 0.25)  # the latent map panel's lower-left corner, world [m]
MAP_SIZE = 0.4                     # its longer side [m]; it stands in the plane y = 0.5, facing −y
MAP_GRID = 40                      # latent grid points per side
MAP_PAD = 0.5                      # the encoded demos' box grown by this fraction (metrics.enlarge)
MAP_LIFT = 0.003                   # m: lines and markers drawn this far in front of the panel
UNSAFE_RGB = (0.35, 0.0, 0.05)     # S < ρ


# ---------------------------------------------------------------------------- inputs
def default_obstacle_W(skill, centre_W=POSE_CENTRE) -> np.ndarray:
    """The sample halfway along demo 0, world [m]: an obstacle on the demonstrations' path."""
    demo = skill.dataset.positions[0]
    return np.asarray(demo[len(demo) // 2, :3], dtype=np.float64) + np.asarray(centre_W, dtype=np.float64)


def shifted_start(skill, demo: int = 0, offset=(0.0, 0.09, 0.0)) -> np.ndarray:
    """Demo ``demo``'s start pose with its position moved by ``offset`` [m] (e.g. outside the data)."""
    x = np.asarray(skill.dataset.positions[demo][0], dtype=np.float64).copy()
    x[:3] += np.asarray(offset, dtype=np.float64).reshape(3)
    return x


def _start_state(skill, start) -> tuple[np.ndarray, str]:
    if isinstance(start, (int, np.integer)) and not isinstance(start, bool):
        n = skill.dataset.n_demos
        if not 0 <= start < n:
            raise NCDSError(f"start demo must be in 0..{n - 1}, got {start}")
        return np.asarray(skill.dataset.positions[start][0], dtype=np.float64), f"demo {int(start)}"
    try:
        x = np.asarray(start, dtype=np.float64)
    except (TypeError, ValueError):
        x = None
    if x is None or x.shape != (6,) or not np.all(np.isfinite(x)):
        raise NCDSError(f"start must be a demo index or a 6-D pose state [p − c_W (m); r (rad)], got {start!r}")
    return x.copy(), "given pose"


def _obstacle_array(value, K: int | None, name: str) -> np.ndarray:
    """(K, 3) world centres from (3,) or (K, 3)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise NCDSError(f"{name} must be world centres [m], (3,) or (K, 3); got {value!r}") from None
    a = a.reshape(1, -1) if a.ndim == 1 else a
    if a.ndim != 2 or a.shape[1] != 3 or len(a) < 1 or not np.all(np.isfinite(a)):
        raise NCDSError(f"{name} must be finite world centres [m], (3,) or (K, 3); got shape {np.shape(value)}")
    if K is not None and len(a) != K:
        raise NCDSError(f"{name} has {len(a)} obstacle centres, the scenario has {K} obstacle(s)")
    return a


def _schedule(schedule, K: int) -> list:
    """[(t, (K, 3) world centres)] with 0 < t_1 < t_2 < … (finite)."""
    steps, last = [], 0.0
    for i, step in enumerate(schedule or ()):
        try:
            t, where = step
            t = float(t)
        except (TypeError, ValueError):
            raise NCDSError(f"schedule step {i} must be (time [s], obstacle centre(s) [m]), got {step!r}") from None
        if not (np.isfinite(t) and t > last):
            raise NCDSError(f"schedule times must be finite, > 0 and increasing; step {i} has t={t} after {last}")
        steps.append((t, _obstacle_array(where, K, f"schedule step {i}")))
        last = t
    return steps


def _check_clear(skill, x_start, obstacles_W, radii, centre_W, when: str) -> None:
    """Refuse an obstacle that covers the target (unreachable) or, at the start, the start."""
    c = np.asarray(centre_W)
    checks = [("target", np.asarray(skill.target)[:3] + c)]
    if x_start is not None:
        checks.append(("start", np.asarray(x_start)[:3] + c))
    for k, (o, r) in enumerate(zip(obstacles_W, radii)):
        for what, p in checks:
            gap = float(np.linalg.norm(p - o))
            if gap <= r:
                why = "the target would be unreachable" if what == "target" else "the robot would start inside it"
                raise NCDSError(f"obstacle {k} {when} (centre {np.round(o, 4).tolist()} m world, radius {r:g} m) "
                                f"covers the {what} (TCP at {np.round(p, 4).tolist()} m, {gap:.3f} m from its "
                                f"centre): {why}; move the obstacle or the {what}")


def make_safety_field(skill, obstacles_W, radius=OBSTACLE_RADIUS, weight: float = OBSTACLE_WEIGHT,
                      config: SafetyConfig = SafetyConfig(), centre_W=POSE_CENTRE,
                      calibrate: bool = False) -> SafetyField:
    """A SafetyField for a pose skill, obstacles given by world centres [m].

    The decoder variance σ(z) is the skill's own, or fitted to its demonstrations
    (``fit_decoder_variance``, under a second) when the skill file has none. The α_k are the
    field's analytic ones (S_k = ρ where the decoded distance is r_k); ``calibrate`` also runs
    the numerical calibration along latent rays (a few seconds; it refuses an obstacle that
    no latent point decodes into)."""
    from ncds_drake.latent_skill import LatentSkill
    if not isinstance(skill, LatentSkill):
        raise NCDSError(f"the safety_region scenario needs a latent skill (kind 'latent'), got "
                        f"{type(skill).__name__}: safety regions live in a decoder's latent space")
    obstacles_W = _obstacle_array(obstacles_W, None, "obstacle")
    radii = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(obstacles_W),))
    c = np.asarray(centre_W, dtype=np.float64)
    obstacles = [GaussianObstacle(tuple(o - c), float(r), float(weight)) for o, r in zip(obstacles_W, radii)]
    variance = skill.variance if skill.variance is not None else fit_decoder_variance(skill)
    field = SafetyField(skill, obstacles, config, variance=variance)
    if calibrate:
        field.calibrate()
    return field


# ---------------------------------------------------------------------------- the latent safety map
def latent_safety_grid(field: SafetyField, n: int = MAP_GRID, pad: float = MAP_PAD) -> dict:
    """[S_D, S_O] and S = min on an n×n grid over the encoded demos' box grown by ``pad``, at the
    field's current obstacle positions. Arrays are (n, n), row j = the j-th value of z₂."""
    skill = field.skill
    if skill.latent_dim != 2:
        raise NCDSError(f"the latent safety map needs a 2-D latent space, this skill's is {skill.latent_dim}-D")
    codes = [skill.encode(p) for p in skill.dataset.positions]
    allc = np.concatenate(codes)
    lo, hi = enlarge(allc.min(axis=0), allc.max(axis=0), pad)
    a, b = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    ga, gb = np.meshgrid(a, b)
    z = torch.as_tensor(np.stack([ga.ravel(), gb.ravel()], axis=1), dtype=torch.float32)
    with torch.no_grad():
        G = field.guards(z).double().numpy()
    S_D, S_O = G[:, 0].reshape(n, n), G[:, 1].reshape(n, n)
    return {"z1": a, "z2": b, "lo": lo, "hi": hi, "S_D": S_D, "S_O": S_O, "S": np.minimum(S_D, S_O),
            "codes": codes, "target_code": skill.encode(skill.target), "rho": field.config.rho, "nu": field.config.nu}


def safety_colours(S: np.ndarray, rho: float, nu: float) -> np.ndarray:
    """RGB (…, 3): dark red where S < ρ (unsafe), RdYlGn from ρ (red) to ν (green, inactive) above."""
    import matplotlib
    frac = np.clip((np.asarray(S) - rho) / (nu - rho), 0.0, 1.0)
    rgb = np.asarray(matplotlib.colormaps["RdYlGn"](frac))[..., :3]
    rgb[np.asarray(S) < rho] = UNSAFE_RGB
    return rgb


class SafetyMapView:
    """The latent safety map as a Meshcat panel (module docstring); z ↦ a point on the panel."""

    def __init__(self, meshcat, field: SafetyField, centre_W=POSE_CENTRE, origin_W=MAP_ORIGIN_W,
                 size: float = MAP_SIZE, n: int = MAP_GRID, pad: float = MAP_PAD):
        self.meshcat, self.field, self.n, self.pad = meshcat, field, int(n), float(pad)
        self.centre_W = np.asarray(centre_W, dtype=np.float64)
        self.origin_W = np.asarray(origin_W, dtype=np.float64)
        self.path = f"{ROOT}/safety_map"
        self._maps = {}            # obstacle centres (bytes) → Meshcat path of its map
        self._shown = None
        grid = latent_safety_grid(field, self.n, self.pad)
        self.lo, self.hi = grid["lo"], grid["hi"]
        self.scale = float(size) / float(np.max(self.hi - self.lo))      # m per latent unit, both axes
        for i, code in enumerate(grid["codes"]):
            meshcat.SetLine(f"{self.path}/demos/{i}", self.to_world(code).T, 2.0, Rgba(0.05, 0.05, 0.05, 1))
        meshcat.SetObject(f"{self.path}/target", Sphere(0.005), Rgba(0.85, 0.1, 0.1, 1))
        meshcat.SetTransform(f"{self.path}/target", RigidTransform(self.to_world(grid["target_code"])))
        meshcat.SetObject(f"{self.path}/state", Sphere(0.006), Rgba(0.1, 0.35, 0.9, 1))
        self._add_map(grid, self._key())

    def to_world(self, z, lift: float = MAP_LIFT) -> np.ndarray:
        """Latent points (…, 2) → world points (…, 3) on the panel (z₁ → world x, z₂ → world z),
        ``lift`` in front of it (towards −y)."""
        z = np.asarray(z, dtype=np.float64)
        u = (z[..., 0] - self.lo[0]) * self.scale
        v = (z[..., 1] - self.lo[1]) * self.scale
        return np.stack([self.origin_W[0] + u, np.full_like(u, self.origin_W[1] - lift), self.origin_W[2] + v], axis=-1)

    def _key(self) -> bytes:
        return np.round(np.array([o.center for o in self.field.obstacles]), 9).tobytes()

    def _add_map(self, grid: dict, key: bytes, time: float | None = None) -> None:
        n = self.n
        ga, gb = np.meshgrid(grid["z1"], grid["z2"])
        vertices = self.to_world(np.stack([ga.ravel(), gb.ravel()], axis=1), lift=0.0)
        i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1))
        v00 = (j * n + i).ravel()
        faces = np.concatenate([np.stack([v00, v00 + 1, v00 + n + 1]), np.stack([v00, v00 + n + 1, v00 + n])], axis=1)
        colours = safety_colours(grid["S"].ravel(), grid["rho"], grid["nu"])
        path = f"{self.path}/S/{len(self._maps)}"
        self.meshcat.SetTriangleColorMesh(path, np.asfortranarray(vertices.T), np.asfortranarray(faces, dtype=np.int32),
                                          np.asfortranarray(colours.T))
        if time is not None and time > 0:
            self.meshcat.SetProperty(path, "visible", False, time_in_recording=0.0)
        self.meshcat.SetProperty(path, "visible", True, time_in_recording=time)
        if self._shown is not None:
            self.meshcat.SetProperty(self._maps[self._shown], "visible", False, time_in_recording=time)
        self._maps[key], self._shown = path, key

    def show(self, obstacles_W: np.ndarray, time: float | None = None) -> None:
        """Show the map for these obstacle centres (world, (K, 3)); evaluated once per position."""
        move_obstacles(self.field, (np.asarray(obstacles_W) - self.centre_W).ravel())
        key = self._key()
        if key == self._shown:
            return
        if key in self._maps:
            self.meshcat.SetProperty(self._maps[self._shown], "visible", False, time_in_recording=time)
            self.meshcat.SetProperty(self._maps[key], "visible", True, time_in_recording=time)
            self._shown = key
            return
        self._add_map(latent_safety_grid(self.field, self.n, self.pad), key, time)

    def mark(self, z, time: float | None = None) -> None:
        self.meshcat.SetTransform(f"{self.path}/state", RigidTransform(self.to_world(np.asarray(z)[:2], 2 * MAP_LIFT)),
                                  time_in_recording=time)

    def draw_path(self, latent_path: np.ndarray) -> None:
        self.meshcat.SetLine(f"{self.path}/trajectory", np.ascontiguousarray(self.to_world(latent_path).T), 3.0,
                             Rgba(0.1, 0.35, 0.9, 1))


class SafetyVisual(LeafSystem):
    """The obstacle spheres and the latent state in Meshcat, 32 times a second.

    .. pydrake_system::

        name: SafetyVisual
        input_ports:
        - obstacle_position
        - latent_state

    ``obstacle_position`` (3·K) are the world centres [m] (the sphere at ``{ROOT}/obstacles/k``
    follows them, and the map is switched to theirs); ``latent_state`` (d) is z, marked on the
    map. Transforms carry the context time, so a recording replays them.
    """

    def __init__(self, meshcat, radii, view: SafetyMapView | None, latent_dim: int, period: float = 1 / 32):
        super().__init__()
        self.meshcat, self.view, self.radii = meshcat, view, [float(r) for r in radii]
        self._o = self.DeclareVectorInputPort("obstacle_position", 3 * len(self.radii))
        self._z = self.DeclareVectorInputPort("latent_state", latent_dim)
        for k, r in enumerate(self.radii):
            meshcat.SetObject(f"{ROOT}/obstacles/{k}", Sphere(r), Rgba(0.9, 0.45, 0.1, 0.6))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _publish(self, context):
        t = context.get_time()
        o = np.asarray(self._o.Eval(context)).reshape(-1, 3)
        for k, p in enumerate(o):
            self.meshcat.SetTransform(f"{ROOT}/obstacles/{k}", RigidTransform(p), time_in_recording=t)
        if self.view is not None:
            self.view.show(o, t)
            self.view.mark(self._z.Eval(context), t)


def save_safety_map(path, field: SafetyField, latent_path=None, n: int = MAP_GRID, pad: float = MAP_PAD,
                    title: str | None = None):
    """The latent safety map (field's current obstacles) with the encoded demos and an optional
    latent trajectory, as a PNG (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path
    grid = latent_safety_grid(field, n, pad)
    extent = (grid["lo"][0], grid["hi"][0], grid["lo"][1], grid["hi"][1])
    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    ax.imshow(safety_colours(grid["S"], grid["rho"], grid["nu"]), origin="lower", extent=extent,
              interpolation="bilinear", aspect="equal")
    ga, gb = np.meshgrid(grid["z1"], grid["z2"])
    ax.contour(ga, gb, grid["S"], levels=[grid["rho"]], colors="black", linewidths=1.2)
    ax.contour(ga, gb, grid["S"], levels=[grid["nu"]], colors="black", linewidths=0.8, linestyles="dashed")
    for i, code in enumerate(grid["codes"]):
        ax.plot(code[:, 0], code[:, 1], color="black", lw=1.0, label="encoded demos" if i == 0 else None)
    ax.plot(*grid["target_code"], marker="*", color="red", ms=12, ls="none", label="target")
    if latent_path is not None:
        z = np.asarray(latent_path)
        ax.plot(z[:, 0], z[:, 1], color="tab:blue", lw=2.0, label="latent trajectory")
        ax.plot(*z[0], "o", color="tab:blue", ms=5)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("z₁")
    ax.set_ylabel("z₂")
    ax.set_title(title or f"S = min(S_D, S_O): unsafe below ρ={grid['rho']:g} (solid), inactive above "
                 f"ν={grid['nu']:g} (dashed)", fontsize=8)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


# ---------------------------------------------------------------------------- the station
@dataclass
class SafetyStation:
    """A built safety_region station: the diagram and what ``run_safety_region`` needs."""

    diagram: object
    plant: object
    scene_graph: object
    skill: object
    field: SafetyField
    pose_map: PoseMap
    q0: np.ndarray
    x_start: np.ndarray
    start: str
    reference_demo: int                # the start's demo, or the demo starting nearest to a given start
    duration: float
    obstacles_W: np.ndarray            # (K, 3) world centres at t = 0
    radii: np.ndarray                  # (K,) m
    schedule: list                     # [(t, (K, 3) world centres)]
    safety_system: SafeLatentSkillSystem
    loggers: dict = dataclass_field(default_factory=dict)
    meshcat: object = None
    view: SafetyMapView | None = None


def _obstacle_source(initial: np.ndarray, schedule: list) -> LeafSystem:
    if not schedule:
        return ConstantVectorSource(initial.ravel())
    breaks = [0.0] + [t for t, _ in schedule]
    samples = [initial.ravel()] + [where.ravel() for _, where in schedule]
    breaks.append(breaks[-1] + 1.0)          # the last sample holds from its time on
    samples.append(samples[-1])
    return TrajectorySource(PiecewisePolynomial.ZeroOrderHold(breaks, np.column_stack(samples)))


def build_safety_region(skill, duration: float = 10.0, field_rate: float = SAFETY_FIELD_RATE, start=0,
                        obstacle=None, radius=OBSTACLE_RADIUS, weight: float = OBSTACLE_WEIGHT, schedule=(),
                        meshcat=None, centre_W=POSE_CENTRE, gains: ImpedanceGains | None = None,
                        time_step: float = 1e-3, compile: bool = False, config: SafetyConfig = SafetyConfig(),
                        field: SafetyField | None = None, map_grid: int = MAP_GRID) -> SafetyStation:
    """The safety_region Diagram for a 6-D pose latent ``skill``.

    ``start``: a demo index (its first sample) or a 6-D pose state (may lie outside the
    demonstrations). ``obstacle``: world centre(s) [m], (3,) or (K, 3); default: the given
    field's, else halfway along demo 0 (``default_obstacle_W``). ``schedule``: (time [s], centre(s)) steps of a
    piecewise-constant obstacle source. ``field``: a SafetyField of this skill to
    reuse (its radii and weights are used, it is moved to ``obstacle``); by default one is made
    (``make_safety_field``, about two seconds). ``compile``: torch.compile the skill's chart and the field's
    decoder Jacobian. Raises NCDSError for a non-latent skill, an obstacle covering the target
    (at any scheduled position) or the start, or a start out of the Panda's reach.
    """
    from ncds_drake.latent_skill import LatentSkill
    if not isinstance(skill, LatentSkill):
        raise NCDSError(f"the safety_region scenario needs a latent skill (kind 'latent'), got "
                        f"{type(skill).__name__}: safety regions live in a decoder's latent space")
    check_pose_skill(skill)
    if not (np.isfinite(duration) and duration > 0):
        raise NCDSError(f"duration must be a positive number of seconds, got {duration}")
    centre_W = tuple(float(c) for c in np.asarray(centre_W, dtype=np.float64).reshape(3))
    pose_map = PoseMap(centre_W, R_HOME)
    x_start, start_label = _start_state(skill, start)
    for name, x in (("start", x_start), ("target", np.asarray(skill.target))):
        if np.linalg.norm(x[3:]) >= np.pi:
            raise NCDSError(f"the {name} orientation r has ‖r‖ = {np.linalg.norm(x[3:]):.4g} ≥ π, "
                            "outside the first cover")
    if field is not None:
        if field.skill is not skill:
            raise NCDSError("the given safety field belongs to another skill")
        K = len(field.obstacles)
        radii = np.array([o.radius for o in field.obstacles])
    if obstacle is None:
        obstacle = (default_obstacle_W(skill, centre_W) if field is None else
                    np.array([o.center for o in field.obstacles]) + np.asarray(centre_W))
    obstacles_W = _obstacle_array(obstacle, K if field is not None else None, "obstacle")
    K = len(obstacles_W)
    if field is None:
        radii = np.broadcast_to(np.asarray(radius, dtype=np.float64), (K,)).copy()
        if not np.all(np.isfinite(radii) & (radii > 0)):
            raise NCDSError(f"obstacle radius must be > 0 m, got {radius}")
    steps = _schedule(schedule, K)
    _check_clear(skill, x_start, obstacles_W, radii, centre_W, "at t=0")
    for t, where in steps:
        _check_clear(skill, None, where, radii, centre_W, f"at t={t:g} s")
    if field is None:
        field = make_safety_field(skill, obstacles_W, radii, weight, config, centre_W)
    else:
        field.move(obstacles_W - np.asarray(centre_W))

    builder = DiagramBuilder()
    plant, scene_graph = add_panda_on_table(builder, time_step)
    q0 = solve_start(plant, pose_map.to_transform(x_start))

    safe = builder.AddNamedSystem("safe_latent_skill", SafeLatentSkillSystem(field, field_rate, centre_W, compile))
    source = builder.AddNamedSystem("obstacle_source", _obstacle_source(obstacles_W, steps))
    builder.Connect(source.get_output_port(), safe.GetInputPort("obstacle_position"))
    loggers = wire_pose_loop(builder, plant, safe, skill.target, pose_map, q0, gains)
    loggers.update({"safety": LogVectorOutput(safe.GetOutputPort("safety"), builder, 0.01),
                    "latent_state": LogVectorOutput(safe.GetOutputPort("latent_state"), builder, 0.01),
                    "obstacle": LogVectorOutput(source.get_output_port(), builder, 0.01)})
    view = None
    if meshcat is not None:
        _add_pose_visualization(builder, scene_graph, meshcat, skill, pose_map)
        if skill.latent_dim == 2:
            view = SafetyMapView(meshcat, field, centre_W, n=map_grid)
        visual = builder.AddNamedSystem("safety_visual", SafetyVisual(meshcat, radii, view, skill.latent_dim))
        builder.Connect(source.get_output_port(), visual.GetInputPort("obstacle_position"))
        builder.Connect(safe.GetOutputPort("latent_state"), visual.GetInputPort("latent_state"))
    diagram = builder.Build()
    starts = np.array([p[0, :3] for p in skill.dataset.positions])
    reference = (int(start) if start_label.startswith("demo")
                 else int(np.argmin(np.linalg.norm(starts - x_start[:3], axis=1))))
    return SafetyStation(diagram, plant, scene_graph, skill, field, pose_map, q0, x_start, start_label, reference,
                         float(duration), obstacles_W, radii, steps, safe, loggers, meshcat, view)


def obstacle_clearance(positions: np.ndarray, obstacles: np.ndarray, radii) -> np.ndarray:
    """(N,): the TCP's distance to the nearest sphere surface at each sample [m] (< 0: inside);
    ``positions`` (N, 3), ``obstacles`` (N, 3·K) world centres at the same samples."""
    o = np.asarray(obstacles).reshape(len(positions), -1, 3)
    return (np.linalg.norm(np.asarray(positions)[:, None, :] - o, axis=-1) - np.asarray(radii)[None]).min(axis=1)


def run_safety_region(station: SafetyStation, duration: float | None = None, html=None, png=None) -> dict:
    """Simulate and measure: final position [mm] and orientation [deg] errors (the plant's own
    TCP pose), the paper's "DTWD" of the TCP path against ``reference_demo`` [mm] (the avoidance
    is meant to make it differ), the TCP's least clearance to the obstacle sphere(s) [m] (from the logged TCP path
    and the obstacle positions at the same samples), the guards' least values (S < ρ is unsafe),
    the distance to the decoder's manifold, the time per field update, real-time factor and
    wall seconds, and the logs. ``png``: also save the latent safety map (final obstacle
    position) with the latent trajectory."""
    duration = float(station.duration if duration is None else duration)
    station.safety_system.reset_timing()
    context, wall = advance(station, duration)
    plant_context = station.plant.GetMyMutableContextFromRoot(context)
    pm, skill, field = station.pose_map, station.skill, station.field
    X_WE = station.plant.GetFrameByName(TCP).CalcPoseInWorld(plant_context)
    X_target = pm.to_transform(skill.target)
    R_err = X_WE.rotation().inverse().multiply(X_target.rotation())

    def log(name):
        return station.loggers[name].FindLog(context)
    times, positions = log("position").sample_times(), log("position").data().T
    safety, latent = log("safety").data().T, log("latent_state").data().T
    clearance = obstacle_clearance(positions, log("obstacle").data().T, station.radii)
    saturated = log("saturated").data().ravel()
    updates = 1e3 * np.asarray(station.safety_system.update_seconds)
    rho = field.config.rho
    result = {
        "scenario": "safety_region", "skill": getattr(skill.dataset, "name", None), "start": station.start,
        "duration": duration, "field_rate_hz": station.safety_system.rate,
        "wall_seconds": wall, "real_time_factor": duration / wall,
        "final_position_error_mm": 1e3 * float(np.linalg.norm(X_WE.translation() - X_target.translation())),
        "final_orientation_error_deg": float(np.degrees(R_err.ToAngleAxis().angle())),
        "path_paper_dtwd_mm": 1e3 * paper_dtwd(positions, pm.to_world_positions(
            skill.dataset.positions[station.reference_demo])),
        "reference_demo": station.reference_demo,
        "min_obstacle_clearance_m": float(clearance.min()),
        "min_obstacle_clearance_time": float(times[np.argmin(clearance)]),
        "min_clearance_m": float(clearance.min()),
        "entered_obstacle": bool(clearance.min() < 0),
        "safety_min_S_D": float(safety[:, 0].min()), "safety_min_S_O": float(safety[:, 1].min()),
        "safety_unsafe_fraction": float(np.mean(safety.min(axis=1) < rho)),
        "field_update_ms_mean": float(updates.mean()), "field_update_ms_median": float(np.median(updates)),
        "field_update_ms_max": float(updates.max()), "field_updates": int(len(updates)),
        "saturated_fraction": float(np.mean(saturated > 0)) if saturated.size else 0.0,
        "times": times.tolist(), "tcp_path": positions.tolist(), "states": log("state").data().T.tolist(),
        "latent_path": latent.tolist(), "safety": safety.tolist(), "clearance_m": clearance.tolist(),
        "obstacle_path": log("obstacle").data().T.tolist(), "target_position": X_target.translation().tolist(),
    }
    result.update(manifold_report(station.loggers, context))
    if station.view is not None:
        station.view.draw_path(latent)
    if png is not None:
        result["png"] = str(save_safety_map(png, field, latent))
    result.update(publish_replay(station.meshcat, times, positions, html))
    return result
