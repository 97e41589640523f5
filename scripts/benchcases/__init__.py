"""Benchmark cases, one module per algorithm family; each exposes ``CASES = {name: fn(args) -> [records]}``."""
