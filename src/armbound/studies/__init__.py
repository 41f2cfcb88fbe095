"""Studies over many runs: ``armbound compare`` (:mod:`.compare`: what the learning buys) and
``armbound sweep`` (:mod:`.sweep`: grids, zips and Monte Carlo on a Dask cluster), and what each
run is judged by (:mod:`.metrics`)."""
