"""Parameter studies and the balancer sweep, run point by point through Dask."""
