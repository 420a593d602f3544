"""Episode and test logs: Parquet tables and MCAP files that Foxglove opens."""
