"""Scenarios: one typed schema for every simulation, loaded from YAML (``yaml_load_typed``).

A scenario says where the skill lives on the robot (``space``: a plane on the table, the
TCP's pose, or the arm's joints), what else is in the world (cylinders on the table, a
safety region's spheres, a camera and a soft toy), what happens (a push) and how long it
runs. It never names the skill: the same scenario runs any skill of its space. The bundled
ones are ``models/scenarios/*.yaml``; a user's own file (another start, another obstacle,
another table placement) runs without touching code::

    name: my_drawing
    duration: 8.0
    start_demo: 2
    space: !Planar
      centre: [0.5, 0.1]
      obstacles:
        - {radius: 0.015, height: 0.04, on_demo: 0.5, margin: 0.025}
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from ncds_drake.errors import NCDSError

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "models" / "scenarios"


@dataclass
class Push:
    """A constant force on one body for a time window (zero force: no push)."""

    force: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])   # N, in W
    start: float = 2.0                # s
    duration: float = 0.2             # s
    body: str = "panda_hand"


@dataclass
class Cylinder:
    """A cylinder standing on the table (planar skills avoid it by modulation).

    At world ``xy`` [m], or, when ``on_demo`` ≥ 0, at that fraction of the start
    demonstration's samples (0 its start, 1 the target).
    """

    radius: float = 0.02
    height: float = 0.15
    xy: list[float] = field(default_factory=lambda: [0.45, 0.0])
    on_demo: float = -1.0
    margin: float = 0.01              # safety margin around the cylinder for the modulation [m]


@dataclass
class Sphere:
    """A sphere in the workspace: an obstacle of a latent pose skill's safety region.

    Its centre is ``centre`` (world [m]) or, when that is empty, the sample ``on_demo`` of
    the way along demonstration 0 (sample ⌊on_demo·T⌋). ``schedule`` moves it: each entry
    [t, x, y, z] puts the centre at (x, y, z) from time t on (t increasing, > 0).
    """

    centre: list[float] = field(default_factory=list)
    on_demo: float = 0.5
    radius: float = 0.04              # m
    weight: float = 10.0              # w of the ambient metric's Gaussian
    schedule: list[list[float]] = field(default_factory=list)


@dataclass
class Planar:
    """A 2-D skill drawn on the table: its demos' box scaled to ``width`` and centred at
    ``centre`` (world xy), turned by ``yaw``, the TCP ``height`` above the table.

    ``fit``: true fits the demos' box to ``width``; false takes the skill's xy as metres
    about ``centre`` (where ``ncds-drake record`` recorded them); left out, a skill in
    units "m" is placed as recorded and any other is fitted. ``towards_target`` (default
    true) turns the field's direction towards its target near the ``obstacles`` before the
    modulation (``ncds_drake.safety.convergence``); false modulates the field as it is.
    """

    width: float = 0.15               # m
    centre: list[float] = field(default_factory=lambda: [0.45, 0.0])
    yaw: float = 0.0                  # rad, about world z
    height: float = 0.03              # m
    obstacles: list[Cylinder] = field(default_factory=list)
    reactivity: float = 1.0           # the modulation's ρ
    towards_target: bool = True       # near the cylinders, turn the field towards its target first
    fit: bool | None = None


@dataclass
class Pose:
    """A 6-D pose skill x = [p_WE − c_W; Log(R_WE R_homeᵀ)] (m, rad), c_W = ``centre``.
    With ``obstacles``, the skill (a latent one) runs inside its Riemannian safety region."""

    centre: list[float] = field(default_factory=lambda: [0.45, 0.0, 0.35])
    obstacles: list[Sphere] = field(default_factory=list)
    tangential: bool = False          # the safety field's tangential term (concave obstacles)


@dataclass
class Joint:
    """A 7-D skill over the Panda's arm joints (rad), tracked by inverse dynamics."""

    velocity_gain: float = 40.0       # K_v [1/s]


@dataclass
class Vision:
    """A camera and the soft toy it sees: the skill is conditioned on the image.

    The toy lies at table ``position`` (0–2), its pose, colour and the light varied by
    ``seed``; the start is demo ``start_demo``'s (−1: one drawn by the seed), perturbed.
    ``drop_skill``: a second skill file, run once the grasp is reached. ``swap_time`` > 0:
    from then on the skill sees a photo of the toy at ``swap_position`` instead.
    """

    position: int = 0
    seed: int = 0
    hold: str = "first"               # condition on the first image, or on every frame ("live")
    camera_rate: float = 30.0         # Hz: frames rendered and encoded with hold: live (the field runs at field_rate)
    start_demo: int = -1
    drop_skill: str = ""
    swap_time: float = 0.0
    swap_position: int = 0


