"""The headless diagram: plant + law + phase machine in one process, no middleware."""
