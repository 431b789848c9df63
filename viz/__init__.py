"""Viewing runs: videos of the planner thinking, Rerun recordings, self-contained HTML reports."""
