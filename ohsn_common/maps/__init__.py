"""Static geometry of a world: walls, maps and the kernels that query them (low in the house:
numpy, numba, scipy and ohsn_common.errors/dataconf only; never sim/, mpc/ or services/)."""
