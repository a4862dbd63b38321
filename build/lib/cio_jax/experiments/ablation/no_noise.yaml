# @package _global_
# No sensor noise and no hidden-layer noise (σ_ε = σ_γ = 0).
ablation_name: no_noise
outer:
  sensor_noise: 0.0
policy:
  hidden_noise: 0.0
