"""Simulation: what the solver gets (stems, superquadric bodies, apparatus meshes, the rendered deck), the one
place that starts LIGGGHTS, the campaign runner with its executors, and the :class:`~.simulator.Simulator`
seam — points in, measured heaps out — that every simulating stage goes through (LIGGGHTS in production, an
analytic stand-in for tests and benchmarks)."""
