"""Occupancy mapping: probabilistic voxel map, ray casting, distance field, map files."""
