"""Smoke test of benchmarks/ab_learn.py: variants compile side by side, alternate, and agree.

No timing assertions (the machine is shared): the JSON's structure, and that the layouts the A/B
swaps give the same training numbers up to float rounding (they are the same model)."""
from __future__ import annotations

import json

import numpy as np
import pytest


def test_ab_learn_quick_writes_json_and_variants_agree(tmp_path, capsys):
    import jax

    from benchmarks import ab_learn

    first = {}
    res = ab_learn.run({**ab_learn.DEFAULTS, "variants": "old,new", "rounds": 2, "quick": True}, first)
    assert res["benchmark"] == "ab_learn" and [r["variant"] for r in res["rows"]] == ["old", "new"]
    for r in res["rows"]:
        assert len(r["times"]) == 2 and all(t > 0 for t in r["times"]) and r["steps_per_s"] > 0
    # the swapped-in older layouts are the same model: one update from the same state agrees
    for a, b in zip(jax.tree.leaves(first["old"]), jax.tree.leaves(first["new"])):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(first["old"]), jax.tree.leaves(first["new"])))


def test_ab_learn_cli_writes_json(tmp_path, capsys):
    from benchmarks import ab_learn

    out = tmp_path / "ab.json"
    assert ab_learn.main(["variants=new", "rounds=1", "quick=true", f"out={out}"]) == 0
    res = json.loads(out.read_text())
    assert [r["variant"] for r in res["rows"]] == ["new"] and len(res["rows"][0]["times"]) == 1
    assert "vs new" in capsys.readouterr().out


def test_ab_learn_bad_variant_is_one_line(capsys):
    from benchmarks import ab_learn

    with pytest.raises(SystemExit) as e:
        ab_learn.main(["variants=old,fast"])
    assert e.value.code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fast" in err[0] and "allowed" in err[0]
