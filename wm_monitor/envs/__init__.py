"""Environments other than the quadcopter (the paper's other systems), gym-like, vector observations."""
