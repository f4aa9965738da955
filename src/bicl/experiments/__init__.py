"""Training: shared collection drivers, the vmapped trainer, run directories."""
