"""Parquet schemas, validation and atomic I/O of demonstrations and rollouts."""
