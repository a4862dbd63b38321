"""What is not the paper's and has not earned a place in the core (as optax's `contrib/`).

Each part plugs into the core through an interface the core defines, never through a
flag inside it: `goal_tangents.GoalTangents` is a sample source of the outer step
(`joint.outer.SampleSource`). Options measured to give no benefit left the code; their
results are in docs/experiments.md.
"""
