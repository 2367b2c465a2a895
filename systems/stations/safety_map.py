"""The latent safety map of a 2-D latent skill: in Meshcat beside the robot, and as a PNG.

S = min(S_D, S_O) on an n×n latent grid over the encoded demonstrations' box (grown by
``pad``, as ``metrics.enlarge``), drawn as a vertex-coloured panel standing beside the robot
(``MAP_ORIGIN_W``, ``MAP_SIZE``) with the encoded demonstrations, the current latent state
and, after the run, the latent trajectory on it. The map is evaluated once per obstacle
position (one batched ``SafetyField.guards`` call); in a replay each position's map is shown
from the time the obstacle got there. ``save_safety_map`` draws the same map to PNG.
"""

from pathlib import Path

import numpy as np
import torch
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from ncds_drake.errors import NCDSError
from ncds_drake.evaluation.metrics import enlarge
from ncds_drake.safety.field import SafetyField
from ncds_drake.systems.pose import POSE_CENTRE
from ncds_drake.systems.stations.visualization import ROOT

MAP_ORIGIN_W = (-0.45, 0.5, 0.25)  # the latent map panel's lower-left corner, world [m]
MAP_SIZE = 0.4                     # its longer side [m]; it stands in the plane y = 0.5, facing −y
MAP_GRID = 40                      # latent grid points per side
MAP_PAD = 0.5                      # the encoded demos' box grown by this fraction (metrics.enlarge)
MAP_LIFT = 0.003                   # m: lines and markers drawn this far in front of the panel
UNSAFE_RGB = (0.35, 0.0, 0.05)     # S < ρ


def latent_safety_grid(field: SafetyField, n: int = MAP_GRID, pad: float = MAP_PAD, centres=None) -> dict:
    """[S_D, S_O] and S = min on an n×n grid over the encoded demos' box grown by ``pad``, at the
    obstacle ``centres`` (skill coordinates; default the field's own). Arrays are (n, n), row j
    = the j-th value of z₂."""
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
        G = field.guards(z, centres).double().numpy()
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
        self.centres = field.centres()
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
        return np.round(self.centres, 9).tobytes()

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
        self.centres = self.field.check_centres(np.asarray(obstacles_W) - self.centre_W)
        key = self._key()
        if key == self._shown:
            return
        if key in self._maps:
            self.meshcat.SetProperty(self._maps[self._shown], "visible", False, time_in_recording=time)
            self.meshcat.SetProperty(self._maps[key], "visible", True, time_in_recording=time)
            self._shown = key
            return
        self._add_map(latent_safety_grid(self.field, self.n, self.pad, self.centres), key, time)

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
        - obstacles
        - latent_state

    ``obstacles`` (3·K) are the world centres [m] (the sphere at ``{ROOT}/obstacles/k``
    follows them, and the map is switched to theirs); ``latent_state`` (d) is z, marked on the
    map. Transforms carry the context time, so a recording replays them.
    """

    def __init__(self, meshcat, radii, view: SafetyMapView | None, latent_dim: int, period: float = 1 / 32):
        super().__init__()
        self.meshcat, self.view, self.radii = meshcat, view, [float(r) for r in radii]
        self._o = self.DeclareVectorInputPort("obstacles", 3 * len(self.radii))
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
                    title: str | None = None, centres=None):
    """The latent safety map (obstacles at ``centres``, default the field's own) with the encoded
    demos and an optional latent trajectory, as a PNG (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")

    import matplotlib.pyplot as plt
    grid = latent_safety_grid(field, n, pad, centres)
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
