"""Re-planned branches: the policy's own states, labelled by re-planning (ours, DAgger-like).

The feedback ladder (benchmarks/feedback_ladder.py, docs/experiments.md §20) found that
re-planning at every control step holds the swimmer's and the biped's training segments
in the T = 1 execution (the biped with 10 LM iterations per re-plan, not 1–3) while no
linear law ā + a_s (s − s̄) around the trajectory does. So the network
is shown what re-planning does from the states it reaches itself:

    every fitted outer step, for every segment i:
      b_i ~ U{1 … max_steps}; the noiseless policy θ̄ drives the segment's start for b_i
      control steps (`execute.visited_states`); the optimiser is pinned at the state it
      reaches (q^{b−1}, f^{b−1}, q^b, r^b, `joint.replanning`) and the rest of the segment
      re-planned, `iterations` LM iterations warm-started from X̄^i; the regression also
      learns (s^t, a^t) of the re-planned trajectory for t ≥ b_i (X̄^i's own for t < b_i)

under the core's noise and gains (`outer.SampleSource`). Only once the coupling is on
(α > 0: in the warm-up the young network drives the swimmer where a 3-iteration re-plan
costs 1e27 and the regression diverged, step 19 of the default run), and only re-plans
that end within `MAX_COST_RATIO` of X̄'s own cost. The re-planned trajectories are
not kept: each step re-plans from X̄ (a cheap, stateless source; `iterations` bounds its
cost at about `iterations` / `to_iterations` of the trajectory optimisation).

Shapes: N segments, S = T + 1 steps; samples [N·T].
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from cio_jax import devices, solver
from cio_jax.execution import execute
from cio_jax.model import configuration
from cio_jax.model.trajectory import Trajectory

MAX_COST_RATIO = 10.0  # a re-plan costing more than this × X̄'s own is not learnt (X̄'s samples instead)


@dataclasses.dataclass(frozen=True)
class ReplannedBranches:
    """The outer step's sample source (`joint.outer.SampleSource`); `max_steps` ≥ 1
    control steps of the policy before re-planning, `iterations` LM iterations."""

    max_steps: int
    iterations: int = 3

    def __post_init__(self):
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"experimental.replanned_branches: must be an integer >= 1 (steps), got {self.max_steps!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"experimental.replanned_iterations: must be an integer >= 1, got {self.iterations!r}")

    def __call__(self, setup, x, params, factors, key):
        from cio_jax.joint import coupling, outer, regression, replanning  # the core's parts

        ch, cfg = setup.ch, setup.config
        T = cfg.horizon
        if self.max_steps >= T:
            raise ValueError(f"experimental.replanned_branches: must be < horizon ({T}), got {self.max_steps}")
        pinned, _ = replanning.make_problem(ch, T, cfg.n_memory)
        branch = jax.random.randint(key, (x.q.shape[0],), 1, self.max_steps + 1)

        def one(xi, p, b):
            goal, heading = p.cost.task.goal, p.cost.task.heading
            start = execute.ExecState(q=xi.q[0], v_prev=p.ptask.v_prev, f_prev=p.ptask.f_prev, r=xi.r[0])
            visited = execute.visited_states(ch, cfg.policy, setup.execution, setup.weights, p.policy, start,
                                             jnp.tile(goal, (self.max_steps, 1)), jnp.full((self.max_steps,), heading))
            st = jax.tree.map(lambda a: a[b], visited)
            q_prev = configuration.integrate(ch, st.q, -st.v_prev * ch.dt)
            target = Trajectory(q=xi.q.at[b - 1].set(q_prev).at[b].set(st.q), f=xi.f.at[b - 1].set(st.f_prev),
                                r=xi.r.at[b].set(st.r))
            plan = replanning.replan(pinned, xi, replanning.pin_params(p, target, b), b, self.iterations)
            s, a = coupling.state_action(ch, plan.x, p)
            s_bar, a_bar = coupling.state_action(ch, xi, p)
            own = solver.cost(pinned, xi, replanning.pin_params(p, xi, b))  # X̄'s cost in its own re-plan
            sound = (p.alpha > 0) & jnp.isfinite(plan.cost) & (plan.cost <= MAX_COST_RATIO * own + 1.0)
            keep = (jnp.arange(T) >= b) & sound & jnp.all(jnp.isfinite(s), axis=1) & jnp.all(jnp.isfinite(a), axis=1)
            return jnp.where(keep[:, None], s, s_bar), jnp.where(keep[:, None], a, a_bar)

        s, a = devices.over_tasks(one, in_axes=(0, outer.PARAM_AXES, 0))(x, params, branch)
        return regression.Samples(s.reshape(-1, s.shape[-1]), a.reshape(-1, a.shape[-1]))
