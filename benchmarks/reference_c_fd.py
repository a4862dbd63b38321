"""Reference Gauss–Newton / Levenberg–Marquardt iteration the way the paper did it:
MuJoCo's C engine, finite differences and NumPy/SciPy banded linear algebra. No JAX is
used for the computation (cio_jax is imported for its dataclasses and, in `self_check`,
for the JAX side of the comparison).

The problem is the one `cio_jax.problem.make_problem` builds (ported from
`cio_jax/costs.py`, term by term and in the same row order):

    initial   (2, {0})         √w·[q^0 ⊖ q_init, (v^0 − v_init) Δt]
    dynamics  (3, {0 … T−2})   physics at t = 1 … T−1 from (q^{t−1}, q^t, q^{t+1}, f^t):
                               root/passive force, torque, acceleration, penetration,
                               complementarity, friction cone, slip, scuff
    step      (1, {0 … T})     force, progress, joint limits, height, upright, memory
    final     (2, {T−1})       goal, heading, final velocity

Dynamics: v_prev = (q^t ⊖ q^{t−1})/Δt, v_next = (q^{t+1} ⊖ q^t)/Δt (mj_differentiatePos),
acc = (v_next − v_prev)/Δt, τ = mj_inverse(q^t, v_prev, acc) − Σ_c J_cᵀ f_c − F_fluid
(J_c from mj_jac at the contact points, on a copy of `ch.mj_model`, whose contact and
limit constraints `load_character` has already disabled).

Jacobians w.r.t. the window tangent (δq^{t−1}, δq^t, δq^{t+1}, δf^t):
  * inverse dynamics: `mujoco.mjd_inverseFD` (forward differences, eps = 1e-6). Its
    outputs are transposed (DfDq[i, j] = ∂qfrc_j/∂q_i; checked against a plain finite
    difference in `check_inverse_fd_layout`), chained through
        ∂v_prev = [P0, P1, 0]/Δt,  ∂v_next = [0, N1, N2]/Δt,  ∂acc = (∂v_next − ∂v_prev)/Δt
    with P·, N· the Jacobians of ⊖ (exactly ±I on linear and hinge coordinates, forward
    differences through mj_integratePos/mj_differentiatePos on quaternion tangents).
  * the contact force term Σ J_c(q)ᵀ f_c and the point velocities J_c(q) v_next (and the
    fluid force, for swimmers): forward differences over δq^t (mj_integratePos,
    mj_kinematics, mj_comPos, mj_jac). Contact heights use mj_jac directly.
  * the elementwise contact terms (min/max, the friction-cone norm, scuff): chain rule by hand,
    with JAX's tie convention (d max(x, 0)/dx = ½ at x = 0) so the two agree even on a
    standing trajectory with f = 0.
  * step/final kinematic terms (root position, heading, uprightness, joint limits):
    forward differences over δq.
Then JᵀJ and Jᵀr are assembled block by block, written into LAPACK lower band storage
and (JᵀJ + μ (diag(JᵀJ) + 1e-6 max diag + 1e-12)) δ = −Jᵀr is solved with
`scipy.linalg.cholesky_banded` / `cho_solve_banded`; x ⊕ δ (mj_integratePos) is kept if
the cost decreases — the same work as `cio_jax.solver.iterate(..., trials=1)`.

Entry points:
  reference_iteration(ch, horizon, x, tasks_np, ...) -> (new_x, cost)   batch, Python loop
  reference_cost(ch, horizon, x, tasks_np, ...)      -> cost [N]
  self_check(...)  compares cost, gradient, Gauss–Newton Hessian and one LM step with
                   cio_jax (JAX, float64); run `python benchmarks/reference_c_fd.py`.
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # single-threaded BLAS: see bench_iteration.py --ref-blas-threads
    for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_k, "1")

import copy
import dataclasses
import functools
import time
from typing import Any

import mujoco
import numpy as np
import scipy.linalg as sla

from cio_jax.cio import costs as _costs
from cio_jax.cio.costs import CostWeights, TaskData
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory

FD_EPS = 1e-6  # forward-difference step (tangent units), also passed to mjd_inverseFD
PARASITIC_DRAG = 0.05  # = cio_jax.fluid.PARASITIC_DRAG (checked in self_check)


def _dmax(x):
    """d max(x, 0)/dx with JAX's convention (½ at a tie)."""
    return np.where(x > 0, 1.0, np.where(x == 0, 0.5, 0.0))


def _dmin(x):
    """d min(x, 0)/dx with JAX's convention (½ at a tie)."""
    return np.where(x < 0, 1.0, np.where(x == 0, 0.5, 0.0))


class _Timer:
    """Accumulated wall time per named section (for the breakdown in the benchmark)."""

    def __init__(self):
        self.t: dict[str, float] = {}

    def add(self, name, dt):
        self.t[name] = self.t.get(name, 0.0) + dt


