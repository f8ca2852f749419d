"""FLOPs and bytes of a compiled XLA program, with every loop body counted as often as it runs.

XLA's own ``compiled.cost_analysis()`` (``HloCostAnalysis``) counts the body of a ``while``
loop ONCE, whatever its trip count: on jax 0.10.2 / CPU a ``lax.scan`` of 10 matmuls reports the
FLOPs of one (``tests/test_bench_cost.py`` pins this).  Every program of the trainer is made of
scans (the rollout over ``num_steps``, the PPO epochs × minibatches × the BPTT scan, GAE), so the
raw figures would be wrong by those factors.  :func:`program_cost` corrects for it:

1. read the optimised HLO module of the compiled program and find its ``while`` instructions and
   their trip counts (XLA annotates counted loops: ``backend_config={"known_trip_count":...}``);
2. for the entry and each loop body/condition, ask XLA's cost analysis for the module re-rooted
   at that computation (``hlo_module_from_text`` + ``hlo_module_cost_analysis``), which gives the
   computation's cost with its own nested loops once each; subtracting the nested loops' figures
   leaves the computation's *own* cost;
3. total = Σ own cost × (product of the trip counts of the loops around it); a condition runs
   trip count + 1 times.

A loop without a known trip count (a data-dependent ``while_loop``) is counted once and reported
in ``unknown_trip_counts``.  Loops inside ``conditional`` branches are left as XLA counts them
(the maximum over the branches, loop bodies once).

"bytes accessed" is XLA's estimate of memory traffic: for each top-level (post-fusion) HLO op,
the bytes of its operands and its result — caches are ignored, so it is an upper bound on the
DRAM traffic of a perfectly cache-less machine, not a measurement.

Under ``shard_map`` / SPMD the compiled module is the per-device program, so the figures are one
device's share; :func:`program_cost` returns them as XLA reports them and the caller scales.
"""

from __future__ import annotations

import re

KEYS = ("flops", "bytes accessed", "transcendentals")

