"""Geometry stages: places from camera poses, pose comparisons."""
