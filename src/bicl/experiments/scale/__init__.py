"""Grids past one process: the blocks of work a grid is cut into and the backends that run them.

* :mod:`bicl.experiments.scale.blocks`: a :class:`~bicl.experiments.scale.blocks.Block` is one
compiled program's worth
  of training (one ``bicl train`` plan; one ``bicl reproduce`` cell). A worker computes it in a
  scratch folder of its own and returns the run directory's files as bytes
  (:class:`~bicl.experiments.scale.blocks.BlockResult`); the driver alone installs them
  (:func:`~bicl.experiments.scale.blocks.install_run_dir`), so a killed worker never leaves half a
  cell;
* :mod:`bicl.experiments.scale.ray_backend`:
:class:`~bicl.experiments.scale.ray_backend.RayBackend` runs blocks as Ray
  tasks (retried when a worker dies) with the same device layout as the driver, so the results
  are bit-identical to the in-process backend;
* :mod:`bicl.experiments.scale.grid` and :mod:`bicl.experiments.scale.train`: ``bicl reproduce``
and ``bicl train`` /
  ``--resume`` on a backend.

Nothing here imports Ray until a :class:`~bicl.experiments.scale.ray_backend.RayBackend` is made;
the
in-process backend (the default) never does. ``docs/scale.md`` describes it all.
"""
