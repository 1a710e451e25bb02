"""lab/_seeds.py: the lab scripts' seed lists and their rule (reported 0-4, development >= 50)."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import pytest

LAB = Path(__file__).resolve().parents[1] / "lab"


def _load():
    spec = importlib.util.spec_from_file_location("lab_seeds", LAB / "_seeds.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


S = _load()


def test_the_rule_is_reported_0_to_4_and_development_from_50():
    assert list(S.REPORTED) == [0, 1, 2, 3, 4]
    assert S.DEVELOPMENT_MIN == 50


@pytest.mark.parametrize(
    ("text", "seeds"),
    [
        ("50", [50]),
        ("50,51", [50, 51]),
        ("50-54", [50, 51, 52, 53, 54]),
        ("50-52,60", [50, 51, 52, 60]),
        (" 52 , 50 ", [52, 50]),  # the order given, spaces ignored
        ("7-7", [7]),
        ("0,1,2", [0, 1, 2]),  # parsing applies no rule
    ],
)
def test_parse_seeds_reads_lists_and_ranges(text, seeds):
    assert S.parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["", "50,", "x", "50-", "-3", "54-50", "50-52-54", "5.0"])
def test_parse_seeds_refuses_what_is_not_a_seed_list_naming_what_it_expected(text):
    with pytest.raises(ValueError, match=r"expected seeds as N, .* or a range LO-HI"):
        S.parse_seeds(text)


def test_check_development_returns_development_seeds_as_a_list():
    assert S.check_development(range(50, 53)) == [50, 51, 52]
    assert S.check_development([]) == []


@pytest.mark.parametrize("seeds", [[0], [50, 4], [49], [3, 51, 10]])
def test_check_development_refuses_any_seed_below_50_naming_them(seeds):
    refused = [s for s in seeds if s < 50]
    with pytest.raises(ValueError, match=r"expected development seeds only \(>= 50\)") as info:
        S.check_development(seeds)
    assert ", ".join(map(str, refused)) in str(info.value)
    assert "0-4 are the reported experiments'" in str(info.value)


def test_check_development_with_a_parser_ends_through_parser_error(capsys):
    parser = argparse.ArgumentParser(prog="x_dev.py")
    with pytest.raises(SystemExit) as info:
        S.check_development([2], parser)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "x_dev.py: error: seed 2: expected development seeds only (>= 50)" in err


def _parser(kind):
    parser = argparse.ArgumentParser(prog="x_dev.py")
    parser.add_argument("--seeds", type=kind, default="50-52")
    return parser


def test_the_argparse_types_parse_the_default_and_the_value():
    assert _parser(S.development_seeds).parse_args([]).seeds == [50, 51, 52]
    assert _parser(S.development_seeds).parse_args(["--seeds", "60,61"]).seeds == [60, 61]
    assert _parser(S.seed_list).parse_args(["--seeds", "0-4"]).seeds == [0, 1, 2, 3, 4]
    one = argparse.ArgumentParser()
    one.add_argument("--seed", type=S.development_seed, default=50)
    assert one.parse_args([]).seed == 50
    assert one.parse_args(["--seed", "53"]).seed == 53


@pytest.mark.parametrize(
    ("kind", "value", "message"),
    [
        ("development_seeds", "3-4", "seeds 3, 4: expected development seeds only (>= 50)"),
        ("development_seeds", "50,x", "seeds '50,x': expected seeds as N"),
        ("seed_list", "5-2", "seeds '5-2': expected seeds as N"),
        ("development_seed", "4", "seed 4: expected development seeds only (>= 50)"),
        ("development_seed", "50,51", "seed '50,51': expected one integer"),
    ],
)
def test_the_argparse_types_print_the_message_not_invalid_value(kind, value, message, capsys):
    parser = argparse.ArgumentParser(prog="x_dev.py")
    parser.add_argument("--seeds", type=getattr(S, kind))
    with pytest.raises(SystemExit):
        parser.parse_args(["--seeds", value])
    err = capsys.readouterr().err
    assert f"argument --seeds: {message}" in err
    assert "invalid" not in err