@dataclass
class Lcm:
    """The LCM link of ``hardware: lcm`` to a Franka driver (drake-franka-driver, run with
    ``--control_mode=torque``, or the stand-in ``ncds-drake sim-driver``).

    ``url`` empty: LCM's default (``LCM_DEFAULT_URL``, else udpm://239.255.76.67:7667?ttl=0),
    as the driver's own default. ``gravity``: "subtract" puts τ − τ_g(q) on the wire (FCI adds
    gravity itself; the driver's default), "include" the whole τ (for a driver run with
    ``--remove_gravity_compensation=true``). The link fails when no status came within
    ``start_timeout`` or the first puts an arm joint more than ``start_tolerance`` from the
    start posture, and stops commanding for good after ``stale_timeout`` without a status.
    """

    url: str = ""
    status_channel: str = "PANDA_STATUS"
    command_channel: str = "PANDA_COMMAND"
    start_timeout: float = 5.0        # s
    stale_timeout: float = 0.05       # s
    start_tolerance: float = 0.1      # rad, per arm joint
    gravity: str = "subtract"


@dataclass
class Scenario:
    """Everything a simulation needs besides the skill (module docstring). ``hardware``:
    "sim" simulates the Panda; "lcm" drives a real one (or the stand-in driver) over ``lcm``."""

    name: str = "draw_lasa"
    duration: float = 10.0            # simulated seconds
    time_step: float = 1e-3           # plant step: 1 kHz
    field_rate: float = 200.0         # update rate of a plain or conditional skill [Hz]
    latent_field_rate: float = 100.0  # update rate of a latent or modulated skill [Hz]
    # How the skill's query runs. "auto": a plain skill on the default model from its native
    # library (built in about a second the first time on a machine, then from the compile cache;
    # the numpy query where no C++ compiler builds it), every other skill's float64 numpy query.
    # True: also a latent or modulated skill's AOTInductor package (minutes the first time on a
    # machine, then seconds to load); a failed build is an error. False: numpy everywhere.
    compile: Union[bool, str] = "auto"
    start_demo: int = 0               # start at this demonstration's first sample …
    start_offset: list[float] = field(default_factory=list)   # … plus this (skill units; empty: none)
    space: Union[Planar, Pose, Joint] = field(default_factory=Planar)
    push: Push = field(default_factory=Push)
    vision: Vision | None = None
    hardware: str = "sim"
    lcm: Lcm = field(default_factory=Lcm)
    # A bad input or result (NaN, inf, a command beyond the arm's limits): "raise" ends the run
    # with the error; "stop" sends the safe stop (zero velocity, the arm braked to rest) and logs
    # when (ncds_drake.systems.fault); "auto": "stop" with hardware lcm, else "raise".
    on_fault: str = "auto"

    def __post_init__(self):
        check_scenario(self)

    @property
    def fault_mode(self) -> str:
        """``on_fault`` resolved: what the chain's guarding systems are built with."""
        if self.on_fault == "auto":
            return "stop" if self.hardware == "lcm" else "raise"
        return self.on_fault


