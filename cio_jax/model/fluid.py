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

from cio_jax.model import rigid_body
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
