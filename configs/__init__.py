"""Shipped configurations (TOML): planner defaults, the demo's lighter planner, weights and driver styles."""
