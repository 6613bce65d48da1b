"""Agents: one SAC core (`sac.py`) and one small module per method."""
