"""benchmarks/inductor_ab.py: the variant differs from base only by the options it names."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import inductor_ab  # noqa: E402
from profile_update import parse_setting  # noqa: E402

import cprl.fused as fused  # noqa: E402


def test_settings_are_typed_and_a_setting_without_a_value_is_refused():
    assert parse_setting("cpp_wrapper=false") == ("cpp_wrapper", False)
    assert parse_setting("compile_threads=4") == ("compile_threads", 4)
    assert parse_setting("a.b=x") == ("a.b", "x")
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        parse_setting("cpp_wrapper")


def test_only_the_variant_is_built_with_the_overrides_and_base_is_left_as_it_was():
    base_options = fused.inductor_options
    base = inductor_ab.make("sac", "base", {"cpp_wrapper": False}, threads=1)
    variant = inductor_ab.make("sac", "variant", {"cpp_wrapper": False}, threads=1)
    assert base.fused.inductor_options == {"cpp_wrapper": True}
    assert variant.fused.inductor_options == {"cpp_wrapper": False}
    assert fused.inductor_options is base_options


@pytest.mark.parametrize("argv, field", [
    (["--set", "cpp_wrapper"], "--set"),
    ([], "--set"),
    (["--set", "cpp_wrapper=false", "--blocks", "0"], "--blocks"),
    (["--set", "cpp_wrapper=false", "--cold-pairs", "-1"], "--cold-pairs"),
])
def test_bad_arguments_are_refused_by_name_and_nothing_is_written(argv, field, capsys,
                                                                  tmp_path):
    out = tmp_path / "ab.json"
    with pytest.raises(SystemExit) as exit_info:
        inductor_ab.main([*argv, "--json", str(out)])
    assert exit_info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"error: {field}" in last
    assert not out.exists()
