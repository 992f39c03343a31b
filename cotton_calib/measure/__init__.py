"""Measurement: one path from a side image to a repose angle, for simulated heaps (dumps of sphere clumps or
superquadric bodies, rendered as side views or virtual photos) and for photos of physical heaps alike."""
