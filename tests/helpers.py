"""Independent (NumPy / MuJoCo C) reference implementations shared by the tests."""

import mujoco
import numpy as np


def random_pose(m: mujoco.MjModel, rng: np.random.Generator, joint_scale: float = 1.0) -> np.ndarray:
    """A random pose: free-root position in a 1 m box (z in [0.5, 1.5]), uniformly random
    unit quaternions (either sign), hinge/slide coordinates in [-joint_scale, joint_scale]."""
    q = np.array(m.qpos0, dtype=np.float64)
    for j in range(m.njnt):
        t, a = int(m.jnt_type[j]), int(m.jnt_qposadr[j])
        if t == mujoco.mjtJoint.mjJNT_FREE:
            q[a:a + 3] = rng.uniform(-1, 1, 3) + np.array([0.0, 0.0, 1.0])
            quat = rng.normal(size=4)
            q[a + 3:a + 7] = quat / np.linalg.norm(quat)
        elif t == mujoco.mjtJoint.mjJNT_BALL:
            quat = rng.normal(size=4)
            q[a:a + 4] = quat / np.linalg.norm(quat)
        else:
            q[a] = rng.uniform(-joint_scale, joint_scale)
    return q


def plate_force_reference(v, n, area, density, cd0):
    """Flat-plate lift and drag written from the fluid.py docstring's *uncollapsed* form:

        sin α = v̂·n,  C_D = C_D0 + 2 sin²α,  C_L = 2 sin α cos α,
        F = −½ ρ A |v|² (C_D v̂ + C_L ℓ̂),  ℓ̂ ⊥ v̂ in the plane of v̂ and n,

    with ℓ̂ the unit component of n perpendicular to v̂ (cos α = |n − (n·v̂) v̂| ≥ 0)."""
    v, n = np.asarray(v, np.float64), np.asarray(n, np.float64)
    speed = np.linalg.norm(v)
    if speed == 0:
        return np.zeros(3)
    vhat = v / speed
    sin_a = vhat @ n
    perp = n - sin_a * vhat
    cos_a = np.linalg.norm(perp)
    lhat = perp / cos_a if cos_a > 1e-15 else np.zeros(3)
    cd = cd0 + 2 * sin_a**2
    cl = 2 * sin_a * cos_a
    return -0.5 * density * area * speed**2 * (cd * vhat + cl * lhat)


def plate_geometry_reference(m: mujoco.MjModel, geom: int):
    """(normal axis, area) of a box geom: the thinnest axis, and the product of the two
    longer *full* extents."""
    size = np.array(m.geom_size[geom])
    axis = int(np.argmin(size))
    others = [2 * size[i] for i in range(3) if i != axis]
    return axis, others[0] * others[1]


def point_jacobian(m: mujoco.MjModel, d: mujoco.MjData, point, body: int) -> np.ndarray:
    """Translational Jacobian [3, nv] of a world point fixed to `body` (mj_jac; `d` must
    have been through mj_kinematics and mj_comPos, e.g. by mj_inverse)."""
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jacp, None, np.asarray(point, np.float64), body)
    return jacp
