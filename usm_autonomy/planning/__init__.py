"""Path planning: collision checking, OMPL sampling-based planning, smoothing, Voronoi."""