class _Ctx:
    """Per-character constants and MuJoCo buffers (one per (character, weights, scale))."""

    def __init__(self, ch: Character, weights: CostWeights, physics_scale: float):
        self.ch = ch
        self.m = copy.deepcopy(ch.mj_model)  # contacts and limits already disabled there
        self.d = mujoco.MjData(self.m)  # nominal evaluations
        self.dp = mujoco.MjData(self.m)  # perturbed kinematics
        m = self.m
        self.nq, self.nv, self.C = int(m.nq), int(m.nv), ch.n_contacts
        self.dt = float(m.opt.timestep)
        self.mg = ch.total_mass * 9.81
        self.mgh = self.mg * ch.length_scale
        self.w = weights
        self.s = float(physics_scale)
        self.mu_friction = float(ch.spec.friction)
        self.axes = 2 if ch.spec.goal_space == "horizontal" else 3
        quat = []
        for j in range(m.njnt):
            t, da = int(m.jnt_type[j]), int(m.jnt_dofadr[j])
            if t == mujoco.mjtJoint.mjJNT_FREE:
                quat.append(da + 3)
            elif t == mujoco.mjtJoint.mjJNT_BALL:
                quat.append(da)
        self.quat_dofs = quat
        self.root_dofs = np.asarray(ch.root_dofs)
        self.passive_dofs = np.asarray(ch.passive_dofs)
        self.actuated_dofs = np.asarray(ch.actuated_dofs)
        nr = len(self.root_dofs)
        self.root_scale = (np.where(np.arange(nr) < 3, self.mg, self.mgh) if nr == 6
                           else np.full(nr, self.mg))
        self.contact_body = np.asarray(ch.contact_body)
        self.contact_local = np.asarray(ch.contact_local_pos, np.float64)
        self.jac_buf = np.zeros((self.C, 3, self.nv))
        self.jac_pert = np.zeros((self.C, 3, self.nv))
        # fluid plates (swimmer): normal axis and area per box geom, as in fluid.py
        self.fluid_geom = np.asarray(ch.fluid_geom)
        size = np.array(m.geom_size[self.fluid_geom]).reshape(-1, 3)
        self.fluid_axis = np.argmin(size, axis=1) if size.size else np.zeros(0, int)
        self.fluid_area = (4.0 * np.prod(size, axis=1) / size[np.arange(len(self.fluid_axis)), self.fluid_axis]
                           if size.size else np.zeros(0))
        self.fluid_body = np.array(m.geom_bodyid[self.fluid_geom]) if size.size else np.zeros(0, int)
        self.density = float(ch.spec.medium_density)
        self.fluid_jac = np.zeros((3, self.nv))
        # "scuff" (added to costs.py while this was written): follow the live module
        self.has_scuff = hasattr(weights, "scuff")
        self.scuff_height = float(getattr(_costs, "SCUFF_HEIGHT", 0.04))
        self.lim_qpos = np.asarray(ch.limited_qpos)
        self.lim_range = np.asarray(ch.limited_range).reshape(-1, 2)
        self.eye_nv = np.eye(self.nv)
        self.DfDq = np.zeros((self.nv, self.nv))
        self.DfDv = np.zeros((self.nv, self.nv))
        self.DfDa = np.zeros((self.nv, self.nv))
        self.vel_buf = np.zeros(self.nv)

    # ---------------------------------------------------------------- manifold helpers
    def diff(self, qa, qb):
        """qb ⊖ qa [nv] (mj_differentiatePos with dt = 1)."""
        out = np.empty(self.nv)
        mujoco.mj_differentiatePos(self.m, out, 1.0, qa, qb)
        return out

    def integrate(self, q, dq):
        out = np.array(q, dtype=np.float64, copy=True)
        mujoco.mj_integratePos(self.m, out, np.asarray(dq, np.float64), 1.0)
        return out

    def perturbed(self, q, i, h=FD_EPS):
        e = np.zeros(self.nv)
        e[i] = h
        return self.integrate(q, e)

    def diff_jac(self, qa, qb, base):
        """(Da, Db): ∂(qb ⊖ qa)/∂δa, ∂/∂δb, [nv, nv] each. ±I except quaternion blocks
        (forward differences)."""
        Da, Db = -self.eye_nv.copy(), self.eye_nv.copy()
        for da in self.quat_dofs:
            for k in range(3):
                i = da + k
                Da[da:da + 3, i] = (self.diff(self.perturbed(qa, i), qb) - base)[da:da + 3] / FD_EPS
                Db[da:da + 3, i] = (self.diff(qa, self.perturbed(qb, i)) - base)[da:da + 3] / FD_EPS
        return Da, Db

    # ---------------------------------------------------------------- kinematics
    def contacts(self, d, jac_out):
        """Contact positions [C, 3] and Jacobians into jac_out [C, 3, nv]; `d` must hold
        kinematics and comPos."""
        b = self.contact_body
        pos = d.xpos[b] + np.einsum("cij,cj->ci", d.xmat[b].reshape(-1, 3, 3), self.contact_local)
        for c in range(self.C):
            mujoco.mj_jac(self.m, d, jac_out[c], None, pos[c], int(b[c]))
        return pos

    def fluid_force(self, d, qvel):
        """Σ_g J_gᵀ F_g [nv] (flat-plate lift/drag, cio_jax/fluid.py)."""
        out = np.zeros(self.nv)
        for g, ax, area, b in zip(self.fluid_geom, self.fluid_axis, self.fluid_area, self.fluid_body):
            pos = np.array(d.geom_xpos[g])
            normal = d.geom_xmat[g].reshape(3, 3)[:, ax]
            mujoco.mj_jac(self.m, d, self.fluid_jac, None, pos, int(b))
            v = self.fluid_jac @ qvel
            speed = np.sqrt(v @ v + 1e-12)
            force = (-self.density * area * speed * (v @ normal) * normal
                     - 0.5 * self.density * area * PARASITIC_DRAG * speed * v)
            out += self.fluid_jac.T @ force
        return out

    def root_pose(self, q):
        d = self.dp
        d.qpos[:] = q
        mujoco.mj_kinematics(self.m, d)
        rb = self.ch.root_body
        return np.array(d.xpos[rb]), np.array(d.xmat[rb]).reshape(3, 3)


