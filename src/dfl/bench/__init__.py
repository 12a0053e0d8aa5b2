"""Micro-benchmarks of the project's pieces (inference latency, ...), run as modules."""
