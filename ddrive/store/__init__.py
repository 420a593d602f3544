"""The artifact store: its folders and locks, the run record, the artifact files (actors,
Parquet tables, MCAP logs), the index and the inventory, and the reader of untrusted files
that every one of them goes through."""
