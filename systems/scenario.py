"""Scenarios: typed dataclasses, loaded from YAML files in ``models/scenarios/``."""

from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from ncds_drake.errors import NCDSError

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "models" / "scenarios"


@dataclass
class ObstacleSpec:
    """A cylinder standing on the table (the only obstacle the drawing scenarios use).

    Placed at world ``xy`` [m], or, when ``on_demo`` ≥ 0, at that fraction of the start
    demonstration's length (0 = its start, 1 = the target).
    """

    radius: float = 0.02
    height: float = 0.15
    xy: list[float] = field(default_factory=lambda: [0.45, 0.0])
    on_demo: float = -1.0
    margin: float = 0.01      # safety margin around the cylinder for the modulation [m]


@dataclass
class Scenario:
    """Everything a simulation needs besides the skill."""

    name: str = "draw_lasa"
    duration: float = 10.0            # simulated seconds
    time_step: float = 1e-3           # plant step: 1 kHz
    field_rate: float = 200.0         # VelocityFieldSystem rate [Hz]
    start_demo: int = 0               # start at this demonstration's first sample
    start_offset: list[float] = field(default_factory=lambda: [0.0, 0.0])  # skill units
    width: float = 0.15               # the demos' bounding box becomes this wide on the table [m]
    centre: list[float] = field(default_factory=lambda: [0.45, 0.0])       # its centre, world xy [m]
    yaw: float = 0.0                  # rotation of the skill plane about world z [rad]
    height: float = 0.03              # TCP height above the table [m]
    obstacles: list[ObstacleSpec] = field(default_factory=list)
    reactivity: float = 1.0           # modulation reactivity ρ
    push_force: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])   # N, in W; zero: no push
    push_start: float = 2.0
    push_duration: float = 0.2


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A scenario by name (``draw_lasa``, ``push_recovery``, ``obstacle``) or YAML path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        raise NCDSError(f"unknown scenario {name_or_path!r}; expected one of {scenario_names()} or a YAML file")
    try:
        return yaml_load_typed(schema=Scenario, filename=str(path))
    except Exception as exc:  # noqa: BLE001 - any parse failure is the same user error
        raise NCDSError(f"{path}: not a valid scenario file: {exc}") from None
