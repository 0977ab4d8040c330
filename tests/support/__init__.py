"""Helpers the tests share: virtual buses and clocks, runs in a network namespace, references."""
