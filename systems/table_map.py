"""Where a planar skill lives on the table: skill coordinates ↔ world points.

A LASA skill's state is a point in its own plane and units (mm). ``TableMap`` puts that
plane on the table top: p_W = origin_W + scale · R(yaw) · x (x in skill units, p_W in m),
at a fixed drawing height of the tool centre point above the table.
"""

from dataclasses import dataclass

import numpy as np

from ncds_drake.errors import NCDSError


@dataclass
class TableMap:
    """Skill plane → table plane (metres per skill unit, placement, drawing height)."""

    scale: float = 0.003          # m per skill unit: 50 LASA mm become 0.15 m
    origin: tuple[float, float] = (0.45, 0.0)   # world (x, y) of the skill's origin
    yaw: float = 0.0              # rotation of the skill axes about world z [rad]
    height: float = 0.03          # TCP height above the table top [m]
    table_z: float = 0.0          # world z of the table top [m]

    def __post_init__(self):
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise NCDSError(f"table map scale must be a positive number of metres per skill unit, got {self.scale}")
        if not np.all(np.isfinite([*self.origin, self.yaw, self.height, self.table_z])):
            raise NCDSError("table map origin, yaw, height and table_z must be finite")

    @classmethod
    def centred(cls, lo, hi, centre_W=(0.45, 0.0), width: float = 0.15, yaw: float = 0.0,
                height: float = 0.03, table_z: float = 0.0) -> "TableMap":
        """Scale the box [lo, hi] (skill units) to ``width`` metres and centre it at ``centre_W``."""
        lo, hi = np.asarray(lo, dtype=float)[:2], np.asarray(hi, dtype=float)[:2]
        scale = width / float(np.max(hi - lo))
        c, s = np.cos(yaw), np.sin(yaw)
        mid = scale * np.array([[c, -s], [s, c]]) @ ((lo + hi) / 2)
        origin = (float(centre_W[0] - mid[0]), float(centre_W[1] - mid[1]))
        return cls(scale=scale, origin=origin, yaw=yaw, height=height, table_z=table_z)

    @property
    def R(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s], [s, c]])

    def to_world(self, x) -> np.ndarray:
        """Skill points (..., 2) → TCP positions p_W (..., 3) at the drawing height."""
        x = np.asarray(x, dtype=float)
        xy = np.asarray(self.origin) + self.scale * x[..., :2] @ self.R.T
        z = np.full(x.shape[:-1] + (1,), self.table_z + self.height)
        return np.concatenate([xy, z], axis=-1)

    def to_skill(self, p_W) -> np.ndarray:
        """World points (..., 3) → skill points (..., 2) (projection onto the table plane)."""
        p = np.asarray(p_W, dtype=float)
        return ((p[..., :2] - np.asarray(self.origin)) @ self.R) / self.scale

    def velocity_to_skill(self, v_W) -> np.ndarray:
        """World velocities (..., 3) in m/s → skill velocities (..., 2) (their table-plane part)."""
        v = np.asarray(v_W, dtype=float)
        return (v[..., :2] @ self.R) / self.scale

    def velocity_to_world(self, v) -> np.ndarray:
        """Skill velocities (..., 2) (skill units/s) → world velocities (..., 3) in m/s."""
        v = np.asarray(v, dtype=float)
        vxy = self.scale * v[..., :2] @ self.R.T
        return np.concatenate([vxy, np.zeros(v.shape[:-1] + (1,))], axis=-1)