# -------------------------------------------------------------------- residual terms
def _dynamics(ctx: _Ctx, q0, q1, q2, f, n: int, with_jac: bool, timer: _Timer | None = None):
    """dynamics_residual at the middle step of (q0, q1, q2) with forces f [C, 3];
    with_jac: also its Jacobian [m, 3, n] w.r.t. the window tangent."""
    m, d, nv, C, dt, w, s = ctx.m, ctx.d, ctx.nv, ctx.C, ctx.dt, ctx.w, ctx.s
    mg, mgh = ctx.mg, ctx.mgh
    dprev, dnext = ctx.diff(q0, q1), ctx.diff(q1, q2)
    v_prev, v_next = dprev / dt, dnext / dt
    acc = (v_next - v_prev) / dt
    d.qpos[:], d.qvel[:], d.qacc[:] = q1, v_prev, acc
    mujoco.mj_inverse(m, d)  # also leaves kinematics + comPos of q1 in d
    qfrc = np.array(d.qfrc_inverse)
    J = ctx.jac_buf
    pos = ctx.contacts(d, J) if C else np.zeros((0, 3))
    tau = qfrc - np.einsum("ckv,ck->v", J, f)
    gfl = ctx.fluid_force(d, v_prev) if len(ctx.fluid_geom) else None
    if gfl is not None:
        tau = tau - gfl

    c_root = np.sqrt(w.root * s) / ctx.root_scale
    c_pas = np.sqrt(w.root * s) / mgh
    c_tor = np.sqrt(w.torque) / mgh
    c_acc = np.sqrt(w.acceleration) * dt
    parts = [c_root * tau[ctx.root_dofs], c_pas * tau[ctx.passive_dofs],
             c_tor * tau[ctx.actuated_dofs], c_acc * acc]
    if C:
        height = pos[:, 2]
        fn = f[:, 2] / mg
        ft = np.sqrt(np.sum(f[:, :2] ** 2, axis=1) + 1e-12) / mg
        pv = np.einsum("ckv,v->ck", J, v_next)
        mu = ctx.mu_friction
        c_pen, c_comp = np.sqrt(w.penetration * s), np.sqrt(w.complementarity * s)
        c_fr, c_slip = np.sqrt(w.friction * s), np.sqrt(w.slip * s)
        parts += [c_pen * np.minimum(height, 0.0),
                  c_comp * (np.maximum(height, 0.0)[:, None] * f / mg).reshape(-1),
                  c_fr * np.maximum(ft - mu * fn, 0.0),
                  c_fr * np.maximum(-fn, 0.0),
                  c_slip * (np.maximum(fn, 0.0)[:, None] * pv[:, :2]).reshape(-1)]
        if ctx.has_scuff:
            c_scuff = np.sqrt(w.scuff * s)
            zs = 1.0 - height / ctx.scuff_height
            parts.append(c_scuff * (np.maximum(zs, 0.0)[:, None] * pv[:, :2]).reshape(-1))
    r = np.concatenate(parts)
    if not with_jac:
        return r

    # ---- inverse-dynamics derivatives (C, forward differences), chained to the window
    t0 = time.perf_counter()
    mujoco.mjd_inverseFD(m, d, FD_EPS, 0, ctx.DfDq, ctx.DfDv, ctx.DfDa, None, None, None, None)
    if timer is not None:
        timer.add("mjd_inverseFD", time.perf_counter() - t0)
    Dq, Dv, Da = ctx.DfDq.T, ctx.DfDv.T, ctx.DfDa.T  # MuJoCo's layout is transposed
    P0, P1 = ctx.diff_jac(q0, q1, dprev)
    N1, N2 = ctx.diff_jac(q1, q2, dnext)
    dvp = np.zeros((nv, 3, nv))
    dvn = np.zeros((nv, 3, nv))
    dvp[:, 0], dvp[:, 1] = P0 / dt, P1 / dt
    dvn[:, 1], dvn[:, 2] = N1 / dt, N2 / dt
    dacc = (dvn - dvp) / dt
    dtau_q = np.einsum("ij,jsk->isk", Dv, dvp) + np.einsum("ij,jsk->isk", Da, dacc)
    dtau_q[:, 1] += Dq
    nf = 3 * C
    dtau_f = -J.reshape(nf, nv).T  # [nv, 3C]: ∂τ/∂f = −Jᵀ

    # ---- contact (and fluid) terms: forward differences over δq^t
    if C or gfl is not None:
        dJ = np.zeros((C, 3, nv, nv))  # [..., i]: ∂J/∂δq1_i
        Fq = np.zeros((nv, nv))
        dpt = ctx.dp
        for i in range(nv):
            dpt.qpos[:] = ctx.perturbed(q1, i)
            mujoco.mj_kinematics(m, dpt)
            mujoco.mj_comPos(m, dpt)
            if C:
                ctx.contacts(dpt, ctx.jac_pert)
                dJ[..., i] = (ctx.jac_pert - J) / FD_EPS
            if gfl is not None:
                Fq[:, i] = (ctx.fluid_force(dpt, v_prev) - gfl) / FD_EPS
        if C:
            dtau_q[:, 1] -= np.einsum("ckvi,ck->vi", dJ, f)
        if gfl is not None:
            dtau_q[:, 1] -= Fq
            # ∂F_fluid/∂v at q1 (on dpt: mjd_inverseFD may leave perturbed kinematics in d)
            dpt.qpos[:] = q1
            mujoco.mj_kinematics(m, dpt)
            mujoco.mj_comPos(m, dpt)
            Fv = np.zeros((nv, nv))
            for i in range(nv):
                e = np.zeros(nv)
                e[i] = FD_EPS
                Fv[:, i] = (ctx.fluid_force(dpt, v_prev + e) - gfl) / FD_EPS
            dtau_q -= np.einsum("ij,jsk->isk", Fv, dvp)

    jac = np.zeros((r.shape[0], 3, n))
    row = 0

    def put_tau(idx, coef):
        nonlocal row
        k = len(idx)
        jac[row:row + k, :, :nv] = coef[:, None, None] * dtau_q[idx] if np.ndim(coef) else coef * dtau_q[idx]
        jac[row:row + k, 1, nv:nv + nf] = (coef[:, None] if np.ndim(coef) else coef) * dtau_f[idx]
        row += k

    put_tau(ctx.root_dofs, c_root)
    put_tau(ctx.passive_dofs, c_pas)
    put_tau(ctx.actuated_dofs, c_tor)
    jac[row:row + nv, :, :nv] = c_acc * dacc
    row += nv
    if C:
        dh = J[:, 2, :]  # ∂height/∂δq1 [C, nv]
        cidx = np.arange(C)
        # penetration
        jac[row:row + C, 1, :nv] = (c_pen * _dmin(height))[:, None] * dh
        row += C
        # complementarity, rows (c, k) c-major
        hp = np.maximum(height, 0.0)
        blk = jac[row:row + 3 * C].reshape(C, 3, 3, n)
        blk[:, :, 1, :nv] = (c_comp * _dmax(height))[:, None, None] * (f / mg)[:, :, None] * dh[:, None, :]
        for k in range(3):
            blk[cidx, k, 1, nv + 3 * cidx + k] = c_comp * hp / mg
        row += 3 * C
        # friction cone
        z = ft - mu * fn
        g = c_fr * _dmax(z)
        jac[row + cidx, 1, nv + 3 * cidx] = g * f[:, 0] / (mg * mg * ft)
        jac[row + cidx, 1, nv + 3 * cidx + 1] = g * f[:, 1] / (mg * mg * ft)
        jac[row + cidx, 1, nv + 3 * cidx + 2] = -g * mu / mg
        row += C
        # unilateral
        jac[row + cidx, 1, nv + 3 * cidx + 2] = -c_fr * _dmax(-fn) / mg
        row += C
        # slip, rows (c, j<2)
        dpv = np.zeros((C, 3, 3, nv))  # ∂(J v_next)/∂(window q)
        dpv[:, :, 1] = np.einsum("ckvi,v->cki", dJ, v_next) + np.einsum("ckv,vi->cki", J, dvn[:, 1])
        dpv[:, :, 2] = np.einsum("ckv,vi->cki", J, dvn[:, 2])
        fnp = np.maximum(fn, 0.0)
        blk = jac[row:row + 2 * C].reshape(C, 2, 3, n)
        blk[:, :, :, :nv] = (c_slip * fnp)[:, None, None, None] * dpv[:, :2]
        for k in range(2):
            blk[cidx, k, 1, nv + 3 * cidx + 2] = c_slip * _dmax(fn) / mg * pv[:, k]
        row += 2 * C
        if ctx.has_scuff:
            # scuff: max(1 − h/H, 0) · v_c,xy, rows (c, j<2); no force dependence
            blk = jac[row:row + 2 * C].reshape(C, 2, 3, n)
            blk[:, :, :, :nv] = (c_scuff * np.maximum(zs, 0.0))[:, None, None, None] * dpv[:, :2]
            blk[:, :, 1, :nv] += ((c_scuff * _dmax(zs) * (-1.0 / ctx.scuff_height))[:, None, None]
                                  * pv[:, :2, None] * dh[:, None, :])
            row += 2 * C
    assert row == r.shape[0]
    return r, jac


