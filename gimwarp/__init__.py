"""gimwarp package."""
