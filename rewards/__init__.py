"""Reward models: linear weights and situational models (rewards/situational.py)."""
