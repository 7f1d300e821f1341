"""terrains package."""
