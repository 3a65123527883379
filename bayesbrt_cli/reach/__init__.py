"""HJ reachability: grids, upwind schemes, the relative dynamics, the collision target,
the BRT solver, the box lattice, storage codecs and the calibrated level. Pure numerics
(JAX and numpy), no I/O, no config."""