def _step_q_part(ctx: _Ctx, q, along):
    """The pose-dependent rows of step_residual: progress, limits, height, upright."""
    w = ctx.w
    pos, rot = ctx.root_pose(q)
    ql = q[ctx.lim_qpos]
    lo, hi = ctx.lim_range[:, 0], ctx.lim_range[:, 1]
    h0, scale = ctx.ch.standing_height, ctx.ch.length_scale
    return np.concatenate([
        np.sqrt(w.progress) * (pos[:ctx.axes] - along[:ctx.axes]),
        np.sqrt(w.limits) * (np.maximum(ql - hi, 0.0) + np.maximum(lo - ql, 0.0)),
        np.sqrt(w.height) * (pos[2:3] - h0) / scale,
        np.sqrt(w.upright) * rot[:2, 2],
    ])


def _step(ctx: _Ctx, q, f, rmem, along, with_jac: bool):
    w, nv, nf = ctx.w, ctx.nv, 3 * ctx.C
    c_force, c_mem = np.sqrt(w.force) / ctx.mg, np.sqrt(w.memory)
    rf = c_force * f.reshape(-1)
    rq = _step_q_part(ctx, q, along)
    rm = c_mem * rmem
    r = np.concatenate([rf, rq, rm])
    if not with_jac:
        return r
    nr = rmem.shape[0]
    n = nv + nf + nr
    jac = np.zeros((r.shape[0], 1, n))
    jac[np.arange(nf), 0, nv + np.arange(nf)] = c_force
    for i in range(nv):
        jac[nf:nf + rq.shape[0], 0, i] = (_step_q_part(ctx, ctx.perturbed(q, i), along) - rq) / FD_EPS
    jac[nf + rq.shape[0] + np.arange(nr), 0, nv + nf + np.arange(nr)] = c_mem
    return r, jac


