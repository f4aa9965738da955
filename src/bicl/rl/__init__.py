"""bicl.rl."""
