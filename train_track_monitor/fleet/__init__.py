"""Fleet scale: many bags as Dask tasks into a versioned Parquet store; alignment, fusion, trends, maps."""