def _initial(ctx: _Ctx, q0, q1, task, n, with_jac: bool):
    w, nv, dt = ctx.w, ctx.nv, ctx.dt
    c = np.sqrt(w.initial)
    e0 = ctx.diff(task["q_init"], q0)
    d01 = ctx.diff(q0, q1)
    r = c * np.concatenate([e0, d01 - task["v_init"] * dt])  # (v0 − v_init) Δt
    if not with_jac:
        return r
    jac = np.zeros((2 * nv, 2, n))
    _, Db0 = ctx.diff_jac(task["q_init"], q0, e0)
    Da, Db = ctx.diff_jac(q0, q1, d01)
    jac[:nv, 0, :nv] = c * Db0
    jac[nv:, 0, :nv] = c * Da
    jac[nv:, 1, :nv] = c * Db
    return r, jac


def _final_kin(ctx: _Ctx, q, task):
    w = ctx.w
    pos, rot = ctx.root_pose(q)
    if ctx.axes == 2:
        goal_err = pos[:2] - task["goal"][:2]
        head = rot[:2, 0]
        h = task["heading"]
        head_err = np.sqrt(w.heading) * (head - np.array([np.cos(h), np.sin(h)]))
    else:
        goal_err = pos - task["goal"]
        head_err = np.zeros(0)
    return np.concatenate([np.sqrt(w.goal) * goal_err, head_err])


def _final_stance(ctx: _Ctx, q):
    """sqrt(w.final_stance) · contact heights at q (rows after the final velocity)."""
    if ctx.C == 0:
        return np.zeros(0)
    d = ctx.dp
    d.qpos[:] = q
    mujoco.mj_kinematics(ctx.m, d)
    b = ctx.contact_body
    pos = d.xpos[b] + np.einsum("cij,cj->ci", d.xmat[b].reshape(-1, 3, 3), ctx.contact_local)
    return np.sqrt(ctx.w.final_stance) * pos[:, 2]


def _final(ctx: _Ctx, q0, q1, task, n, with_jac: bool):
    w, nv, dt = ctx.w, ctx.nv, ctx.dt
    rk = _final_kin(ctx, q1, task)
    d01 = ctx.diff(q0, q1)
    cv = np.sqrt(w.final_velocity)
    rs = _final_stance(ctx, q1)
    r = np.concatenate([rk, cv * d01 / dt, rs])
    if not with_jac:
        return r
    k = rk.shape[0]
    jac = np.zeros((k + nv + rs.shape[0], 2, n))
    for i in range(nv):
        qp = ctx.perturbed(q1, i)
        jac[:k, 1, i] = (_final_kin(ctx, qp, task) - rk) / FD_EPS
        jac[k + nv:, 1, i] = (_final_stance(ctx, qp) - rs) / FD_EPS
    Da, Db = ctx.diff_jac(q0, q1, d01)
    jac[k:k + nv, 0, :nv] = cv * Da / dt
    jac[k:k + nv, 1, :nv] = cv * Db / dt
    return r, jac


# -------------------------------------------------------------------- one task
def _task_dict(tasks_np, i) -> dict[str, np.ndarray]:
    return {k: np.asarray(getattr(tasks_np, k)[i], np.float64) for k in TaskData._fields}


def _start(ctx: _Ctx, task):
    pos, _ = ctx.root_pose(task["q_init"])
    return pos


def task_cost(ctx: _Ctx, q, f, rmem, task) -> float:
    """C(X) = ½ Σ ‖r‖² of one task (q [S, nq], f [S, C, 3], rmem [S, nr])."""
    S = q.shape[0]
    T = S - 1
    n = ctx.nv + 3 * ctx.C + rmem.shape[1]
    start = _start(ctx, task)
    total = 0.5 * np.sum(_initial(ctx, q[0], q[1], task, n, False) ** 2)
    for s in range(T - 1):
        total += 0.5 * np.sum(_dynamics(ctx, q[s], q[s + 1], q[s + 2], f[s + 1], n, False) ** 2)
    for t in range(S):
        along = start + (t / T) * (task["goal"] - start)
        total += 0.5 * np.sum(_step(ctx, q[t], f[t], rmem[t], along, False) ** 2)
    total += 0.5 * np.sum(_final(ctx, q[T - 1], q[T], task, n, False) ** 2)
    return float(total)


def task_linearize(ctx: _Ctx, q, f, rmem, task, timer: _Timer | None = None):
    """(cost, gradient Jᵀr [S, n], lower blocks of JᵀJ [S, 3, n, n] with
    blocks[k, d] = (JᵀJ)[k, k−d]) — the layout of cio_jax.banded.BandedMatrix."""
    S = q.shape[0]
    T = S - 1
    nv, C, nr = ctx.nv, ctx.C, rmem.shape[1]
    n = nv + 3 * C + nr
    grad = np.zeros((S, n))
    hess = np.zeros((S, 3, n, n))
    total = 0.0

    def add(s, r, jac):
        nonlocal total
        width = jac.shape[1]
        jf = jac.reshape(r.shape[0], width * n)
        g = jf.T @ r
        H = jf.T @ jf
        total += 0.5 * float(r @ r)
        for i in range(width):
            grad[s + i] += g[i * n:(i + 1) * n]
            for j in range(i + 1):
                hess[s + i, i - j] += H[i * n:(i + 1) * n, j * n:(j + 1) * n]

    start = _start(ctx, task)
    add(0, *_initial(ctx, q[0], q[1], task, n, True))
    for s in range(T - 1):
        add(s, *_dynamics(ctx, q[s], q[s + 1], q[s + 2], f[s + 1], n, True, timer))
    for t in range(S):
        along = start + (t / T) * (task["goal"] - start)
        add(t, *_step(ctx, q[t], f[t], rmem[t], along, True))
    add(T - 1, *_final(ctx, q[T - 1], q[T], task, n, True))
    return total, grad, hess


