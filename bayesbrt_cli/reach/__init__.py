"""HJ reachability: grids, upwind schemes, the relative dynamics, the collision target and
the BRT solver. Pure numerics (JAX and numpy), no I/O."""
