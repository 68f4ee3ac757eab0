"""Trajectories: the env's state records cut into fixed-length windows, and the replay buffer B that holds them."""
