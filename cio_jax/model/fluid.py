"""Lift and drag on flat plates (fins, wings), our own model in JAX.

MJX implements only MuJoCo's inertia-box fluid model (drag, no lift) and ignores the
ellipsoid model, so we model each fluid segment (a box geom)
as a flat plate with unit normal n (its thinnest axis) and area A (the product of its two
longer full extents), moving with velocity v through still fluid of density ρ. With
α the angle of attack (sin α = v̂·n), flat-plate theory gives

    C_D(α) = C_D0 + 2 sin²α,   C_L(α) = 2 sin α cos α,
    F = −½ ρ A |v|² (C_D v̂ + C_L ℓ̂),   ℓ̂ ⊥ v̂ in the plane of v̂ and n,

and the 2 sin² / 2 sin cos part collapses to a pressure force along the normal:

    F = −ρ A |v| (v·n) n − ½ ρ A C_D0 |v| v.

The force acts at the plate's centre; its generalized force is J_pᵀ F.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.model import quaternion, rigid_body, rnea_derivatives
from cio_jax.model.character import Character

PARASITIC_DRAG = 0.05  # C_D0: skin friction of a thin plate


def plate_force(velocity, normal, area, density, parasitic_drag=PARASITIC_DRAG, xp=jnp):
    """Fluid force [3] on a plate moving at `velocity` [3] with unit `normal` [3]; `xp`:
    the array module (NumPy for the hard-physics simulation's per-substep forces)."""
    speed = xp.sqrt(xp.sum(velocity**2) + 1e-12)
    normal_speed = xp.dot(velocity, normal)
    pressure = -density * area * speed * normal_speed * normal
    skin = -0.5 * density * area * parasitic_drag * speed * velocity
    return pressure + skin


def plate_force_jacobians(velocity, normal, area, density, parasitic_drag=PARASITIC_DRAG):
    """(∂F/∂v, ∂F/∂n) [3, 3] each of `plate_force` (jnp only)."""
    speed = jnp.sqrt(jnp.sum(velocity**2) + 1e-12)
    normal_speed = jnp.dot(velocity, normal)
    eye = jnp.eye(3, dtype=velocity.dtype)
    d_speed = velocity / speed
    d_velocity = (-density * area * (normal_speed * jnp.outer(normal, d_speed) + speed * jnp.outer(normal, normal))
                  - 0.5 * density * area * parasitic_drag * (jnp.outer(velocity, d_speed) + speed * eye))
    d_normal = -density * area * speed * (normal_speed * eye + jnp.outer(normal, velocity))
    return d_velocity, d_normal


def plate_geometry(ch: Character) -> tuple[np.ndarray, np.ndarray]:
    """Per fluid geom: the index of its normal axis [G] and its area [G] (m²)."""
    size = ch.mj_model.geom_size[ch.fluid_geom]  # half extents [G, 3]
    axis = np.argmin(size, axis=1)
    area = 4.0 * np.prod(size, axis=1) / size[np.arange(len(axis)), axis]
    return axis.astype(np.int32), area


def plate_forces(ch: Character, d: rigid_body.Kinematics, qvel) -> jax.Array:
    """World forces F_g [G, 3] on the fluid plates at their centres; `d`: the kinematics of
    the current pose (`rigid_body.kinematics`)."""
    axis, area = plate_geometry(ch)
    body = ch.mj_model.geom_bodyid[ch.fluid_geom]
    pos = d.geom_xpos[ch.fluid_geom]
    normal = d.geom_xmat[ch.fluid_geom, :, axis]  # [G, 3]: column `axis` of each geom frame
    vel = rigid_body.point_velocities(d, rigid_body.body_velocities(ch, d, qvel), pos, body)
    return jax.vmap(plate_force, in_axes=(0, 0, 0, None))(vel, normal, jnp.asarray(area, qvel.dtype),
                                                          ch.spec.medium_density)


def generalized_force(ch: Character, d: rigid_body.Kinematics, qvel) -> jax.Array:
    """Σ_g J_p(g)ᵀ F_g [nv] (`plate_forces`)."""
    if ch.fluid_geom.size == 0:
        return jnp.zeros(ch.nv, dtype=qvel.dtype)
    body = ch.mj_model.geom_bodyid[ch.fluid_geom]
    return rigid_body.point_forces(ch, d, d.geom_xpos[ch.fluid_geom], body, plate_forces(ch, d, qvel))


def generalized_force_derivatives(ch: Character, d: rigid_body.Kinematics, qvel) -> tuple[jax.Array, jax.Array]:
    """(∂/∂δ, ∂/∂q̇) [nv, nv] each of `generalized_force`, δ the tangent of q
    (`rnea_derivatives`): the plates' Jacobians move with the pose (fixed forces), and the
    forces change with the plate velocities and normals (`plate_force_jacobians`)."""
    nv = ch.nv
    if ch.fluid_geom.size == 0:
        return jnp.zeros((nv, nv), qvel.dtype), jnp.zeros((nv, nv), qvel.dtype)
    axis, area = plate_geometry(ch)
    body = ch.mj_model.geom_bodyid[ch.fluid_geom]
    jac = rnea_derivatives.point_jacobians(ch, d, d.geom_xpos[ch.fluid_geom], body)  # [G, nv, 3]
    normal = d.geom_xmat[ch.fluid_geom, :, axis]
    vel = jnp.einsum("gjx,j->gx", jac, qvel)
    area = jnp.asarray(area, qvel.dtype)
    force = jax.vmap(plate_force, in_axes=(0, 0, 0, None))(vel, normal, area, ch.spec.medium_density)
    f_vel, f_normal = jax.vmap(plate_force_jacobians, in_axes=(0, 0, 0, None))(vel, normal, area,
                                                                                ch.spec.medium_density)
    moves_body = rigid_body.Tree.of(ch.mj_model).chain[body]  # [G, nv]
    d_normal = jnp.where(moves_body[:, :, None], quaternion.cross(d.cdof[None, :, :3], normal[:, None]), 0.0)
    d_vel = rnea_derivatives.point_velocity_derivative(ch, d, jac, qvel)  # [G, 3, nv]
    d_force = f_vel @ d_vel + jnp.einsum("gxy,gky->gxk", f_normal, d_normal)
    d_tangent = (rnea_derivatives.point_force_derivative(ch, d, jac, force)
                 + jnp.einsum("gjx,gxk->jk", jac, d_force))
    d_qvel = jnp.einsum("gjx,gxy,gky->jk", jac, f_vel, jac)
    return d_tangent, d_qvel
