"""Reports for people: figures built from the pure results in ``backend.domain``."""
