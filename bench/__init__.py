"""Benchmarks: run with `make bench` (or `python -m bench.<name>`). Not part of the test suite."""
