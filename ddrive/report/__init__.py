"""Reports: the paper's tables, claims and figures rebuilt from a store."""
