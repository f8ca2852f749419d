"""The suite's own scheduling (tests/conftest.py): the longest files go out first, by name — a
renamed or removed file must not silently fall back to the end of the queue."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import conftest

HERE = Path(__file__).resolve().parent


def test_longest_first_names_existing_files_once():
    names = conftest.LONGEST_FIRST
    assert len(set(names)) == len(names)
    assert [n for n in names if not (HERE / n).is_file()] == []


def test_items_sorted_by_file_rank_keeping_their_order():
    first, second = conftest.LONGEST_FIRST[:2]
    item = lambda f, i: SimpleNamespace(path=HERE / f, i=i)  # noqa: E731
    items = [item("test_unlisted.py", 0), item(second, 1), item(first, 2), item(second, 3), item(first, 4)]
    conftest.pytest_collection_modifyitems(None, items)
    assert [(it.path.name, it.i) for it in items] == [(first, 2), (first, 4), (second, 1), (second, 3),
                                                       ("test_unlisted.py", 0)]
