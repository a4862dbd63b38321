"""`fluid.plate_force` against a hand computation and the docstring's uncollapsed
lift/drag form; `fluid.generalized_force` against J_pᵀ F with `mujoco.mj_jac` at each
fin's centre (swimmer)."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import plate_force_reference, plate_geometry_reference, point_jacobian, random_pose

from cio_jax.model import fluid, physics

plate_force = jax.jit(fluid.plate_force)


def test_plate_force_by_hand():
    # n = (0, 0, 1), v = (1, 0, −1), A = 0.1 m², ρ = 1000 kg/m³, C_D0 = 0.05:
    #   |v| = √2, v̂ = (1, 0, −1)/√2, sin α = v̂·n = −1/√2, cos α = 1/√2 (α = −45°)
    #   C_D = 0.05 + 2 sin²α = 1.05,  C_L = 2 sin α cos α = −1
    #   ℓ̂ = (n − sin α v̂)/cos α = (1, 0, 1)/√2
    #   ½ ρ A |v|² = ½ · 1000 · 0.1 · 2 = 100 N
    #   drag = −100 · 1.05 · v̂ = (−105/√2, 0, +105/√2) = (−74.246, 0, 74.246)
    #   lift = −100 · (−1) · ℓ̂ = (100/√2, 0, 100/√2)  = ( 70.711, 0, 70.711)
    #   F = (−5/√2, 0, 205/√2) = (−3.5355, 0, 144.957) N
    # The only deviation is the 1e-12 regulariser inside |v| (relative 2.5e-13): 1e-12.
    f = plate_force(jnp.array([1.0, 0.0, -1.0]), jnp.array([0.0, 0.0, 1.0]), 0.1, 1000.0, 0.05)
    np.testing.assert_allclose(f, [-5 / math.sqrt(2), 0.0, 205 / math.sqrt(2)], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f, [-3.5355339059, 0.0, 144.9568901432], rtol=1e-10)


def test_plate_force_matches_uncollapsed_formula():
    # Random velocities, unit normals, areas and densities against the docstring's
    # C_D / C_L / ℓ̂ form (tests/helpers.py): an algebraic identity, so only rounding
    # (and the 1e-12 regulariser, relative 1e-12 / |v|² ≤ 1e-11 here) separate them.
    rng = np.random.default_rng(3)
    for _ in range(20):
        v = rng.normal(size=3) * rng.uniform(0.3, 3)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        area, rho = rng.uniform(0.01, 1), rng.uniform(1, 1000)
        ref = plate_force_reference(v, n, area, rho, fluid.PARASITIC_DRAG)
        ours = plate_force(jnp.asarray(v), jnp.asarray(n), area, rho)  # default C_D0
        np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_plate_force_zero_at_rest_and_smooth_there():
    # Exactly zero force at v = 0 (every term has a factor v), and a finite Jacobian
    # (|v| is regularised as √(|v|² + 1e-12)): d F/d v = −ρ A 1e-6 (n nᵀ + ½ C_D0 I),
    # i.e. at most ρ A · 1.1e-6; bound it by ρ A · 1e-5.
    n = jnp.array([0.0, 0.6, 0.8])
    zero = jnp.zeros(3)
    assert np.all(np.asarray(plate_force(zero, n, 0.2, 1000.0)) == 0.0)
    jac = np.asarray(jax.jit(jax.jacfwd(fluid.plate_force))(zero, n, 0.2, 1000.0))
    assert np.all(np.isfinite(jac))
    assert np.abs(jac).max() <= 0.2 * 1000.0 * 1e-5


def test_plate_force_edge_on_is_skin_drag_only():
    # v ⊥ n (α = 0): no pressure, no lift, only skin drag F = −½ ρ A C_D0 |v| v,
    # anti-parallel to v. v = (2, 1, 0), |v| = √5, ρ A = 100, C_D0 = 0.05:
    #   F = −2.5 √5 (2, 1, 0) = (−11.180, −5.590, 0). Rounding only: 1e-12.
    f = np.asarray(plate_force(jnp.array([2.0, 1.0, 0.0]), jnp.array([0.0, 0.0, 1.0]), 0.1, 1000.0, 0.05))
    np.testing.assert_allclose(f, -2.5 * math.sqrt(5) * np.array([2.0, 1.0, 0.0]), rtol=1e-12, atol=1e-12)


def test_plate_force_face_on_is_pure_drag():
    # v ∥ n (α = 90°): C_L = 0, C_D = C_D0 + 2, F = −½ ρ A (C_D0 + 2) |v| v.
    # v = (0, 0, 3), ρ A = 100, C_D0 = 0.05: F = (0, 0, −½ · 100 · 2.05 · 9) = (0, 0, −922.5).
    f = np.asarray(plate_force(jnp.array([0.0, 0.0, 3.0]), jnp.array([0.0, 0.0, 1.0]), 0.1, 1000.0, 0.05))
    np.testing.assert_allclose(f, [0.0, 0.0, -922.5], rtol=1e-12, atol=1e-12)


def test_plate_force_is_two_sided_and_dissipative():
    # A plate has no front or back: flipping n changes nothing (exact: n appears twice).
    # And the fluid never does positive work: F·v = −ρA|v|(v·n)² − ½ρA C_D0|v|³ ≤ 0.
    rng = np.random.default_rng(4)
    for _ in range(10):
        v, n = rng.normal(size=3), rng.normal(size=3)
        n /= np.linalg.norm(n)
        f_plus = np.asarray(plate_force(jnp.asarray(v), jnp.asarray(n), 0.3, 1000.0))
        f_minus = np.asarray(plate_force(jnp.asarray(v), jnp.asarray(-n), 0.3, 1000.0))
        np.testing.assert_allclose(f_plus, f_minus, rtol=1e-15, atol=1e-12)
        assert f_plus @ v < 0


def test_plate_geometry_of_swimmer_fins(swimmer):
    # Fins are 0.14 × 0.24 × 0.01 m boxes: normal along local z (axis 2), A = 0.0336 m²
    # (hand computation), the same as the helper reading the model. Exact up to rounding.
    axis, area = fluid.plate_geometry(swimmer)
    np.testing.assert_array_equal(axis, [2, 2, 2, 2])
    np.testing.assert_allclose(area, 0.14 * 0.24, rtol=1e-14)
    for g, a, s in zip(swimmer.fluid_geom, axis, area):
        assert (a, pytest.approx(s, rel=1e-14)) == plate_geometry_reference(swimmer.mj_model, int(g))


@pytest.fixture(scope="module")
def swimmer_states(swimmer):
    ch = swimmer
    rng = np.random.default_rng(5)
    q = np.stack([random_pose(ch.mj_model, rng) for _ in range(5)])
    v = rng.normal(size=(5, ch.nv))
    return ch, q, v


def _reference_generalized_force(ch, q, v):
    m = ch.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(m, d)
    out = np.zeros(ch.nv)
    for g in ch.fluid_geom:
        axis, area = plate_geometry_reference(m, int(g))
        jacp = point_jacobian(m, d, d.geom_xpos[g], int(m.geom_bodyid[g]))
        normal = d.geom_xmat[g].reshape(3, 3)[:, axis]
        out += jacp.T @ plate_force_reference(jacp @ v, normal, area, ch.spec.medium_density,
                                              fluid.PARASITIC_DRAG)
    return out


def test_generalized_force_matches_mj_jac(swimmer_states):
    # Σ_g J_gᵀ F_g with J_g = mj_jac at the fin centre and F from the uncollapsed formula;
    # `d` from physics.forward_kinematics (as step_physics uses it). Same float64
    # kinematics and algebra: 1e-9 relative to the largest entry.
    ch, q, v = swimmer_states
    gf = jax.jit(jax.vmap(lambda q, v: fluid.generalized_force(ch, physics.forward_kinematics(ch, q), v)))
    ours = np.asarray(gf(q, v))
    for o, qq, vv in zip(ours, q, v):
        ref = _reference_generalized_force(ch, qq, vv)
        assert np.abs(ref).max() > 1.0  # the states do move the fins through the water
        np.testing.assert_allclose(o, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
        # the fluid dissipates: qvel · Σ J_gᵀ F_g = Σ F_g · v_g ≤ 0
        assert o @ vv < 0
