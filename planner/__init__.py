"""Two-layer Voronoi coverage planning for hybrid aerial-ground teams (pure computation)."""
