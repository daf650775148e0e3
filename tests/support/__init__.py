"""Helpers and oracles shared by the tests (and the benchmarks): not part of the product."""