@functools.lru_cache(maxsize=32)
def _band_index(S: int, n: int, b: int):
    """Scatter indices from blocks [S, b+1, n, n] into LAPACK lower band storage
    ab[(b+1)n, S n] with ab[i − j, j] = A[i, j] (i ≥ j)."""
    k, dd, p, qq = np.meshgrid(np.arange(S), np.arange(b + 1), np.arange(n), np.arange(n), indexing="ij")
    keep = (k - dd >= 0) & ((dd > 0) | (p >= qq))
    rows = (k * n + p)[keep]
    cols = ((k - dd) * n + qq)[keep]
    flat = np.ravel_multi_index((k[keep], dd[keep], p[keep], qq[keep]), (S, b + 1, n, n))
    return rows - cols, cols, flat


def to_band(hess: np.ndarray) -> np.ndarray:
    S, bp1, n, _ = hess.shape
    r, c, flat = _band_index(S, n, bp1 - 1)
    ab = np.zeros((bp1 * n, S * n))
    ab[r, c] = hess.reshape(-1)[flat]
    return ab


def damped_solve(hess: np.ndarray, grad: np.ndarray, mu: float) -> np.ndarray | None:
    """δ = −(JᵀJ + μ (diag + 1e-6 max diag + 1e-12))⁻¹ Jᵀr via banded Cholesky; None if the
    damped matrix is not positive definite (JAX would give NaNs and reject the step)."""
    S, _, n, _ = hess.shape
    ab = to_band(hess)
    diag = ab[0].copy()
    ab[0] += mu * (diag + 1e-6 * diag.max() + 1e-12)
    try:
        cb = sla.cholesky_banded(ab, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return None
    return -sla.cho_solve_banded((cb, True), grad.reshape(-1), check_finite=False).reshape(S, n)


def retract(ctx: _Ctx, q, f, rmem, delta):
    nv, nf = ctx.nv, 3 * ctx.C
    q_new = np.stack([ctx.integrate(q[t], delta[t, :nv]) for t in range(q.shape[0])])
    f_new = f + delta[:, nv:nv + nf].reshape(f.shape)
    r_new = rmem + delta[:, nv + nf:]
    return q_new, f_new, r_new


def task_iteration(ctx: _Ctx, q, f, rmem, task, mu: float, trials: int = 1,
                   mu_min: float = 1e-8, mu_max: float = 1e8, timer: _Timer | None = None):
    """One LM iteration of one task, as cio_jax.solver.iterate: returns
    (q, f, r, cost, mu_next, accepted, gradient_norm)."""
    timer = timer or _Timer()
    t0 = time.perf_counter()
    c0, grad, hess = task_linearize(ctx, q, f, rmem, task, timer)
    t1 = time.perf_counter()
    timer.add("linearize", t1 - t0)
    out = (q, f, rmem, c0, mu * 4.0**trials, False)
    for k in range(trials):
        mu_k = mu * 4.0**k
        ta = time.perf_counter()
        delta = damped_solve(hess, grad, mu_k)
        tb = time.perf_counter()
        timer.add("solve", tb - ta)
        if delta is None:
            continue
        qn, fn, rn = retract(ctx, q, f, rmem, delta)
        cn = task_cost(ctx, qn, fn, rn, task)
        timer.add("cost", time.perf_counter() - tb)
        if np.isfinite(cn) and cn < c0:
            out = (qn, fn, rn, cn, mu_k / 3.0, True)
            break
    qn, fn, rn, cn, mu_next, acc = out
    return qn, fn, rn, cn, float(np.clip(mu_next, mu_min, mu_max)), acc, float(np.sqrt(np.sum(grad**2)))


# -------------------------------------------------------------------- batch API
def _ctx_for(ch, weights, physics_scale):
    return _Ctx(ch, weights, physics_scale)


def reference_iteration(ch: Character, horizon: int, x: Trajectory, tasks_np: TaskData,
                        mu: Any = 1e-2, weights: CostWeights | None = None,
                        physics_scale: float = 1.0, trials: int = 1,
                        info: dict | None = None) -> tuple[Trajectory, np.ndarray]:
    """One LM iteration for each of N tasks (a Python loop): x is a batched Trajectory
    (q [N, S, nq], f [N, S, C, 3], r [N, S, nr]), tasks_np a batched TaskData, mu a scalar
    or [N] (the solver state's damping). Returns (new_x, cost [N]); with `info` a dict,
    fills it with per-task mu_next, accepted, gradient_norm and a time breakdown (s)."""
    weights = CostWeights() if weights is None else weights
    q_all, f_all, r_all = (np.asarray(a, np.float64) for a in x)
    N, S = q_all.shape[:2]
    if S != horizon + 1:
        raise ValueError(f"x has {S} steps, expected horizon + 1 = {horizon + 1}")
    mus = np.broadcast_to(np.asarray(mu, np.float64), (N,))
    ctx = _ctx_for(ch, weights, physics_scale)
    timer = _Timer()
    qs, fs, rs, costs, mu_next, accepted, gnorm = [], [], [], [], [], [], []
    for i in range(N):
        qn, fn, rn, cn, mn, acc, gn = task_iteration(
            ctx, q_all[i], f_all[i], r_all[i], _task_dict(tasks_np, i), float(mus[i]), trials, timer=timer)
        qs.append(qn), fs.append(fn), rs.append(rn), costs.append(cn)
        mu_next.append(mn), accepted.append(acc), gnorm.append(gn)
    if info is not None:
        info.update(mu=np.array(mu_next), accepted=np.array(accepted),
                    gradient_norm=np.array(gnorm), time_s=dict(timer.t))
    return Trajectory(np.stack(qs), np.stack(fs), np.stack(rs)), np.array(costs)


def reference_cost(ch: Character, horizon: int, x: Trajectory, tasks_np: TaskData,
                   weights: CostWeights | None = None, physics_scale: float = 1.0) -> np.ndarray:
    weights = CostWeights() if weights is None else weights
    q_all, f_all, r_all = (np.asarray(a, np.float64) for a in x)
    ctx = _ctx_for(ch, weights, physics_scale)
    return np.array([task_cost(ctx, q_all[i], f_all[i], r_all[i], _task_dict(tasks_np, i))
                     for i in range(q_all.shape[0])])


def reference_linearize(ch: Character, x_task: Trajectory, task: dict,
                        weights: CostWeights | None = None, physics_scale: float = 1.0):
    """(cost, gradient [S, n], Hessian blocks [S, 3, n, n]) of one task."""
    weights = CostWeights() if weights is None else weights
    ctx = _ctx_for(ch, weights, physics_scale)
    q, f, r = (np.asarray(a, np.float64) for a in x_task)
    return task_linearize(ctx, q, f, r, task)


# -------------------------------------------------------------------- checks
def check_inverse_fd_layout(ch: Character, seed: int = 0) -> float:
    """mjd_inverseFD's DfDv against a plain forward difference of mj_inverse: returns
    the relative error of the transposed layout (the one used above); raises if the
    untransposed layout would fit better."""
    m = copy.deepcopy(ch.mj_model)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    d.qpos[:] = ch.reference_qpos
    mujoco.mj_integratePos(m, d.qpos, 0.3 * rng.normal(size=m.nv), 1.0)
    d.qvel[:] = rng.normal(size=m.nv)
    d.qacc[:] = rng.normal(size=m.nv)
    mujoco.mj_inverse(m, d)
    base = np.array(d.qfrc_inverse)
    qpos, qvel, qacc = np.array(d.qpos), np.array(d.qvel), np.array(d.qacc)
    Dq, Dv, Da = (np.zeros((m.nv, m.nv)) for _ in range(3))
    mujoco.mjd_inverseFD(m, d, FD_EPS, 0, Dq, Dv, Da, None, None, None, None)
    fd = np.zeros((m.nv, m.nv))  # fd[i, j] = ∂qfrc_i/∂v_j
    d2 = mujoco.MjData(m)
    for j in range(m.nv):
        d2.qpos[:], d2.qvel[:], d2.qacc[:] = qpos, qvel, qacc
        d2.qvel[j] += FD_EPS
        mujoco.mj_inverse(m, d2)
        fd[:, j] = (d2.qfrc_inverse - base) / FD_EPS
    scale = np.abs(fd).max()
    err_t = np.abs(Dv.T - fd).max() / scale
    err_n = np.abs(Dv - fd).max() / scale
    if not err_t < err_n:
        raise AssertionError(f"mjd_inverseFD layout: transposed err {err_t:.2e} vs untransposed {err_n:.2e}")
    check_inverse_fd_layout.untransposed_err = float(err_n)
    return float(err_t)


def random_trajectory(ch: Character, tasks_np: TaskData, horizon: int, seed: int = 0,
                      n_memory: int = 0) -> Trajectory:
    """A random-ish trajectory near the tasks' start: smooth tangent noise on the pose
    (root ~3 cm / 0.05 rad, joints ~0.2 rad), contact forces around the body weight with
    random sign of some normals, so that contacts are both above and below the ground and
    all branches of the min/max terms are visited."""
    m = ch.mj_model
    rng = np.random.default_rng(seed)
    N, S = tasks_np.q_init.shape[0], horizon + 1
    q = np.zeros((N, S, ch.nq))
    scale = np.full(ch.nv, 0.2)
    scale[ch.root_dofs[:3]] = 0.03
    if len(ch.root_dofs) == 6:
        scale[ch.root_dofs[3:]] = 0.05
    for i in range(N):
        walk = np.cumsum(rng.normal(size=(S, ch.nv)), axis=0) / np.sqrt(S)
        for t in range(S):
            qt = np.array(tasks_np.q_init[i], np.float64)
            mujoco.mj_integratePos(m, qt, scale * walk[t] + 0.01 * rng.normal(size=ch.nv), 1.0)
            q[i, t] = qt
    mg = ch.total_mass * 9.81
    C = ch.n_contacts
    f = mg / max(C, 1) * rng.normal(size=(N, S, C, 3)) * np.array([0.3, 0.3, 1.0])
    f[..., 2] += mg / max(C, 1) * 0.5
    r = 0.1 * rng.normal(size=(N, S, n_memory))
    return Trajectory(q, f, r)


def self_check(character: str = "biped", horizon: int = 20, n_tasks: int = 1, seed: int = 0,
               verbose: bool = True, standing_height: float | None = None) -> dict:
    """Compare the reference with cio_jax on a random-ish trajectory (float64):
    cost (must agree to 1e-6 relative; we see ~1e-13), gradient Jᵀr (FD: 1e-3 relative),
    Gauss–Newton Hessian JᵀJ and one damped LM step (trials = 1) from the same state."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from cio_jax import solver
    from cio_jax.cio import problem, tasks
    from cio_jax.cio.costs import CostParams
    from cio_jax.linalg import banded
    from cio_jax.model import fluid
    from cio_jax.model.character import load_character
    from cio_jax.model.characters import spec_by_name

    assert fluid.PARASITIC_DRAG == PARASITIC_DRAG
    ch = load_character(spec_by_name(character))
    if standing_height is not None:
        ch = dataclasses.replace(ch, standing_height=float(standing_height))
    weights = CostWeights()
    prob = problem.make_problem(ch, horizon)
    task_b = tasks.sample_tasks(ch, jax.random.PRNGKey(0), n_tasks)
    tasks_np = TaskData(*(np.asarray(a) for a in task_b))
    x = random_trajectory(ch, tasks_np, horizon, seed)
    mu = 1e-2
    out: dict[str, Any] = {"character": character, "horizon": horizon, "n_tasks": n_tasks,
                           "mjd_inverseFD_layout_err": check_inverse_fd_layout(ch),
                           "mjd_inverseFD_untransposed_err": check_inverse_fd_layout.untransposed_err}

    @jax.jit
    def jax_lin(xq, xf, xr, task):
        params = CostParams(task, weights, jnp.asarray(1.0))
        lin = solver.linearize(prob, Trajectory(xq, xf, xr), params)
        c = solver.cost(prob, Trajectory(xq, xf, xr), params)
        return c, lin

    @jax.jit
    def jax_trial(xq, xf, xr, task, lin):
        # the first trial of solver.iterate (μ = state.mu), from the same linearisation
        params = CostParams(task, weights, jnp.asarray(1.0))
        factor = banded.cholesky(solver.damped(lin.hessian, mu))
        delta = -banded.solve(factor, lin.gradient)
        x_new = solver.retract_all(prob, Trajectory(xq, xf, xr), delta)
        return solver.cost(prob, x_new, params), delta

    t0 = time.perf_counter()
    rows = []
    for i in range(n_tasks):
        task_j = jax.tree.map(lambda a: a[i], task_b)
        xi = Trajectory(*(np.asarray(a[i]) for a in x))
        c_jax, lin = jax_lin(*(jnp.asarray(a) for a in xi), task_j)
        c_trial_jax, delta_jax = jax_trial(*(jnp.asarray(a) for a in xi), task_j, lin)
        if i == 0:
            out["jax_compile_and_first_run_s"] = time.perf_counter() - t0
        task_i = _task_dict(tasks_np, i)
        ctx = _ctx_for(ch, weights, 1.0)
        c_ref_only = task_cost(ctx, *xi, task_i)
        c_ref, g_ref, h_ref = task_linearize(ctx, *xi, task_i)
        g_jax, h_jax = np.asarray(lin.gradient), np.asarray(lin.hessian.blocks)
        # the JAX blocks with k − d < 0 are outside the matrix (ignored); mask them
        valid = (np.arange(h_jax.shape[0])[:, None] >= np.arange(h_jax.shape[1])[None, :])
        h_jax = h_jax * valid[:, :, None, None]
        delta_ref = damped_solve(h_ref, g_ref, mu)
        qn, fn, rn = retract(ctx, *xi, delta_ref)
        c_trial_ref = task_cost(ctx, qn, fn, rn, task_i)
        delta_jax = np.asarray(delta_jax)
        rows.append({
            "cost_ref": c_ref_only, "cost_jax": float(c_jax),
            "cost_rel_err": abs(c_ref_only - float(c_jax)) / abs(float(c_jax)),
            "linearize_cost_rel_err": abs(c_ref - float(c_jax)) / abs(float(c_jax)),
            "grad_rel_err": float(np.linalg.norm(g_ref - g_jax) / np.linalg.norm(g_jax)),
            "grad_max_rel_err": float(np.abs(g_ref - g_jax).max() / np.abs(g_jax).max()),
            "hess_rel_err": float(np.linalg.norm(h_ref - h_jax) / np.linalg.norm(h_jax)),
            "step_rel_err": float(np.linalg.norm(delta_ref - delta_jax) / np.linalg.norm(delta_jax)),
            "trial_cost_ref": c_trial_ref, "trial_cost_jax": float(c_trial_jax),
            "trial_cost_rel_err": abs(c_trial_ref - float(c_trial_jax)) / abs(float(c_trial_jax)),
        })
    out["tasks"] = rows
    worst = {k: max(r[k] for r in rows) for k in rows[0] if k.endswith("err")}
    out["worst"] = worst
    out["pass"] = bool(worst["cost_rel_err"] < 1e-6 and worst["grad_rel_err"] < 1e-3)
    if verbose:
        print(f"self-check {character} T={horizon} N={n_tasks}: mjd_inverseFD DfDv.T vs plain FD "
              f"{out['mjd_inverseFD_layout_err']:.1e} (untransposed {out['mjd_inverseFD_untransposed_err']:.1e})")
        for i, r in enumerate(rows):
            print(f"  task {i}: cost ref {r['cost_ref']:.10e} jax {r['cost_jax']:.10e} "
                  f"rel {r['cost_rel_err']:.1e} | grad rel {r['grad_rel_err']:.1e} "
                  f"(max {r['grad_max_rel_err']:.1e}) | JᵀJ rel {r['hess_rel_err']:.1e} | "
                  f"LM step rel {r['step_rel_err']:.1e} | cost after step ref "
                  f"{r['trial_cost_ref']:.6e} jax {r['trial_cost_jax']:.6e} rel {r['trial_cost_rel_err']:.1e}")
        print("  PASS" if out["pass"] else "  FAIL", "(cost < 1e-6 rel, gradient < 1e-3 rel)")
    return out


if __name__ == "__main__":
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--character", default="biped")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--tasks", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the numbers here")
    ap.add_argument("--standing-height", type=float, default=None,
                    help="override Character.standing_height")
    a = ap.parse_args()
    res = self_check(a.character, a.horizon, a.tasks, a.seed, standing_height=a.standing_height)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=2, default=float)
    raise SystemExit(0 if res["pass"] else 1)
