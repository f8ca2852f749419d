"""What the evaluation shows, and how its reports read back, without JAX: the progress over a
split's episodes, the paper's tables, and :func:`made_by_pool` and :func:`split_metrics` (which
``experiments.tables`` imports, so this module stays light)."""

from __future__ import annotations

import time

from tqdm import tqdm

from gtajax import progress

LINE_EVERY = 10.0  # seconds between progress lines of one split (quiet=true, or not a terminal)


def made_by_pool(report: dict) -> bool:
    """Whether an evaluation report comes from this pooled evaluator (each result names its pool):
    earlier reports drew other episodes, so they neither stand in for a new one nor give γ."""
    return all("pool" in r for r in report.get("results", []))


def without_records(report: dict) -> dict:
    """The report without its per-episode records (megabytes): what is archived and committed."""
    return dict(report, results=[{k: v for k, v in r.items() if k != "records"} for r in report["results"]])


def split_metrics(report: dict, split: str, teacher: bool) -> dict | None:
    """The metrics of ``report``'s result for ``split`` with the teacher present or not (None when
    the report has no such result)."""
    for r in (report or {}).get("results", []):
        if r["split"] == split and r["teacher_present"] == teacher:
            return r["metrics"]
    return None


def format_tables(results: list[dict]) -> str:
    """The paper's tables for one run (SR/SPL, Δλ, ask statistics) as Markdown."""
    lines = ["| teacher | split | episodes | SR % | SPL % | ask % | consec. % | vapid % | insig. % | Δλ nav | Δλ ask |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        m = r["metrics"]
        f = lambda v, s=100.0: "–" if v != v else f"{v * s:.1f}"  # noqa: E731 (NaN -> dash)
        lines.append(f"| {'present' if r['teacher_present'] else 'absent'} | {r['split']} | {r['episodes']} | "
                     f"{f(m['sr'])} | {f(m['spl'])} | {f(m['ask_pct'], 1)} | {f(m['consecutive_pct'], 1)} | "
                     f"{f(m['vapid_pct'], 1)} | {f(m['insignificant_pct'], 1)} | {f(m['nav_dlambda'], 1)} | "
                     f"{f(m['ask_dlambda'], 1)} |")
    return "\n".join(lines)


def split_progress(quiet: bool):
    """Progress over each split's episodes: a tqdm bar on a terminal, plain lines on stdout (one
    at the start, one every ``LINE_EVERY`` seconds, one at the end) when ``quiet`` or stderr is
    not a terminal (:mod:`gtajax.progress`).  Returns ``make(label)``: the ``update(finished, n)``
    of one split (``None`` when progress is off)."""
    mode = progress.configure(quiet=quiet)

    def make(label):
        if mode == "off":
            return None
        state = {"t": None, "last": None, "t0": time.perf_counter()}

        def update(finished, n):
            if mode == "bar":
                if state["t"] is None:
                    state["t"] = tqdm(total=n, desc=label, unit="episode", leave=False)
                state["t"].update(finished - state["t"].n)
                if finished == n:
                    state["t"].close()
                return
            now = time.perf_counter()
            if state["last"] is None or finished == n or now - state["last"] >= LINE_EVERY:
                state["last"] = now
                print(f"{label}: {finished}/{n} episodes ({now - state['t0']:.0f}s)", flush=True)
        return update
    return make
