# ruff: noqa: E402, E501, B007
"""Refit a run's re-planning executions in another frame or with rotated copies (issue 27 item 6).

`--frames goal body`: the samples re-expressed in each `policy_frame` (the swimmer's
goal frame has the world's axes; the body frame the root's); `--rotations K`: K copies of
every execution turned by a uniformly random rotation (the neutrally buoyant swimmer's
dynamics are invariant under rotations). A new network of the run's size, `--epochs`
sweeps; then the policy alone: own goals, cio-eval's test cases (seed 1): the first goal
by the jump, the second leg's progress and success, the second leg from a fresh start at
the root's place, and from the reference joints with the rotation kept.

    python benchmarks/frame_refit.py runs/imit_swimmer_t64_l4/checkpoint.msgpack \
        --expert runs/imit_swimmer_t64_l4/goal_family_expert.npz --frames goal body --rotations 0
    python benchmarks/frame_refit.py ... --frames goal --rotations 4 --epochs 600
"""

import dataclasses
import time

import numpy as np
import run_analysis

ap = run_analysis.parser("body refit")
ap.add_argument("--expert", required=True)
ap.add_argument("--epochs", type=int, default=3000)
ap.add_argument("--frames", nargs="+", default=["goal"])
ap.add_argument("--rotations", type=int, default=4)
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax
import jax.numpy as jnp
from omegaconf import OmegaConf

from cio_jax.config.build import build_setup, imitation_config
from cio_jax.evaluation import evaluate
from cio_jax.execution import execute, imitation
from cio_jax.model import quaternion

ch = setup.ch
T = setup.config.horizon
nm = setup.config.n_memory
ex = imitation.Rollouts(**dict(np.load(args.expert)))
a0 = int(ch.mj_model.jnt_qposadr[ch.mj_model.dof_jntid[ch.root_dofs[0]]])
rd = int(ch.root_dofs[0])
vo = 9 + ch.nq - 7 + nm
C = ch.n_contacts


def to_body(ex):
    R = np.asarray(jax.vmap(jax.vmap(quaternion.to_mat))(jnp.asarray(ex.q[:, :T, a0 + 3 : a0 + 7])))  # [N,T,3,3]
    Rt = np.swapaxes(R, -1, -2)
    s = ex.states.copy()
    a = ex.labels.copy()
    s[..., 0:3] = np.einsum("ntij,ntj->nti", Rt, s[..., 0:3])
    s[..., 3:9] = np.array([1.0, 0, 0, 0, 1, 0])
    s[..., vo + rd : vo + rd + 3] = np.einsum("ntij,ntj->nti", Rt, s[..., vo + rd : vo + rd + 3])
    a[..., rd : rd + 3] = np.einsum("ntij,ntj->nti", Rt, a[..., rd : rd + 3])
    for c in range(C):
        o = vo + ch.nv + 3 * c
        s[..., o : o + 3] = np.einsum("ntij,ntj->nti", Rt, s[..., o : o + 3])
        o = ch.nv + nm + 3 * c
        a[..., o : o + 3] = np.einsum("ntij,ntj->nti", Rt, a[..., o : o + 3])
    return ex._replace(states=s, labels=a)


def rotated(ex, K, seed=0):
    rng = np.random.default_rng(seed)
    outs = [ex]
    for k in range(K):
        u = rng.standard_normal((ex.q.shape[0], 4))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        R = np.asarray(jax.vmap(quaternion.to_mat)(jnp.asarray(u)))[:, None]  # [N,1,3,3]
        s = ex.states.copy()
        a = ex.labels.copy()
        rot = lambda x: np.einsum("ntij,ntj->nti", np.broadcast_to(R, x.shape[:2] + (3, 3)), x)
        s[..., 0:3] = rot(s[..., 0:3])
        s[..., 3:6] = rot(s[..., 3:6])
        s[..., 6:9] = rot(s[..., 6:9])
        s[..., vo + rd : vo + rd + 3] = rot(s[..., vo + rd : vo + rd + 3])
        a[..., rd : rd + 3] = rot(a[..., rd : rd + 3])
        for c in range(C):
            o = vo + ch.nv + 3 * c
            s[..., o : o + 3] = rot(s[..., o : o + 3])
            o = ch.nv + nm + 3 * c
            a[..., o : o + 3] = rot(a[..., o : o + 3])
        outs.append(ex._replace(states=s, labels=a))
    return imitation.Rollouts(
        *(np.concatenate([getattr(o, f) for o in outs]) for f in ("q", "states", "labels", "kept"))
    )


