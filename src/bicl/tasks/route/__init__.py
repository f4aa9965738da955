"""bicl.tasks.route."""
