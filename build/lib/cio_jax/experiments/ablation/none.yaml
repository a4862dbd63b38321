# @package _global_
ablation_name: full
