"""Tools for tests, benchmarks and dry runs: the loopback LLM server."""
