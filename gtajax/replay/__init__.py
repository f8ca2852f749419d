"""Replays: episodes (and training curves) recorded into rerun ``.rrd`` files.

``python -m gtajax.replay`` is the command (``__main__``; ``docs/replay.md``).  Importing this
package loads nothing: each job lives in its own module, which imports what it needs::

    checks      the command's argument checks, before JAX or rerun load (and POLICIES)
    geometry    the placed objects' boxes and the cameras near a point (jitted, host results)
    policies    the host-side policies: random, wander, the scripted oracle, a run's policy
    episode     one episode of one env as host StepRecords (episode_key, start_episode)
    surface     a kitchen's surface voxels merged into boxes (numpy)
    recording   the rerun stream a file is written through (chunks by size, atomic file)
    log         what each entity of a replay holds: the kitchen, an episode, a step; Φ colours
    record      record_replay: episodes of a policy in an env into one file; size_bound
    curves      record_metrics: a run's metrics.jsonl as Scalars on an env_steps timeline
    command     build: the env and the policy of the command's arguments
"""
