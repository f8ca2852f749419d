"""The one command-line dialect (gtajax/cli.py): ``key=value`` typed by a command's key
dataclass, lists as ``a,b`` (brackets optional), literal values, one-line errors. No JAX."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from gtajax.cli import UserError, check_value, keys_help, option, parse_args, parse_kv, parse_value, run_cli

ROOT = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class Keys:
    """A command's keys, as every gtajax command declares them."""

    name: str = option("x", "a text, taken literally")
    steps: int = option(10, "an integer")
    lr: float = option(1e-3, "a number")
    fast: bool = option(False, "a switch")
    kitchens: list[str] = option([], "names")
    sizes: list[int] = option([16, 32], "integers")


@pytest.mark.parametrize("raw, typ, want", [
    ("1e6", int, 1_000_000), ("-3", int, -3), ("2.5e-4", float, 2.5e-4), ("inf", float, float("inf")),
    ("true", bool, True), ("No", bool, False), ("1", bool, True), ("007", str, "007"), ("${HOME}", str, "${HOME}"),
    ("a,b", list[str], ["a", "b"]), ("[a, 'b c']", list[str], ["a", "b c"]), ("[]", list[str], []),
    ("", list[str], []), ("[64,64]", list[int], [64, 64]), ("1e3,2", list[int], [1000, 2]),
])
def test_values_by_type(raw, typ, want):
    assert parse_value("k", raw, typ) == want


@pytest.mark.parametrize("raw, typ, says", [
    ("1.5", int, "not an integer"), ("1e400", float, "not a number"), ("ten", int, "not an integer"),
    ("maybe", bool, "not a boolean"), ("[a,b", list[str], "unbalanced"), ("a]", list[str], "unbalanced"),
    ("1,x", list[int], "not an integer"),
])
def test_bad_values_name_the_key_and_what_is_allowed(raw, typ, says):
    with pytest.raises(UserError, match=says) as e:
        parse_value("steps", raw, typ)
    assert f"steps={raw!r}" in str(e.value)


def test_arguments_against_a_dataclass_spec():
    got = parse_args(["steps=1e3", "kitchens=kitchen_06,kitchen_01", "fast=yes"], Keys)
    assert got == {"steps": 1000, "kitchens": ["kitchen_06", "kitchen_01"], "fast": True}
    full = parse_kv(["lr=0.5"], Keys)
    assert full["lr"] == 0.5 and full["sizes"] == [16, 32] and full["name"] == "x"
    with pytest.raises(UserError, match="unknown key 'nope'; allowed: name, steps"):
        parse_args(["nope=1"], Keys)
    with pytest.raises(UserError, match="expected key=value"):
        parse_args(["steps"], Keys)
    with pytest.raises(UserError, match="old is no longer a key .gone."):
        parse_args(["old=1"], Keys, refuse={"old": "gone"})


def test_a_dict_of_defaults_is_a_spec_too():
    assert parse_kv(["n=3", "l=p,q"], {"n": 0, "l": ["a"], "s": ""}) == {"n": 3, "l": ["p", "q"], "s": ""}


def test_list_defaults_are_not_shared():
    a, b = Keys(), Keys()
    a.kitchens.append("k")
    assert b.kitchens == [] and Keys().sizes == [16, 32]


def test_values_read_from_a_file_are_checked():
    assert check_value("lr", 1, float) == 1.0 and isinstance(check_value("lr", 1, float), float)
    assert check_value("steps", 2.0e3, int) == 2000
    assert check_value("kitchens", ("a", "b"), list[str]) == ["a", "b"]
    for v, t in ((True, int), ("3", int), (1.5, int), ("a", list[str]), ([1], list[str])):
        with pytest.raises(UserError, match="bad value"):
            check_value("k", v, t, " in config.yaml")


def test_help_is_the_key_table():
    text = keys_help(Keys)
    for k, t in (("name", "str"), ("steps", "int"), ("kitchens", "list[str]"), ("sizes", "list[int]")):
        assert any(line.split()[:2] == [k, t] for line in text.splitlines()), (k, text)
    assert "default '16,32'" in text and "a switch" in text


def test_run_cli_help_errors_and_exit_codes(capsys):
    seen = {}
    assert run_cli("the doc", Keys, ["steps=3"], lambda a: seen.update(a)) == 0 and seen["steps"] == 3
    assert run_cli("the doc", Keys, ["--help"], lambda a: 1 / 0) == 0
    assert capsys.readouterr().out.startswith("the doc\n\nkeys (key=value; lists as a,b):")
    with pytest.raises(SystemExit) as e:
        run_cli("the doc", Keys, ["steps=x"], lambda a: 0)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: bad value steps='x': not an integer"]


def test_help_into_a_closed_pipe_is_no_error():
    """``--help | head -1``: the reader leaves early; no traceback, exit 0."""
    for cmd in ("gtajax.train", "gtajax.evaluate"):
        p = subprocess.Popen([sys.executable, "-m", cmd, "--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             cwd=ROOT)
        p.stdout.readline()
        p.stdout.close()  # as head does
        err = p.stderr.read().decode()
        assert p.wait(timeout=60) == 0 and "Traceback" not in err and "BrokenPipe" not in err, (cmd, err)


def test_one_bare_argument_is_the_positional_key(capsys):
    seen = {}
    assert run_cli("doc", Keys, ["k06", "steps=2"], lambda a: seen.update(a), positional="name") == 0
    assert seen["name"] == "k06" and seen["steps"] == 2
    for argv, pos in ((["a", "b"], "name"), (["k06"], "")):
        with pytest.raises(SystemExit):
            run_cli("doc", Keys, argv, lambda a: 0, positional=pos)
        assert "expected key=value" in capsys.readouterr().err
