"""Experiments built from the library: the built-in demo, planted weights and NGSIM train / test."""
