"""Benchmarks behind ``pilot bench``: each measures a fast path against its plain baseline in one process."""
