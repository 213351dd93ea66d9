"""Two-layer Voronoi coverage planning for hybrid aerial-ground teams (pure computation).

The method is the modules at this level; planner.lab holds figures, sweeps and the CLI.
Importing the package does nothing: numba (and its cache folder) is set up by planner.jit,
which the kernel modules import instead of numba.
"""
