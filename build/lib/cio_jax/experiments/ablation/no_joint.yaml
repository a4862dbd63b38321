# @package _global_
# Regress on a static set of optimal trajectories: the trajectories never see the policy.
ablation_name: no_joint
outer:
  joint: false
