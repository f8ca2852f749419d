"""The tests' reader of an .rrd file: every logged row, through rerun's ``RrdReader`` (used by
test_replay and test_evaluate's replay of a trained run)."""

from __future__ import annotations

from collections import defaultdict

from rerun.chunk import RrdReader


class Rrd:
    """Every logged row of an .rrd: ``temporal[entity][component] = [(step, value), ...]`` and
    ``static[entity][component] = value``."""

    def __init__(self, path, timeline="step"):
        self.temporal = defaultdict(lambda: defaultdict(list))
        self.static = defaultdict(dict)
        for c in RrdReader(path).stream():
            rb = c.to_record_batch()
            names = [n for n in rb.schema.names if ":" in n and not n.startswith("rerun.")]
            if c.is_static:
                for n in names:
                    self.static[c.entity_path][n] = rb.column(n)[rb.num_rows - 1].as_py()
                continue
            if timeline not in rb.schema.names:
                continue
            steps = rb.column(timeline).to_pylist()
            for n in names:
                col = rb.column(n)
                for i, s in enumerate(steps):
                    if col[i].is_valid:
                        self.temporal[c.entity_path][n].append((s, col[i]))
        for comps in self.temporal.values():
            for n in comps:
                comps[n].sort(key=lambda sv: sv[0])

    def steps(self, entity, component):
        return [s for s, _ in self.temporal[entity][component]]

    def values(self, entity, component):
        """The logged batches (lists), one per row."""
        return [v.as_py() for _, v in self.temporal[entity][component]]

    def texts(self, entity, component="TextLog:text"):
        return [v[0] for v in self.values(entity, component)]
