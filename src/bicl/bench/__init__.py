"""Benchmarks behind ``bicl bench``."""
