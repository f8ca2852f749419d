"""A training run (``python -m gtajax.train``, docs/design.md §6): its folder (:mod:`.folder`:
the files and what a start may do with them, no JAX) and the run itself (:mod:`.loop`: lock,
build, restore, compile, the host loop). Importing this package loads nothing."""
