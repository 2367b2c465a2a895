"""Matrix modulation (paper eqs. modulation, matrixD) and its Drake system."""

import dataclasses

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, PortDataType
from pydrake.systems.primitives import Adder, ConstantVectorSource, Integrator, LogVectorOutput, MatrixGain

from ncds_drake.errors import NCDSError
from ncds_drake.safety.modulation import (
    Cylinder,
    Ellipsoid,
    Sphere,
    check_free,
    clearance,
    eigenvalues,
    modulate,
    modulation_basis,
    modulation_matrix,
    obstacle_weights,
)
from ncds_drake.systems.modulation_system import ModulationSystem

TARGET_2D = np.zeros(2)


def rotation_2d(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def linear_field(target):
    """f(x) = −(x − x*): contracting with rate 1 towards x*."""
    return lambda x: -(x - target)


def rollout(obstacles, starts, target, duration=12.0, dt=0.004, reactivity=1.0):
    """Euler steps of ẋ = G(x) f(x); returns the end states and the smallest Γ over all steps.

    Curves that slide along a boundary come within ~1e-4 of it. A step along the current,
    nearly tangent velocity leaves a convex obstacle; RK4's later stages, taken from the
    old point along a direction turned further round the obstacle, dip into it by
    ~(‖ẋ‖ dt)²/radius, which at that gap is a failure of the test's integrator, not of G.
    """
    f = linear_field(target)
    x = np.array(starts, dtype=float)
    gamma_min = np.inf
    for _ in range(int(round(duration / dt))):
        x = x + dt * modulate(obstacles, x, f(x), reactivity)
        gamma_min = min(gamma_min, min(float(o.gamma(x).min()) for o in obstacles))
    return x, gamma_min


def grid_2d(xs, ys):
    # An even number of rows never puts a start on y = 0, the line through the target and
    # the obstacles' centres, where f is parallel to r and the flow stops at a saddle on the
    # boundary (see test_start_behind_the_centre_stalls_on_the_boundary).
    X, Y = np.meshgrid(np.linspace(*xs, 10), np.linspace(*ys, 10))
    return np.stack([X.ravel(), Y.ravel()], axis=1)


def boundary_points(obstacle, count, rng):
    """Points with Γ = 1: rays from the reference point scaled by 1/Γ."""
    u = rng.standard_normal((count, obstacle.dim))
    if isinstance(obstacle, Cylinder) and obstacle.axis is not None:
        along = rng.uniform(-3, 3, count)
        u = u - np.outer(u @ obstacle.axis, obstacle.axis)
        rays = obstacle.center + u + np.outer(along, obstacle.axis)
        ref = obstacle.reference_point(rays)
    else:
        rays = obstacle.center + u
        ref = np.broadcast_to(obstacle.center, rays.shape)
    return ref + (rays - ref) / obstacle.gamma(rays)[:, None]


OBSTACLES_ON_BOUNDARY = {
    "sphere-2d": Sphere([1.0, -0.5], 0.7, margin=0.1),
    "ellipse": Ellipsoid([0.5, 1.0], [1.5, 0.4], rotation_2d(0.6)),
    "ellipsoid-3d": Ellipsoid([0.0, 1.0, 0.5], [0.5, 1.0, 2.0],
                              np.linalg.qr(np.random.default_rng(3).standard_normal((3, 3)))[0]),
    "cylinder-3d": Cylinder([1.0, 0.0, 0.0], 0.5, axis=[0.0, 1.0, 1.0], margin=0.05),
    "sphere-4d": Sphere([0.0, 1.0, 0.0, -1.0], 1.2),
}


# --- no obstacles, far away ------------------------------------------------------------

def test_no_obstacles_is_exactly_identity():
    rng = np.random.default_rng(0)
    x, v = rng.standard_normal((7, 3)), rng.standard_normal((7, 3))
    G = modulation_matrix([], x, v)
    assert G.shape == (7, 3, 3)
    assert np.array_equal(G, np.broadcast_to(np.eye(3), (7, 3, 3)))
    assert np.array_equal(modulate([], x, v), v)


def test_identity_far_away():
    sphere = Sphere([0.0, 0.0], 1.0)
    distances = np.array([2.0, 10.0, 100.0, 1e4])
    x = np.stack([distances, 0.5 * distances], axis=1)
    deviation = np.linalg.norm(modulation_matrix([sphere], x, -x) - np.eye(2), axis=(1, 2))
    assert np.all(np.diff(deviation) < 0)
    # ‖G − I‖ is proportional to (1/Γ)^(1/ρ).
    gamma = sphere.gamma(x)
    assert np.allclose(deviation * gamma, deviation[0] * gamma[0])
    assert deviation[-1] < 1e-3


def test_single_state_in_single_state_out():
    sphere = Sphere([0.0, 0.0], 1.0)
    assert modulation_matrix([sphere], [2.0, 0.0], [-1.0, 0.0]).shape == (2, 2)
    assert modulate(sphere, [2.0, 0.0], [-1.0, 0.0]).shape == (2,)
    assert clearance([sphere], [3.0, 0.0]) == pytest.approx(2.0)


# --- eigenvalues on the boundary, tail effect, the basis -------------------------------

@pytest.mark.parametrize("name", sorted(OBSTACLES_ON_BOUNDARY))
def test_boundary_removes_the_normal_component(name):
    obstacle = OBSTACLES_ON_BOUNDARY[name]
    rng = np.random.default_rng(1)
    x = boundary_points(obstacle, 50, rng)
    assert np.allclose(obstacle.gamma(x), 1.0)
    n = obstacle.normal(x)
    v = rng.standard_normal(x.shape)
    v = v - (np.abs(np.sum(n * v, axis=1)) + 0.1)[:, None] * n  # nᵀv < 0: towards it
    modulated = modulate([obstacle], x, v)
    assert np.allclose(np.sum(n * modulated, axis=1), 0.0, atol=1e-9)
    G = modulation_matrix([obstacle], x, v)
    r = obstacle.reference_direction(x)
    assert np.allclose(np.einsum("bij,bj->bi", G, r), 0.0, atol=1e-9)  # λ_r = 0
    E = modulation_basis(obstacle, x)
    tangents = E[:, :, 1:]
    # λ_τ = 2 on every tangent direction for ρ = 1.
    assert np.allclose(np.einsum("bij,bjk->bik", G, tangents), 2.0 * tangents, atol=1e-9)


@pytest.mark.parametrize("name", sorted(OBSTACLES_ON_BOUNDARY))
def test_tail_effect_velocity_leaving_is_not_bent_back(name):
    obstacle = OBSTACLES_ON_BOUNDARY[name]
    rng = np.random.default_rng(2)
    x = boundary_points(obstacle, 50, rng)
    n = obstacle.normal(x)
    v = rng.standard_normal(x.shape)
    v = v + (np.abs(np.sum(n * v, axis=1)) + 0.1)[:, None] * n  # nᵀv > 0: away from it
    G = modulation_matrix([obstacle], x, v)
    r = obstacle.reference_direction(x)
    assert np.allclose(np.einsum("bij,bj->bi", G, r), r)  # λ_r = 1
    assert np.allclose(np.sum(n * modulate([obstacle], x, v), axis=1), np.sum(n * v, axis=1))


@pytest.mark.parametrize("name", sorted(OBSTACLES_ON_BOUNDARY))
def test_basis_and_closed_form_agree(name):
    obstacle = OBSTACLES_ON_BOUNDARY[name]
    rng = np.random.default_rng(4)
    x = obstacle.center + 3.0 * rng.standard_normal((40, obstacle.dim))
    x = x[obstacle.gamma(x) > 1.05]
    n, r = obstacle.normal(x), obstacle.reference_direction(x)
    v = -n - 0.3 * rng.standard_normal(x.shape)
    v = v[np.sum(n * v, axis=1) < 0]
    x, n, r = x[: len(v)], n[: len(v)], r[: len(v)]
    E = modulation_basis(obstacle, x)
    assert np.allclose(E[:, :, 0], r)
    tangents = E[:, :, 1:]
    assert np.allclose(np.einsum("bik,bil->bkl", tangents, tangents), np.eye(obstacle.dim - 1))
    assert np.allclose(np.einsum("bi,bik->bk", n, tangents), 0.0, atol=1e-12)
    lam_r, lam_t = eigenvalues(obstacle.gamma(x))
    D = np.stack([np.diag([a] + [b] * (obstacle.dim - 1)) for a, b in zip(lam_r, lam_t)])
    expected = E @ D @ np.linalg.inv(E)
    assert np.allclose(modulation_matrix([obstacle], x, v), expected)


def test_eigenvalues_follow_matrix_d():
    gamma = np.array([1.0, 2.0, 4.0])
    lam_r, lam_t = eigenvalues(gamma, reactivity=2.0)
    assert np.allclose(lam_r, 1 - gamma ** -0.5)
    assert np.allclose(lam_t, 1 + gamma ** -0.5)
    # A larger reactivity ρ bends the field further from the obstacle.
    assert eigenvalues(2.0, reactivity=3.0)[0] < eigenvalues(2.0, reactivity=1.0)[0]


def test_sphere_reference_direction_is_the_normal():
    sphere = Sphere([1.0, 2.0, 3.0], 0.5)
    x = np.array([[3.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    assert np.allclose(sphere.reference_direction(x), sphere.normal(x))
    assert np.allclose(sphere.gamma(x), np.linalg.norm(x - sphere.center, axis=1) / 0.5)


# --- several obstacles -----------------------------------------------------------------

def test_weights():
    assert np.array_equal(obstacle_weights(np.array([[3.0, 1.5]])), [[1.0, 1.0]])
    w = obstacle_weights(np.array([[1.0, 1.0 + 1e-8, 5.0], [2.0, 2.0, 5.0], [4.0, 7.0, 5.0]]))
    assert np.allclose(w[:, 0], [1.0, 0.0, 0.0])  # on the first obstacle's boundary
    assert w[0, 1] > 0.99 and w[1, 1] < 1e-7
    assert np.allclose(w[:, 2], w[0, 2])  # equal Γ, equal weights
    # A state touching two obstacles gives both full weight.
    assert np.array_equal(obstacle_weights(np.array([[1.0], [1.0], [3.0]]))[:, 0], [1.0, 1.0, 0.0])


def two_spheres():
    return [Sphere([2.0, 0.7], 0.6), Sphere([3.2, -0.6], 0.6, margin=0.05)]


def test_several_obstacles_each_stays_impenetrable_on_its_boundary():
    obstacles = two_spheres() + [Ellipsoid([1.0, -1.5], [0.3, 0.6], rotation_2d(0.3))]
    rng = np.random.default_rng(5)
    for k, obstacle in enumerate(obstacles):
        x = boundary_points(obstacle, 200, rng)
        x = x[clearance([o for i, o in enumerate(obstacles) if i != k], x) > 1e-3]
        n = obstacle.normal(x)
        v = -x  # the linear field towards the origin
        towards = np.sum(n * v, axis=1) < 0
        modulated = modulate(obstacles, x, v)
        assert np.allclose(np.sum(n * modulated, axis=1)[towards], 0.0, atol=1e-9)
        assert np.all(np.sum(n * modulated, axis=1)[~towards] >= -1e-12)


def test_several_obstacles_modulated_field_is_continuous():
    # Segments through the gap between the spheres cross Γ_0 = Γ_1 and tail switches
    # nᵀf = 0: G f changes by O(step) along them, with no jump.
    obstacles = two_spheres()
    centers = np.array([o.center for o in obstacles])
    across = (centers[1] - centers[0]) / np.linalg.norm(centers[1] - centers[0])
    along = np.array([-across[1], across[0]])
    t = np.linspace(-0.15, 0.15, 3001)
    for offset in np.linspace(-2.0, 2.0, 9):
        path = centers.mean(axis=0) + offset * along + t[:, None] * across
        assert np.all(clearance(obstacles, path) > 0)
        velocity = modulate(obstacles, path, -path)
        jumps = np.linalg.norm(np.diff(velocity, axis=0), axis=1)
        assert np.max(jumps) < 100 * (t[1] - t[0])


def test_several_obstacles_list_order_only_matters_off_the_boundaries():
    obstacles = two_spheres()
    x = boundary_points(obstacles[0], 50, np.random.default_rng(8))
    assert np.allclose(modulation_matrix(obstacles[::-1], x, -x), modulation_matrix(obstacles, x, -x))
    far = np.array([[10.0, 10.0]])
    assert np.allclose(modulation_matrix(obstacles[::-1], far, -far),
                       modulation_matrix(obstacles, far, -far), atol=1e-2)


def test_far_obstacle_leaves_the_near_one_unchanged():
    near = Sphere([2.0, 0.0], 0.5)
    x = np.array([[2.7, 0.3], [1.4, -0.2]])
    alone = modulation_matrix([near], x, -x)
    with_far = modulation_matrix([near, Sphere([1e7, 0.0], 1.0)], x, -x)
    assert np.allclose(with_far, alone, atol=1e-6)


# --- impenetrability of integral curves --------------------------------------------------

def test_impenetrable_one_sphere():
    sphere = Sphere([2.0, 0.0], 0.8)
    starts = grid_2d((3.5, 6.0), (-1.0, 1.0))
    end, gamma_min = rollout([sphere], starts, TARGET_2D)
    assert gamma_min >= 1.0
    assert np.max(np.linalg.norm(end - TARGET_2D, axis=1)) < 1e-2


def test_impenetrable_two_spheres():
    obstacles = two_spheres()
    starts = grid_2d((4.5, 6.5), (-2.5, 2.5))
    check_free(obstacles, starts, "start")
    end, gamma_min = rollout(obstacles, starts, TARGET_2D, duration=14.0)
    assert gamma_min >= 1.0
    assert np.max(np.linalg.norm(end - TARGET_2D, axis=1)) < 1e-2


def test_impenetrable_rotated_ellipse_with_low_reactivity():
    # ρ < 1 lets curves come close (min Γ ≈ 1.03 here) before turning them. Smaller ρ
    # makes the normal dynamics near the boundary stiff (rate ~ ‖f‖/(ρ·size)), so an
    # explicit fixed step must shrink with ρ: the guarantee is for the continuous flow.
    ellipse = Ellipsoid([2.5, 0.0], [0.5, 1.2], rotation_2d(0.4))
    starts = grid_2d((4.0, 6.0), (-2.5, 2.5))
    end, gamma_min = rollout([ellipse], starts, TARGET_2D, reactivity=0.5)
    assert gamma_min >= 1.0
    assert np.max(np.linalg.norm(end - TARGET_2D, axis=1)) < 1e-2


def test_impenetrable_3d_cylinder():
    # Tilted in the y–z plane; the saddle line is the x-axis through the target and the
    # centre, which the even y–z grid avoids.
    cylinder = Cylinder([2.5, 0.0, 0.0], 0.6, axis=[0.0, 0.3, 1.0], margin=0.1)
    Y, Z = np.meshgrid(np.linspace(-2, 2, 6), np.linspace(-2, 2, 6))
    starts = np.stack([np.full(Y.size, 5.0), Y.ravel(), Z.ravel()], axis=1)
    end, gamma_min = rollout([cylinder], starts, np.zeros(3))
    assert gamma_min >= 1.0
    assert np.max(np.linalg.norm(end, axis=1)) < 1e-2


def test_start_behind_the_centre_stalls_on_the_boundary():
    # On the line through the centre and the target f is parallel to r, so G f = λ_r f
    # slows to zero at the boundary: a saddle of the modulated field, not a collision.
    sphere = Sphere([2.0, 0.0], 0.8)
    end, gamma_min = rollout([sphere], [[5.0, 0.0]], TARGET_2D)
    assert gamma_min >= 1.0
    assert end[0] == pytest.approx([2.8, 0.0], abs=1e-3)


# --- clearance -----------------------------------------------------------------------------

def test_clearance_sphere_and_cylinder_are_exact():
    sphere = Sphere([0.0, 0.0, 0.0], 1.0, margin=0.25)
    x = np.array([[3.0, 0.0, 0.0], [0.0, 0.5, 0.0], [1.0, 1.0, 1.0]])
    assert np.allclose(clearance([sphere], x), [1.75, -0.75, np.sqrt(3) - 1.25])
    cylinder = Cylinder([0.0, 0.0, 0.0], 0.5, axis=[0.0, 0.0, 2.0])
    x = np.array([[2.0, 0.0, 100.0], [0.0, 0.3, -4.0], [1.0, 1.0, 0.0]])
    assert np.allclose(clearance([cylinder], x), [1.5, -0.2, np.sqrt(2) - 0.5])
    assert np.allclose(clearance([sphere, cylinder], [[3.0, 0.0, 0.0]]), [1.75])
    assert np.array_equal(clearance([], np.ones((2, 3))), [np.inf, np.inf])


def test_clearance_ellipse_matches_dense_sampling():
    ellipse = Ellipsoid([0.5, -0.5], [2.0, 0.5], rotation_2d(0.7))
    t = np.linspace(0, 2 * np.pi, 40_000, endpoint=False)
    surface = ellipse.center + np.stack([2.0 * np.cos(t), 0.5 * np.sin(t)], axis=1) @ ellipse.rotation.T
    rng = np.random.default_rng(6)
    x = ellipse.center + 2.0 * rng.standard_normal((40, 2))
    x[0] = ellipse.center  # the degenerate point: the nearest points are the short axis' ends
    sampled = np.min(np.linalg.norm(x[:, None, :] - surface[None], axis=2), axis=1)
    sign = np.where(ellipse.gamma(x) < 1, -1.0, 1.0)
    assert np.allclose(clearance([ellipse], x), sign * sampled, atol=1e-6)
    assert clearance([ellipse], x[0]) == pytest.approx(-0.5)


def test_clearance_ellipsoid_3d_matches_dense_sampling():
    axes = np.array([1.5, 0.6, 1.0])
    ellipsoid = Ellipsoid([0.0, 0.0, 1.0], axes)
    u, v = np.meshgrid(np.linspace(0, np.pi, 400), np.linspace(0, 2 * np.pi, 800))
    sphere = np.stack([np.sin(u) * np.cos(v), np.sin(u) * np.sin(v), np.cos(u)], axis=-1).reshape(-1, 3)
    surface = ellipsoid.center + axes * sphere
    x = ellipsoid.center + 1.5 * np.random.default_rng(7).standard_normal((12, 3))
    sampled = np.min(np.linalg.norm(x[:, None, :] - surface[None], axis=2), axis=1)
    computed = clearance([ellipsoid], x)
    assert np.array_equal(computed < 0, ellipsoid.gamma(x) < 1)
    # Samples only overestimate the distance, by at most ~1e-4 at this density.
    assert np.all(np.abs(computed) <= sampled + 1e-12)
    assert np.all(sampled - np.abs(computed) < 3e-4)


# --- bad input ---------------------------------------------------------------------------

@pytest.mark.parametrize("make, field", [
    (lambda: Sphere([0.0, 0.0], 0.0), "Sphere.radius"),
    (lambda: Sphere([0.0, 0.0], -1.0), "Sphere.radius"),
    (lambda: Sphere([np.nan, 0.0], 1.0), "Sphere.center"),
    (lambda: Sphere([1.0], 1.0), "Sphere.center"),
    (lambda: Sphere([0.0, 0.0], 1.0, margin=-0.1), "Sphere.margin"),
    (lambda: Sphere([0.0, 0.0], np.nan), "Sphere.radius"),
    (lambda: Ellipsoid([0.0, 0.0], [1.0, 0.0]), "Ellipsoid.axes"),
    (lambda: Ellipsoid([0.0, 0.0], [1.0, 2.0, 3.0]), "Ellipsoid.axes"),
    (lambda: Ellipsoid([0.0, 0.0], [1.0, 2.0], [[1.0, 0.1], [0.0, 1.0]]), "Ellipsoid.rotation"),
    (lambda: Ellipsoid([0.0, 0.0], [1.0, 2.0], np.eye(3)), "Ellipsoid.rotation"),
    (lambda: Cylinder([0.0, 0.0], 1.0, axis=[0.0, 1.0]), "Cylinder.axis"),
    (lambda: Cylinder([0.0, 0.0, 0.0], 1.0), "Cylinder.axis"),
    (lambda: Cylinder([0.0, 0.0, 0.0], 1.0, axis=[0.0, 0.0, 0.0]), "Cylinder.axis"),
    (lambda: Cylinder([0.0, 0.0, 0.0], -2.0, axis=[0.0, 0.0, 1.0]), "Cylinder.radius"),
])
def test_bad_obstacles_name_the_field(make, field):
    with pytest.raises(NCDSError, match=field):
        make()


def test_replace_revalidates_a_moved_obstacle():
    sphere = Sphere([0.0, 0.0], 1.0)
    assert np.array_equal(dataclasses.replace(sphere, center=[1.0, 2.0]).center, [1.0, 2.0])
    with pytest.raises(NCDSError, match="Sphere.center"):
        dataclasses.replace(sphere, center=[np.inf, 2.0])


def test_state_inside_an_obstacle_says_which_and_how_deep():
    obstacles = [Sphere([5.0, 5.0], 1.0), Sphere([0.0, 0.0], 1.0)]
    x = np.array([[3.0, 0.0], [0.25, 0.0]])
    with pytest.raises(NCDSError, match=r"state\[1\].*obstacles\[1\].*0\.75 below"):
        modulate(obstacles, x, -x)
    with pytest.raises(NCDSError, match=r"obstacles\[1\]"):
        modulation_matrix(obstacles, x, -x)


def test_boundary_rounding_is_not_a_collision():
    sphere = Sphere([0.1, 0.2], 0.3)
    x = sphere.center + 0.3 * np.array([np.cos(1.234), np.sin(1.234)])
    assert np.all(np.isfinite(modulate([sphere], x, -x)))


def test_check_free_names_the_point_and_the_obstacle():
    obstacles = [Sphere([0.0, 0.0], 1.0), Ellipsoid([3.0, 0.0], [1.0, 0.5])]
    check_free(obstacles, [[5.0, 5.0], [0.0, 1.0]], "start")
    with pytest.raises(NCDSError, match=r"start\[1\].*obstacles\[1\] = Ellipsoid"):
        check_free(obstacles, [[5.0, 5.0], [3.2, 0.1]], "start")
    with pytest.raises(NCDSError, match=r"^target = .*obstacles\[0\] = Sphere"):
        check_free(obstacles, [0.5, 0.0], "target")


@pytest.mark.parametrize("call", [
    lambda obs: modulate(obs, np.ones((4, 3)), np.ones((4, 3))),
    lambda obs: modulate(obs, np.ones((4, 2)), np.ones((4, 3))),
    lambda obs: modulate(obs, np.ones((4, 2)), np.ones((3, 2))),
    lambda obs: modulate(obs, [[np.nan, 4.0]], [[1.0, 0.0]]),
    lambda obs: modulate(obs, [4.0, 4.0], [1.0, 0.0], reactivity=0.0),
    lambda obs: modulate(obs + [Sphere([0.0, 0.0, 0.0], 1.0)], [4.0, 4.0], [1.0, 0.0]),
    lambda obs: modulate(obs + ["sphere"], [4.0, 4.0], [1.0, 0.0]),
    lambda obs: check_free(obs, np.ones((2, 4)), "start"),
    lambda obs: clearance(obs, [[1.0, 2.0, 3.0]]),
])
def test_bad_arguments_raise(call):
    with pytest.raises(NCDSError):
        call([Sphere([0.0, 0.0], 1.0)])


# --- the Drake system ------------------------------------------------------------------


def open_loop(obstacles, state, velocity, **kwargs):
    builder = DiagramBuilder()
    modulation = builder.AddSystem(ModulationSystem(obstacles, len(state), **kwargs))
    state_source = builder.AddSystem(ConstantVectorSource(np.asarray(state, dtype=float)))
    velocity_source = builder.AddSystem(ConstantVectorSource(np.asarray(velocity, dtype=float)))
    builder.Connect(state_source.get_output_port(), modulation.GetInputPort("state"))
    builder.Connect(velocity_source.get_output_port(), modulation.GetInputPort("velocity"))
    builder.ExportOutput(modulation.GetOutputPort("velocity"), "velocity")
    diagram = builder.Build()
    return diagram, modulation, diagram.CreateDefaultContext()


def test_system_ports():
    system = ModulationSystem([Sphere([0.0, 0.0, 0.0], 1.0)], 3)
    assert [system.get_input_port(i).get_name() for i in range(system.num_input_ports())] == \
        ["state", "velocity", "obstacles", "obstacle_velocities"]
    assert system.GetInputPort("state").size() == 3
    assert system.GetInputPort("velocity").size() == 3
    assert system.GetInputPort("obstacles").get_data_type() == PortDataType.kAbstractValued
    assert [system.get_output_port(i).get_name() for i in range(system.num_output_ports())] == ["velocity", "fault"]
    assert system.GetOutputPort("velocity").size() == 3


def test_a_period_holds_the_modulated_velocity_between_updates():
    """With ``period`` the output is modulate's at the state of the last update (a zero-order
    hold, no feedthrough), refreshed at the next update; a bad state in between stops it there."""
    obstacles, f = [Sphere([2.0, 0.0], 0.8)], np.array([-3.0, -1.0])
    x1, x2 = np.array([3.0, 1.0]), np.array([3.5, -0.5])
    system = ModulationSystem(obstacles, 2, period=0.005)
    assert not system.HasDirectFeedthrough(0, 0)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    system.GetInputPort("state").FixValue(context, x1)
    system.GetInputPort("velocity").FixValue(context, f)
    simulator.Initialize()
    held = modulate(obstacles, x1, f)
    system.GetInputPort("state").FixValue(context, x2)
    np.testing.assert_allclose(system.GetOutputPort("velocity").Eval(context), held, rtol=1e-12)
    simulator.AdvanceTo(0.006)
    np.testing.assert_allclose(system.GetOutputPort("velocity").Eval(context), modulate(obstacles, x2, f), rtol=1e-12)
    assert not np.allclose(held, modulate(obstacles, x2, f))
    system.GetInputPort("state").FixValue(context, np.array([2.0, 0.1]))     # inside the sphere
    with pytest.raises(RuntimeError, match="ModulationSystem at t=0.010 s: .*inside obstacles"):
        simulator.AdvanceTo(0.011)
    with pytest.raises(NCDSError, match="period"):
        ModulationSystem(obstacles, 2, period=0.0)


def test_system_output_is_modulate_with_the_constructor_obstacles():
    obstacles = [Sphere([2.0, 0.0], 0.8), Ellipsoid([2.0, 2.0], [0.3, 0.6])]
    x, f = np.array([3.0, 1.0]), np.array([-3.0, -1.0])
    diagram, _, context = open_loop(obstacles, x, f, reactivity=2.0)
    out = diagram.GetOutputPort("velocity").Eval(context)
    assert np.allclose(out, modulate(obstacles, x, f, reactivity=2.0))
    assert not np.allclose(out, f)


def test_system_obstacles_port_moves_the_obstacle():
    obstacle = Sphere([2.0, 0.0], 0.8)
    x, f = np.array([3.0, 1.0]), np.array([-3.0, -1.0])
    diagram, modulation, context = open_loop([obstacle], x, f)
    before = diagram.GetOutputPort("velocity").Eval(context).copy()
    port = modulation.GetInputPort("obstacles")
    assert not port.HasValue(modulation.GetMyContextFromRoot(context))
    moved = dataclasses.replace(obstacle, center=[2.0, -0.5])
    port.FixValue(modulation.GetMyContextFromRoot(context), AbstractValue.Make([moved]))
    after = diagram.GetOutputPort("velocity").Eval(context)
    assert np.allclose(after, modulate([moved], x, f))
    assert not np.allclose(after, before)
    port.FixValue(modulation.GetMyContextFromRoot(context), AbstractValue.Make([]))
    assert np.allclose(diagram.GetOutputPort("velocity").Eval(context), f)


def test_system_state_inside_raises_runtime_error():
    diagram, modulation, context = open_loop([Sphere([2.0, 0.0], 0.8)], [3.0, 1.0], [-1.0, 0.0])
    port = modulation.GetInputPort("obstacles")
    port.FixValue(modulation.GetMyContextFromRoot(context), AbstractValue.Make([Sphere([3.0, 1.2], 0.5)]))
    with pytest.raises(RuntimeError, match=r"inside obstacles\[0\] = Sphere"):
        diagram.GetOutputPort("velocity").Eval(context)
    port.FixValue(modulation.GetMyContextFromRoot(context), AbstractValue.Make([Sphere([0.0, 0.0, 0.0], 1.0)]))
    with pytest.raises(RuntimeError, match="3-D"):
        diagram.GetOutputPort("velocity").Eval(context)


def test_system_rejects_bad_construction():
    with pytest.raises(NCDSError, match="dim=2"):
        ModulationSystem([Sphere([0.0, 0.0, 0.0], 1.0)], 2)
    with pytest.raises(NCDSError, match="reactivity"):
        ModulationSystem([], 2, reactivity=-1.0)


def test_system_closed_loop_simulation_avoids_the_obstacle():
    sphere = Sphere([2.0, 0.0], 0.8)
    target = np.array([0.0, 0.0])
    builder = DiagramBuilder()
    integrator = builder.AddSystem(Integrator(2))
    modulation = builder.AddSystem(ModulationSystem([sphere], 2))
    minus = builder.AddSystem(MatrixGain(-np.eye(2)))
    offset = builder.AddSystem(ConstantVectorSource(target))
    field = builder.AddSystem(Adder(2, 2))  # f(x) = −x + x*
    builder.Connect(integrator.get_output_port(), minus.get_input_port())
    builder.Connect(minus.get_output_port(), field.get_input_port(0))
    builder.Connect(offset.get_output_port(), field.get_input_port(1))
    builder.Connect(integrator.get_output_port(), modulation.GetInputPort("state"))
    builder.Connect(field.get_output_port(), modulation.GetInputPort("velocity"))
    builder.Connect(modulation.GetOutputPort("velocity"), integrator.get_input_port())
    logger = LogVectorOutput(integrator.get_output_port(), builder, publish_period=0.01)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    integrator.set_integral_value(integrator.GetMyContextFromRoot(simulator.get_mutable_context()), [4.0, 0.3])
    simulator.AdvanceTo(10.0)
    path = logger.FindLog(simulator.get_context()).data().T
    assert np.min(sphere.gamma(path)) >= 1.0
    assert np.linalg.norm(path[-1] - target) < 1e-3


# ------------------------------------------------------------------------- moving obstacles

def test_moving_obstacles_modulate_the_relative_velocity():
    sphere = Sphere([0.0, 0.0], 1.0)
    v_o = np.array([[0.4, -0.1]])
    x, f = np.array([1.5, 0.5]), np.array([-1.0, 0.2])
    expected = modulation_matrix([sphere], x, f - v_o[0]) @ (f - v_o[0]) + v_o[0]
    np.testing.assert_allclose(modulate([sphere], x, f, velocities=v_o), expected, rtol=1e-12)
    np.testing.assert_array_equal(modulate([sphere], x, f, velocities=np.zeros((1, 2))), modulate([sphere], x, f))
    # on the boundary, the velocity relative to the obstacle has no inward normal part
    for angle in np.linspace(0.0, 2 * np.pi, 13):
        n = np.array([np.cos(angle), np.sin(angle)])
        v = modulate([sphere], n, -2.0 * n, velocities=-0.5 * n[None])   # it comes at the state
        assert n @ (v - (-0.5 * n)) >= -1e-12
    with pytest.raises(NCDSError, match="obstacle velocities must be 1 × 2 finite numbers"):
        modulate([sphere], x, f, velocities=np.array([[np.nan, 0.0]]))


def test_a_hand_stays_out_of_an_obstacle_that_pursues_it():
    """An obstacle moving at 0.2 units/s straight at a hand held still by its field (f = 0
    at x* = the start): with its velocity the hand is pushed ahead and never enters; taken
    as static it is entered within the run."""
    def run(with_velocity: bool) -> float:
        x, c, dt, least = np.array([0.0, 0.0]), np.array([-1.0, 0.05]), 1e-3, np.inf
        for _ in range(8000):
            sphere, v_o = Sphere(c, 0.5), np.array([[0.2, 0.0]])
            least = min(least, float(sphere.gamma(x)))
            if least < 1.0:
                return least
            f = -0.5 * x                          # a contracting field to the origin
            x = x + dt * modulate([sphere], x, f, velocities=v_o if with_velocity else None)
            c = c + dt * v_o[0]
        return least
    assert run(True) >= 1.0
    assert run(False) < 1.0


def test_system_obstacle_velocities_port():
    obstacle = Sphere([2.0, 0.0], 0.8)
    x, f = np.array([3.0, 1.0]), np.array([-3.0, -1.0])
    diagram, modulation, context = open_loop([obstacle], x, f)
    port = modulation.GetInputPort("obstacle_velocities")
    assert port.size() == 2
    port.FixValue(modulation.GetMyContextFromRoot(context), [0.3, 0.1])
    np.testing.assert_allclose(diagram.GetOutputPort("velocity").Eval(context),
                               modulate([obstacle], x, f, velocities=np.array([[0.3, 0.1]])), rtol=1e-12)


def test_inside_the_margin_an_inward_velocity_is_turned_outward():
    sphere = Sphere([0.0, 0.0], 1.0, margin=0.5)
    for x in ([1.2, 0.0], [0.0, -1.45], [0.8, 0.8]):                # in the margin: 1 < ‖x‖ < 1.5
        x = np.asarray(x)
        n = x / np.linalg.norm(x)
        v = modulate([sphere], x, -n + 0.3 * np.array([-n[1], n[0]]))
        assert n @ v > 0, x
    np.testing.assert_allclose(modulate([sphere], [1.2, 0.0], [1.0, 0.0]), [1.0, 0.0])   # outward: unchanged
    with pytest.raises(NCDSError, match=r"inside obstacles\[0\].*Γ = 0.6 < 0.6667"):
        modulate([sphere], [0.9, 0.0], [-1.0, 0.0])
    with pytest.raises(NCDSError, match="inside"):                  # placement still refuses the margin
        check_free([sphere], [1.2, 0.0])
