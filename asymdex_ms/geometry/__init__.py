"""Geometry below every other layer: batched SE(3) math (``se3``) and world poses of scene bodies (``poses``).

Agents, envs, solutions and the grasp phase all import it; it imports nothing of the package.
"""
