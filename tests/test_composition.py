"""A user's own Diagram: ``skill_system`` + a plain Integrator (no station) for each skill
kind reaches the skill's target; two Simulators over one skill object do not interfere."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Integrator
from pydrake.systems.sensors import ImageRgba8U

from ncds_drake.systems import skill_system
from ncds_drake.systems.skill_base import DEFAULT_RATE

# (bundled skill, rate [Hz], horizon in demo durations, tolerance as a share of the demos' extent)
CASES = {"plain": ("angle", 100.0, 2.0, 0.01), "latent": ("pose", 25.0, 2.0, 0.01),
         "vector condition": ("lasa_target", 100.0, 3.0, 0.01), "image condition": ("vision_grasp", 30.0, 2.5, 0.01),
         "modulated": ("reach", 10.0, 2.5, 0.02)}     # an eager modulated query is slow: a slower hold


def composed(skill, rate):
    """x' = skill(x) with a Drake Integrator; the condition / obstacles ports exported."""
    builder = DiagramBuilder()
    field = builder.AddSystem(skill_system(skill, rate))
    integrator = builder.AddSystem(Integrator(skill.dim))
    builder.Connect(field.GetOutputPort("velocity"), integrator.get_input_port())
    builder.Connect(integrator.get_output_port(), field.GetInputPort("state"))
    for name in ("condition", "obstacles"):
        if field.HasInputPort(name):
            builder.ExportInput(field.GetInputPort(name), name)
    builder.ExportOutput(integrator.get_output_port(), "x")
    return builder.Build(), integrator


def condition_of(skill, k=0):
    if skill.kind == "modulated":
        return skill.field.centres().ravel()
    return skill.condition_of(k) if skill.is_conditional else None


def prepare(diagram, integrator, skill, x0, condition):
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    integrator.set_integral_value(integrator.GetMyMutableContextFromRoot(context), x0)
    if condition is not None:
        port = diagram.GetInputPort("condition" if diagram.HasInputPort("condition") else "obstacles")
        if getattr(skill, "condition_config", None) is not None and skill.condition_config.kind == "image":
            image = ImageRgba8U(condition.shape[1], condition.shape[0])
            image.mutable_data[:, :, :3] = condition
            image.mutable_data[:, :, 3] = 255
            port.FixValue(context, AbstractValue.Make(image))
        else:
            port.FixValue(context, np.atleast_1d(np.asarray(condition, dtype=float)))
    simulator.Initialize()
    return simulator


def target_of(skill, condition):
    """The equilibrium the realized field has: x*(ϖ) of a conditional skill; for a latent skill
    the decoded target code μ(m(x*)), which is x* up to the decoder's reconstruction error."""
    if skill.is_conditional and skill.kind != "modulated":
        return skill.bind(condition).target
    if skill.is_latent:
        return skill.decode(skill.encode(skill.target)) if skill.kind == "latent" else \
            skill.skill.decode(skill.skill.encode(skill.target))
    return skill.target


@pytest.fixture
def skill_of(request, bundled):
    name, rate, horizon, tol = CASES[request.param]
    skill = bundled[name]
    if name == "reach":                           # the reach skill inside its safety region
        from ncds_drake.safety.field import SafetyField
        from ncds_drake.safety.riemann import GaussianObstacle
        from ncds_drake.skills import ModulatedSkill
        demo = skill.dataset.positions[0]
        skill = ModulatedSkill(SafetyField(skill, [GaussianObstacle(tuple(demo[len(demo) // 2, :3]), 0.04)]))
    return skill, rate, horizon, tol


@pytest.mark.parametrize("skill_of", list(CASES), indirect=True)
def test_a_user_diagram_reaches_the_target(skill_of):
    skill, rate, horizon, tol = skill_of
    condition = condition_of(skill)
    demos = skill.tasks[0] if hasattr(skill, "tasks") else skill.dataset
    x0 = demos.positions[0][0] if skill.kind != "conditional" or skill.condition_config.kind == "image" \
        else skill.bind(condition).dataset.positions[0][0]
    diagram, integrator = composed(skill, rate)
    simulator = prepare(diagram, integrator, skill, x0, condition)
    duration = horizon * float(np.mean([t[-1] - t[0] for t in demos.times]))
    simulator.AdvanceTo(duration)
    x = diagram.GetOutputPort("x").Eval(simulator.get_context())
    lo, hi = skill.dataset.bounds()
    extent = float(np.linalg.norm((hi - lo)[:3] if skill.units == "m, rad" else hi - lo))
    target = target_of(skill, condition)
    gap = np.linalg.norm((x - target)[:3] if skill.units == "m, rad" else x - target)
    assert gap < tol * extent, f"{skill.kind}: {gap:.4g} from the target after {duration:.1f} s"


@pytest.mark.parametrize("name", ["lasa_target", "vision_grasp", "pose"])
def test_two_simulators_over_one_skill_run_interleaved_as_they_run_alone(name, bundled):
    """One Diagram (one skill object), two contexts with different starts and conditions:
    stepping them in turn gives each exactly its lone result (the held condition and the
    zero-order hold live in each Context, not in the shared skill or system)."""
    skill = bundled[name]
    diagram, integrator = composed(skill, 30.0)
    demos = skill.tasks[0] if hasattr(skill, "tasks") else skill.dataset
    runs = [(demos.positions[0][0], condition_of(skill, 0)), (demos.positions[1][0], condition_of(skill, -1))]

    def simulators():
        return [prepare(diagram, integrator, skill, x0, c) for x0, c in runs]

    steps = np.arange(0.05, 0.6 + 1e-9, 0.05)
    alone = []
    for sim in simulators():
        for t in steps:
            sim.AdvanceTo(t)
        alone.append(diagram.GetOutputPort("x").Eval(sim.get_context()).copy())
    together = simulators()
    for t in steps:
        for sim in together:
            sim.AdvanceTo(t)
    for sim, x in zip(together, alone):
        np.testing.assert_array_equal(diagram.GetOutputPort("x").Eval(sim.get_context()), x)
    assert not np.allclose(alone[0], alone[1])


@pytest.mark.parametrize("name", ["line_skill", "pose_latent", "pose_modulated", "shape_conditional",
                                  "shape_conditional_latent"])
def test_a_system_built_without_a_rate_runs_at_its_kinds_default(name, request):
    """Each skill system's own constructor and ``skill_system`` agree on the rate by kind."""
    skill = request.getfixturevalue(name)
    system = skill_system(skill)
    assert type(system)(skill).rate == system.rate == DEFAULT_RATE[skill.kind]
