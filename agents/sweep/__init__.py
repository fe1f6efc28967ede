"""``nsmooth sweep``: grids of scenarios, batched, on any backend."""
