"""The paper's evaluation of a trained run on the four splits (§IV, docs/design.md §5).

``python -m gtajax.evaluate`` is the command (``__main__``).  Importing this package loads
nothing: each job lives in its own module, which imports what it needs::

    checks      the command's argument checks, before JAX loads (ALL_SPLITS, check_splits)
    report      what the command shows, no JAX: the progress over a split's episodes, the
                tables; made_by_pool (whether a report comes from the pooled evaluator)
    run_policy  a trained run's policy: load_run (config, parameters), LoadedPolicy and
                load_run_policy (one env at a time, for the replay tool)
    episodes    the split's kitchens (bank), the pool of envs and its compiled evaluator;
                evaluate_split: one split's metrics and per-episode records
    gamma       baseline_gamma: γ from a Baseline run (its eval.json, or an evaluation now)
    command     run: the command's arguments to eval.json and the printed tables
"""
