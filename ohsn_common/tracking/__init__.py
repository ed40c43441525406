"""Track filtering: what a people tracker reports, smoothed per id, with its uncertainty."""