def check_scenario(s: Scenario) -> None:
    """Refuse numbers a simulation cannot use, naming the field."""
    def positive(name, value):
        if not (np.isfinite(value) and value > 0):
            raise NCDSError(f"scenario {s.name!r}: {name} must be a positive number, got {value!r}")
    for name in ("duration", "time_step", "field_rate", "latent_field_rate"):
        positive(name, getattr(s, name))
    if s.time_step > 0.01:
        raise NCDSError(f"scenario {s.name!r}: time_step must be at most 0.01 s, got {s.time_step}")
    if not np.all(np.isfinite(s.start_offset)):
        raise NCDSError(f"scenario {s.name!r}: start_offset must be finite numbers, got {s.start_offset}")
    force = np.asarray(s.push.force, dtype=float)
    if force.shape != (3,) or not np.all(np.isfinite(force)):
        raise NCDSError(f"scenario {s.name!r}: push.force must be 3 finite numbers (N, in W), got {s.push.force}")
    if np.any(force != 0):
        positive("push.duration", s.push.duration)
    sp = s.space
    if isinstance(sp, Planar):
        positive("space.width", sp.width)
        positive("space.reactivity", sp.reactivity)
        if len(sp.centre) != 2:
            raise NCDSError(f"scenario {s.name!r}: space.centre of a Planar space is world (x, y), got {sp.centre}")
        for k, c in enumerate(sp.obstacles):
            if not (c.radius > 0 and c.height > 0 and c.margin >= 0):
                raise NCDSError(f"scenario {s.name!r}: obstacle {k} needs radius and height > 0 and margin >= 0, "
                                f"got {c}")
            if not (np.isfinite(c.on_demo) and (c.on_demo < 0 or c.on_demo <= 1)):
                raise NCDSError(f"scenario {s.name!r}: obstacle {k} on_demo must be a fraction in [0, 1] of the way "
                                f"along the start demonstration, or negative to stand at xy; got {c.on_demo!r}")
    if isinstance(sp, Pose):
        if len(sp.centre) != 3:
            raise NCDSError(f"scenario {s.name!r}: space.centre of a Pose space is world (x, y, z), got {sp.centre}")
        for k, o in enumerate(sp.obstacles):
            positive(f"obstacle {k} radius", o.radius)
            positive(f"obstacle {k} weight", o.weight)
            if o.centre and len(o.centre) != 3:
                raise NCDSError(f"scenario {s.name!r}: obstacle {k} centre must be world (x, y, z), got {o.centre}")
            if not o.centre and not (np.isfinite(o.on_demo) and 0 <= o.on_demo <= 1):
                raise NCDSError(f"scenario {s.name!r}: obstacle {k} on_demo must be a fraction in [0, 1] of the way "
                                f"along demonstration 0 (or give its centre); got {o.on_demo!r}")
            last = 0.0
            for step in o.schedule:
                if len(step) != 4 or not np.all(np.isfinite(step)) or not step[0] > last:
                    raise NCDSError(f"scenario {s.name!r}: obstacle {k} schedule steps are [t, x, y, z] with t "
                                    f"finite, > 0 and increasing; got {step} after t={last}")
                last = step[0]
        if any(len(o.schedule) != len(sp.obstacles[0].schedule) or
               [st[0] for st in o.schedule] != [st[0] for st in sp.obstacles[0].schedule] for o in sp.obstacles):
            raise NCDSError(f"scenario {s.name!r}: every obstacle's schedule must have the same times")
    if isinstance(sp, Joint):
        positive("space.velocity_gain", sp.velocity_gain)
    if s.vision is not None:
        v = s.vision
        if not isinstance(sp, Pose):
            raise NCDSError(f"scenario {s.name!r}: a vision scenario drives a Pose space")
        if v.hold not in ("first", "live"):
            raise NCDSError(f"scenario {s.name!r}: vision.hold must be 'first' or 'live', got {v.hold!r}")
        positive("vision.camera_rate", v.camera_rate)
        for name in ("position", "swap_position"):
            if not 0 <= getattr(v, name) <= 2:
                raise NCDSError(f"scenario {s.name!r}: vision.{name} must be 0, 1 or 2, got {getattr(v, name)}")
    if not (s.compile is True or s.compile is False or s.compile == "auto"):
        raise NCDSError(f"scenario {s.name!r}: compile must be true, false or 'auto', got {s.compile!r}")
    if s.on_fault not in ("auto", "raise", "stop"):
        raise NCDSError(f"scenario {s.name!r}: on_fault must be 'auto', 'raise' or 'stop', got {s.on_fault!r}")
    check_lcm(s)


def check_lcm(s: Scenario) -> None:
    """The ``hardware`` choice and the ``lcm`` block (class Lcm)."""
    if s.hardware not in ("sim", "lcm"):
        raise NCDSError(f"scenario {s.name!r}: hardware must be 'sim' or 'lcm', got {s.hardware!r}")
    link = s.lcm
    for name in ("start_timeout", "stale_timeout", "start_tolerance"):
        value = getattr(link, name)
        if not (np.isfinite(value) and value > 0):
            raise NCDSError(f"scenario {s.name!r}: lcm.{name} must be a positive number, got {value!r}")
    if link.url and "://" not in link.url:
        raise NCDSError(f"scenario {s.name!r}: lcm.url must be an LCM URL like udpm://239.255.76.67:7667?ttl=0 or "
                        f"memq://, or empty for LCM's default; got {link.url!r}")
    for name in ("status_channel", "command_channel"):
        if not getattr(link, name).strip():
            raise NCDSError(f"scenario {s.name!r}: lcm.{name} must name a channel")
    if link.status_channel == link.command_channel:
        raise NCDSError(f"scenario {s.name!r}: lcm.status_channel and lcm.command_channel must differ, both are "
                        f"{link.status_channel!r}")
    if link.gravity not in ("subtract", "include"):
        raise NCDSError(f"scenario {s.name!r}: lcm.gravity must be 'subtract' (the wire carries τ − τ_g, FCI adds "
                        f"gravity) or 'include', got {link.gravity!r}")
    if s.hardware == "lcm" and s.vision is not None:
        raise NCDSError(f"scenario {s.name!r}: hardware 'lcm' has no camera; a vision scenario runs simulated")


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path) -> Scenario:
    """A bundled scenario by name (``draw_lasa``, …, see ``scenario_names()``) or a YAML file."""
    if isinstance(name_or_path, Scenario):
        return name_or_path
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        raise NCDSError(f"unknown scenario {str(name_or_path)!r}; expected one of {scenario_names()} or a YAML file")
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=str(path))
        check_scenario(scenario)          # yaml_load_typed sets fields after __post_init__
        return scenario
    except NCDSError as exc:
        raise NCDSError(f"{path}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any parse failure is the same user error
        raise NCDSError(f"{path}: not a valid scenario file: {exc}") from None