steps = 2 * T + T // 2
cases = evaluate.make_test_cases(
    ch, jax.random.fold_in(jax.random.PRNGKey(1), 7919), 50, steps, T, cfg.distance, cfg.max_heading_offset_deg
)
g = np.asarray(cases.goals)
config = dataclasses.replace(imitation_config(cfg), epochs=args.epochs)
dtype = state.policy.norm.a_mean.dtype
for fr in args.frames:
    c2 = OmegaConf.create(OmegaConf.to_container(cfg))
    c2.policy_frame = fr
    s2, e2 = build_setup(c2)
    ch2 = s2.ch
    pc = s2.config.policy
    data_ex = to_body(ex) if fr == "body" else ex
    if args.rotations:
        data_ex = rotated(data_ex, args.rotations)
    if fr == "body":  # check the conversion against observe in the body frame
        t = 5
        n = 3
        print("check rot consts", np.abs(data_ex.states[n, t, 3:9] - [1, 0, 0, 0, 1, 0]).max())
    segs = imitation.Segments(s2, state, e2, config)
    data = imitation.samples(data_ex)
    ki, kf = jax.random.split(jax.random.PRNGKey(0))
    pol = imitation.new_policy(pc, data, ki, dtype)
    t0 = time.perf_counter()
    pol, err = imitation.fit(s2, config, pol, data, kf)
    fs = time.perf_counter() - t0
    roots = evaluate.root_positions(ch2, segs.policy_executions(pc, pol))
    own = evaluate.goal_distance(ch2, roots[:, -1], np.asarray(segs.params.cost.task.goal))
    vis = jax.jit(jax.vmap(lambda s, gg, h: execute.visited_states(ch2, pc, e2, s2.weights, pol, s, gg, h)))
    st0 = jax.vmap(lambda q: execute.start_state(ch2, q, nm))(cases.q_init)
    full = vis(st0, cases.goals, cases.headings)
    root = evaluate.root_positions(ch2, np.asarray(full.q))
    d1 = np.linalg.norm(root - g[:, :1], axis=2)
    d2 = np.linalg.norm(root - g[:, -1:], axis=2)
    atT = jax.tree.map(lambda a: a[:, T], full)
    # second leg from the reference pose at rest at the root's place (a fresh start)
    q = jnp.broadcast_to(jnp.asarray(ch.reference_qpos), atT.q.shape).at[:, :3].set(atT.q[:, :3])
    fresh = vis(jax.vmap(lambda qq: execute.start_state(ch2, qq, nm))(q), cases.goals[:, T:], cases.headings[:, T:])
    df = np.linalg.norm(evaluate.root_positions(ch2, np.asarray(fresh.q)) - g[:, -1:], axis=2)

    def ref_joints(s):
        q = jnp.broadcast_to(jnp.asarray(ch.reference_qpos), s.q.shape).at[:, :7].set(s.q[:, :7])
        return jax.vmap(lambda qq: execute.start_state(ch2, qq, nm))(q)

    rj = vis(ref_joints(atT), cases.goals[:, T:], cases.headings[:, T:])
    dr = np.linalg.norm(evaluate.root_positions(ch2, np.asarray(rj.q)) - g[:, -1:], axis=2)
    print(
        f"  joints reference, rotation kept, rest: reached in T {(dr[:, T] <= 0.2).mean():.2f} progress {np.median(dr[:, 0] - dr[:, T]):.3f}"
    )
    print(
        f"{fr}: train err {err:.4f} fit {fs:.0f}s own {int((own <= 0.2).sum())}/{len(own)} | first goal at T {(d1[:, T] <= 0.2).mean():.2f} (median {np.median(d1[:, T]):.3f})"
        f" | second leg: progress in T {np.median(d2[:, T] - d2[:, 2 * T]):.3f} m, min d2 median {np.median(d2[:, T:].min(1)):.3f}, success {(d2[:, -1] <= 0.2).mean():.2f}"
        f" | second leg from a fresh pose: reached in T {(df[:, T] <= 0.2).mean():.2f} progress {np.median(df[:, 0] - df[:, T]):.3f}",
        flush=True,
    )
