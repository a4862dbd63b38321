"""A standing start for models whose reference pose is not a stance (`start_pose: stand`).

Published models often come with a reference pose `q_ref` (`qpos0`, no keyframe) that no
one could start a walk from: legs spread flat in the air, feet centimetres above or below
the floor. `stand(ch)` finds the pose q nearest to q_ref that stands, as one small dense
nonlinear least-squares problem, solved by Levenberg–Marquardt (`optimistix`) in float64.

Notation (the character's own, `character.py`): pose q [nq], tangent [nv], contact points
c = 1…C at p_c(q) [3], heights above the ground plane z = 0.

    variables   y [k]: q(y) = q_ref ⊕ S y (`configuration.integrate`), S [nv, k] the dofs
                that move: every dof but the root's horizontal translation (a free root's
                x, y; a planar root's horizontal slides), so the root keeps its x, y and
                the variables are the root height, the root orientation and the joints.
    L           length scale: half the model's extent (`stat.extent`), metres → units.

    min_y ½ Σ ‖r(y)‖², r the stacked, weighted residuals (weight in brackets):

    ground      p_c,z / L                                  [W_HARD]  each contact point on the ground
    clearance   max(0, −λ_g) / L, g ∈ 𝒢                    [W_HARD]  the geoms clear of it
    limits      max(0, lo_j − q_j) + max(0, q_j − hi_j)    [W_HARD]  limited hinges/slides in range
    upright     (R_root e_z)_x, (R_root e_z)_y             [W_SOFT]  the root body's z axis vertical
    support     (m_xy − s_xy) / L                          [W_SOFT]  the centre of mass m over s,
                                                                     the mean of the contact points
    legs        max(0, β ℓ_c − (a_c,z − p_c,z)) / L        [W_LEGS]  the legs carry the body
    reference   y without the root height                  [W_REF]   the joints and the root's
                                                                     rotation near q_ref (radians,
                                                                     metres for slides)

λ_g is the height of geom g's lowest point, exact for the primitive shapes (sphere:
z − r; capsule: z − |R₂₂| h − r; cylinder: z − |R₂₂| h − r √(1 − R₂₂²); ellipsoid:
z − ‖(R₂ᵢ sᵢ)ᵢ‖; box: z − Σᵢ |R₂ᵢ| sᵢ, R₂ the world-z row of the geom's rotation) and the
lowest corner of the geom's bounding box for meshes, height fields and SDFs (conservative).
𝒢: the character's geoms (its root body's subtree) except planes and the geoms that
hold a contact point strictly inside them (a sphere foot whose point is its
centre: it must sink into the floor for the point to touch it). A foot whose points lie on
its surface (a capsule's tip, a box's corners, a sphere's pole) is in: then it stands on
them, the point lowest (a box flat, a tip-pointed shin vertical).

The legs term: a_c is the anchor of the first joint below the root on the chain to contact
point c (the hip), ℓ_c the chain's straight length from a_c to p_c (the sum of the distances
between successive joint anchors, then to the point, at q_ref), β = 1/4: each hip at least
a quarter of its leg's reach above its foot. Without it, a pose whose feet hold their
points inside (so that nothing turns the last link vertical) can meet the other conditions
lying on its belly: a quadruped with its legs spread flat and its points at the centres of
its foot spheres comes to rest with the torso on the floor, the legs bent 6°, and with it
with the hips 0.1 m up (a quarter of the 0.4 m legs). A pose that already stands is left
alone by it: our characters' hips stand 0.36 (spider) to 1 (dog) of their reach up.

Joint limits are soft in the solve and the result is clipped into them (the clip moves the
pose by the solve's tolerance). Ball joints are free (no limits on them).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cio_jax.model import configuration, physics, rigid_body
from cio_jax.model.character import Character, SpecError

W_HARD = 100.0  # ground, clearance, joint limits
W_SOFT = 10.0  # upright root, centre of mass over the support
W_LEGS = 1.0  # hips above the feet
W_REF = 0.01  # near the reference pose
LEG_FRACTION = 0.25  # β
ON_GROUND_M = 1e-3  # a contact point within this of the ground counts as on it (the note)

_G = mujoco.mjtGeom
_SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX = (int(_G.mjGEOM_SPHERE), int(_G.mjGEOM_CAPSULE),
                                                 int(_G.mjGEOM_ELLIPSOID), int(_G.mjGEOM_CYLINDER), int(_G.mjGEOM_BOX))


@dataclasses.dataclass(frozen=True)
class Stance:
    """The result of `stand`: the pose, and what the solve did (the CLIs print `note`)."""

    qpos: np.ndarray  # [nq]
    root_drop: float  # m the root moved down (negative: up)
    on_ground: int  # contact points within ON_GROUND_M of the ground
    n_contacts: int
    lowest_other: float  # m, the lowest point of the geoms that must clear the ground (inf: none)
    steps: int  # Levenberg–Marquardt steps
    converged: bool

    @property
    def note(self) -> str:
        moved = "lowered" if self.root_drop >= 0 else "raised"
        clear = ("nothing else below it" if self.lowest_other >= -ON_GROUND_M
                 else f"a geom {-self.lowest_other:.3f} m below it")
        return (f"start pose: root {moved} {abs(self.root_drop):.3f} m, {self.on_ground} of {self.n_contacts} "
                f"contact points on the ground, {clear} ({self.steps} Levenberg-Marquardt steps"
                + ("" if self.converged else ", not converged") + ")")


def _subtree(m: mujoco.MjModel, root: int) -> np.ndarray:
    inside = np.zeros(m.nbody, bool)
    inside[root] = True
    for b in range(root + 1, m.nbody):  # MuJoCo orders bodies parents first
        inside[b] = inside[m.body_parentid[b]]
    return inside


def _moving_dofs(ch: Character, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """(dofs that move, dofs of the root's height) [k], [h]: every dof but the root's
    horizontal translation."""
    m = ch.mj_model
    fixed, height = [], []
    for name in ch.spec.root_joints:
        j = m.joint(name).id
        t, a = int(m.jnt_type[j]), int(m.jnt_dofadr[j])
        if t == mujoco.mjtJoint.mjJNT_FREE:
            fixed += [a, a + 1]
            height.append(a + 2)
        elif t == mujoco.mjtJoint.mjJNT_SLIDE:
            (fixed if abs(d.xaxis[j][2]) < 0.5 else height).append(a)
    moving = np.asarray([i for i in range(m.nv) if i not in fixed], np.int64)
    return moving, np.asarray(height, np.int64)


def _inside(m: mujoco.MjModel, g: int, point: np.ndarray) -> bool:
    """Whether `point` (in the frame of geom g's body) lies strictly inside geom g (by more
    than a micrometre): the primitive shapes exactly, other geoms by their bounding box."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.geom_quat[g])
    x = rot.reshape(3, 3).T @ (np.asarray(point, np.float64) - m.geom_pos[g])  # in the geom's frame
    s, t, eps = m.geom_size[g], int(m.geom_type[g]), 1e-6
    if t == _SPHERE:
        return np.linalg.norm(x) < s[0] - eps
    if t == _CAPSULE:
        return np.linalg.norm(x - [0.0, 0.0, np.clip(x[2], -s[1], s[1])]) < s[0] - eps
    if t == _CYLINDER:
        return np.hypot(x[0], x[1]) < s[0] - eps and abs(x[2]) < s[1] - eps
    if t == _ELLIPSOID:
        return np.linalg.norm(x / s) < 1.0 - eps / s.max()
    if t == _BOX:
        return bool(np.all(np.abs(x) < s - eps))
    centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
    return bool(np.all(np.abs(x - centre) < half - eps))


def _geoms(ch: Character, inside: np.ndarray) -> np.ndarray:
    """The geoms that must clear the ground: the character's (its root's subtree) but
    planes and the geoms that hold a contact point strictly inside them."""
    m = ch.mj_model
    out = []
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        if not inside[b] or int(m.geom_type[g]) == int(_G.mjGEOM_PLANE):
            continue
        if not any(_inside(m, g, ch.contact_local_pos[c]) for c in range(ch.n_contacts) if ch.contact_body[c] == b):
            out.append(g)
    return np.asarray(out, np.int64)


def _legs(ch: Character, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(contact points with a hip [H], hip joints [H], straight lengths ℓ_c [H]) at q_ref."""
    m = ch.mj_model
    root_joints = {m.joint(n).id for n in ch.spec.root_joints}
    points, hips, lengths = [], [], []
    for c in range(ch.n_contacts):
        b, path = int(ch.contact_body[c]), []
        while b not in (ch.root_body, 0):
            path.append(b)
            b = int(m.body_parentid[b])
        joints = [j for body in reversed(path) for j in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body])
                  if j not in root_joints]
        if not joints:
            continue
        body = int(ch.contact_body[c])
        p = d.xpos[body] + d.xmat[body].reshape(3, 3) @ ch.contact_local_pos[c]
        chain = [d.xanchor[j] for j in joints] + [p]
        points.append(c)
        hips.append(joints[0])
        lengths.append(sum(float(np.linalg.norm(b - a)) for a, b in zip(chain[:-1], chain[1:])))
    return np.asarray(points, np.int64), np.asarray(hips, np.int64), np.asarray(lengths)


def _lowest(m: mujoco.MjModel, geoms: np.ndarray, geom_xpos, geom_xmat, xp=jnp):
    """Heights [len(geoms)] of the geoms' lowest points (see the module docstring), from
    their world poses [G, 3], [G, 3, 3]; `xp`: jax.numpy, or numpy for MuJoCo's data."""
    z = geom_xpos[geoms, 2]
    r2 = geom_xmat[geoms, 2, :]  # world z of each geom axis
    size = xp.asarray(m.geom_size[geoms], z.dtype)
    aabb = xp.asarray(m.geom_aabb[geoms], z.dtype)
    kind = m.geom_type[geoms]
    a2 = xp.abs(r2)
    shapes = {
        _SPHERE: z - size[:, 0],
        _CAPSULE: z - a2[:, 2] * size[:, 1] - size[:, 0],
        _CYLINDER: z - a2[:, 2] * size[:, 1] - size[:, 0] * xp.sqrt(xp.maximum(1.0 - r2[:, 2] ** 2, 0.0) + 1e-12),
        _ELLIPSOID: z - xp.sqrt(xp.sum((r2 * size) ** 2, -1)),
        _BOX: z - xp.sum(a2 * size, -1),
    }
    out = z + xp.sum(r2 * aabb[:, :3], -1) - xp.sum(a2 * aabb[:, 3:], -1)  # the bounding box's lowest corner
    for t, value in shapes.items():
        out = xp.where(kind == t, value, out)
    return out


def stand(ch: Character, max_steps: int = 1000) -> Stance:
    """The standing pose nearest `ch.reference_qpos` (see the module docstring)."""
    import optimistix as optx

    if ch.n_contacts == 0:
        raise SpecError("start_pose: 'stand' needs contact points (the points that go on the ground); "
                        f"{ch.name!r} has none: use start_pose='reference'")
    m = ch.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = ch.reference_qpos
    mujoco.mj_kinematics(m, d)
    inside = _subtree(m, ch.root_body)
    moving, height = _moving_dofs(ch, d)
    reference_dofs = np.asarray([i for i, dof in enumerate(moving) if dof not in height], np.int64)
    geoms = _geoms(ch, inside)
    leg_points, hips, reach = _legs(ch, d)
    bodies = np.flatnonzero(inside)
    mass = m.body_mass[bodies]
    scale = 0.5 * float(m.stat.extent)

    with jax.enable_x64(True):
        dt = jnp.float64
        q_ref = jnp.asarray(ch.reference_qpos, dt)
        select = jnp.zeros((m.nv, moving.size), dt).at[moving, np.arange(moving.size)].set(1.0)
        lo, hi = (jnp.asarray(ch.limited_range[:, i], dt) for i in (0, 1))
        hip_body = m.jnt_bodyid[hips]
        hip_local = jnp.asarray(m.jnt_pos[hips], dt)
        weights = jnp.asarray(mass / mass.sum(), dt)

        def pose(y):
            return configuration.integrate(ch, q_ref, select @ y)

        def residuals(y, _):
            q = pose(y)
            kin = rigid_body.kinematics(ch, q)
            p = physics.contact_points(ch, kin)
            up = kin.xmat[ch.root_body][:, 2]
            com = weights @ kin.xipos[bodies]
            q_lim = q[ch.limited_qpos]
            hip = kin.xpos[hip_body] + jnp.einsum("hij,hj->hi", kin.xmat[hip_body], hip_local)
            legs = jnp.maximum(LEG_FRACTION * reach - (hip[:, 2] - p[leg_points, 2]), 0.0)
            return jnp.concatenate([
                W_HARD * p[:, 2] / scale,
                W_HARD * jnp.maximum(-_lowest(m, geoms, kin.geom_xpos, kin.geom_xmat), 0.0) / scale,
                W_HARD * (jnp.maximum(lo - q_lim, 0.0) + jnp.maximum(q_lim - hi, 0.0)),
                W_SOFT * up[:2],
                W_SOFT * (com[:2] - jnp.mean(p[:, :2], 0)) / scale,
                W_LEGS * legs / scale,
                W_REF * y[reference_dofs],
            ])

        @jax.jit
        def solve(y0):
            solver = optx.LevenbergMarquardt(rtol=1e-9, atol=1e-12)
            sol = optx.least_squares(residuals, solver, y0, max_steps=max_steps, throw=False)
            return pose(sol.value), sol.stats["num_steps"], sol.result == optx.RESULTS.successful

        q, steps, ok = solve(jnp.zeros(moving.size, dt))
        q = np.array(q)

    for (a, (low, high)) in zip(ch.limited_qpos, ch.limited_range):
        q[a] = np.clip(q[a], low, high)
    for j in range(m.njnt):  # unit quaternions (integrate keeps them so up to rounding)
        t, a = int(m.jnt_type[j]), int(m.jnt_qposadr[j])
        if t in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL):
            a += 3 if t == mujoco.mjtJoint.mjJNT_FREE else 0
            q[a:a + 4] /= np.linalg.norm(q[a:a + 4])

    after = mujoco.MjData(m)  # the report from MuJoCo's own kinematics
    after.qpos[:] = q
    mujoco.mj_kinematics(m, after)
    p = after.xpos[ch.contact_body] + np.einsum("cij,cj->ci", after.xmat[ch.contact_body].reshape(-1, 3, 3),
                                                ch.contact_local_pos)
    lowest = _lowest(m, geoms, after.geom_xpos, after.geom_xmat.reshape(-1, 3, 3), np)
    return Stance(qpos=q, root_drop=float(d.xpos[ch.root_body][2] - after.xpos[ch.root_body][2]),
                  on_ground=int(np.sum(np.abs(p[:, 2]) <= ON_GROUND_M)), n_contacts=ch.n_contacts,
                  lowest_other=float(lowest.min()) if lowest.size else float("inf"), steps=int(steps),
                  converged=bool(ok))
