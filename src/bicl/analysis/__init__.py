"""bicl.analysis."""
