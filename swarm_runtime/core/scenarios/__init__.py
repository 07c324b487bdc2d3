"""Scenarios: the file format, its loader and checks, and the generator of test scenarios."""
