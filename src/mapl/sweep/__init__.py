"""Experiment grids (method x terrain x seed x variant) run locally or on a Ray cluster."""
