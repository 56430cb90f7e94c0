"""transmission stage."""