_HEADER = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s*\(.*\{\s*$")
_WHILE = re.compile(r"\swhile\(")
_COND = re.compile(r"condition=%?([\w.\-]+)")
_BODY = re.compile(r"body=%?([\w.\-]+)")
_TRIP = re.compile(r'"known_trip_count":\{"n":"(\d+)"\}')
_CALLS = re.compile(r"(?:calls|to_apply|condition|body|true_computation|false_computation)=%?([\w.\-]+)")
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")
_THROUGH = re.compile(r"calls=%?([\w.\-]+)")  # call / fusion / async: run as often as the caller
_KEEP = re.compile(r"\b(?:is_scheduled|num_partitions|replica_count)=\w+")


def _header(line: str) -> str:
    """The ``HloModule`` line without what ties it to the original entry (its layout, the
    input/output aliasing of donated buffers, ...)."""
    name = line.split()[1].rstrip(",")
    return "HloModule " + ", ".join([name, *_KEEP.findall(line)])


def cost_dict(ca) -> dict:
    """``cost_analysis()``'s answer (a dict, a list of dicts, or None) -> ``{key: float}``."""
    if ca is None:
        return {k: 0.0 for k in KEYS}
    if isinstance(ca, (list, tuple)):
        out = {k: 0.0 for k in KEYS}
        for d in ca:
            for k in KEYS:
                out[k] += float((d or {}).get(k, 0.0))
        return out
    return {k: float(ca.get(k, 0.0)) for k in KEYS}


def _split(text: str):
    """HLO module text -> (header lines, [(name, is_entry, lines)]) in text order."""
    head, comps, cur = [], [], None
    for line in text.splitlines():
        if cur is None:
            m = _HEADER.match(line) if line and not line[0].isspace() else None
            if m and not line.startswith("HloModule"):
                cur = (m.group(2), bool(m.group(1)), [line])
            elif not comps:
                head.append(line)
            continue
        cur[2].append(line)
        if line.startswith("}"):
            comps.append(cur)
            cur = None
    return head, comps


class _Module:
    def __init__(self, text: str, client):
        from jax._src.lib import xla_client as xc

        self._from_text = xc._xla.hlo_module_from_text if hasattr(xc._xla, "hlo_module_from_text") \
            else xc.hlo.hlo_module_from_text
        self._analyse = xc._xla.hlo_module_cost_analysis
        self.client = client
        head, comps = _split(text)
        self.head = [_header(h) if h.startswith("HloModule") else h for h in head]
        self.order = [c[0] for c in comps]
        self.lines = {c[0]: c[2] for c in comps}
        self.entry = next(c[0] for c in comps if c[1])
        self.callees, self.through, self.whiles = {}, {}, {}
        for name, lines in self.lines.items():
            callees, through, whiles = set(), [], []
            for ln in lines[1:]:
                callees.update(_CALLS.findall(ln))
                for b in _BRANCHES.findall(ln):
                    callees.update(x.strip().lstrip("%") for x in b.split(",") if x.strip())
                if _WHILE.search(ln):
                    t = _TRIP.search(ln)
                    whiles.append((_COND.search(ln).group(1), _BODY.search(ln).group(1),
                                   int(t.group(1)) if t else None))
                else:
                    through += _THROUGH.findall(ln)
            self.callees[name], self.through[name], self.whiles[name] = callees, through, whiles
        self._full: dict = {}

    def reachable(self, root: str) -> set:
        seen, todo = set(), [root]
        while todo:
            c = todo.pop()
            if c in seen or c not in self.lines:
                continue
            seen.add(c)
            todo += list(self.callees[c])
        return seen

    def full(self, root: str) -> dict:
        """XLA's cost of the module re-rooted at ``root`` (its nested loops counted once)."""
        if root not in self._full:
            keep = self.reachable(root)
            out = list(self.head)
            for name in self.order:
                if name not in keep:
                    continue
                lines = list(self.lines[name])
                first = lines[0][6:] if lines[0].startswith("ENTRY ") else lines[0]
                lines[0] = ("ENTRY " + first) if name == root else first
                out += lines + [""]
            mod = self._from_text("\n".join(out))
            self._full[root] = cost_dict(self._analyse(self.client, mod))
        return self._full[root]

    def loops(self, comp: str, seen=None) -> list:
        """The ``while`` ops run by ``comp`` directly or through calls/fusions (not through loops
        or conditionals)."""
        seen = set() if seen is None else seen
        if comp in seen or comp not in self.lines:
            return []
        seen.add(comp)
        out = list(self.whiles[comp])
        for c in self.through[comp]:
            out += self.loops(c, seen)
        return out

    def corrected(self, comp: str, stats: dict) -> dict:
        own = dict(self.full(comp))
        total = {k: 0.0 for k in KEYS}
        for cond, body, trip in self.loops(comp):
            stats["loops"] += 1
            if trip is None:
                stats["unknown_trip_counts"] += 1
            n = 1 if trip is None else trip
            for sub, times in ((body, n), (cond, n + 1 if trip is not None else 1)):
                f = self.full(sub)
                c = self.corrected(sub, stats)
                for k in KEYS:
                    own[k] -= f[k]
                    total[k] += times * c[k]
        return {k: total[k] + max(own[k], 0.0) for k in KEYS}


def program_cost(compiled) -> dict:
    """``{flops, bytes accessed, transcendentals}`` of one call of ``compiled`` (a
    ``jax.stages.Compiled``) with loop bodies × trip counts, plus ``xla_*`` (XLA's raw figures,
    bodies once), ``loops``, ``unknown_trip_counts`` and ``loop_aware`` (False: the correction
    failed and the figures are XLA's raw ones)."""
    raw = cost_dict(compiled.cost_analysis())
    res = {**raw, **{f"xla_{k}": v for k, v in raw.items()}, "loops": 0, "unknown_trip_counts": 0,
           "loop_aware": False}
    try:
        exe = compiled.runtime_executable()
        mods = exe.hlo_modules()
        total = {k: 0.0 for k in KEYS}
        stats = {"loops": 0, "unknown_trip_counts": 0}
        reparsed = 0.0
        for hm in mods:
            m = _Module(hm.to_string(), exe.client)
            c = m.corrected(m.entry, stats)
            reparsed += m.full(m.entry)["flops"]
            for k in KEYS:
                total[k] += c[k]
        # the re-parsed module must reproduce XLA's own figure before the correction is trusted
        if abs(reparsed - raw["flops"]) > 1e-6 * max(raw["flops"], 1.0):
            raise RuntimeError(f"re-parsed module gives {reparsed:g} FLOPs, XLA {raw['flops']:g}")
        res.update(total, **stats, loop_aware=True)
    except Exception as e:  # noqa: BLE001 - a private API changed: fall back to XLA's figures
        res["loop_aware_error"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"[:300]
    return res
