"""``python -m flatctl.studies.variants``: the changes a variant makes to a scenario's tables, and
one short run whose unchanged variant scores as ``flatctl tune``'s objective of the same runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.errors import ConfigurationError
from flatctl.studies.variants import apply_changes, main, parse_change, score_variant

numbers = st.floats(-1e3, 1e3, allow_nan=False)


@given(value=numbers, factor=st.floats(0.01, 100.0), values=st.lists(numbers, max_size=4))
def test_a_scale_multiplies_and_a_set_replaces_without_touching_the_input(
    value: float, factor: float, values: list[float]
) -> None:
    tables = {"output_layer": {"c0": value, "poles": values, "reach": 0.1}, "system": {"n": 1}}
    before = json.dumps(tables)
    out = apply_changes(
        tables,
        sets=[("output_layer", "anti_windup", True), ("output_layer", "reach", None)],
        scales=[("output_layer", "c0", factor), ("output_layer", "poles", factor)],
    )
    assert json.dumps(tables) == before  # a copy
    assert out["output_layer"]["c0"] == pytest.approx(value * factor)
    assert out["output_layer"]["poles"] == pytest.approx([v * factor for v in values])
    assert out["output_layer"]["anti_windup"] is True and "reach" not in out["output_layer"]
    assert out["system"] == tables["system"]


def test_changes_are_read_as_toml_and_bad_ones_refused() -> None:
    assert parse_change("output_layer.law=\"anticipating\"") == (
        "output_layer", "law", "anticipating"
    )  # fmt: skip
    assert parse_change("input_layer.gain=7.5") == ("input_layer", "gain", 7.5)
    assert parse_change("output_layer.poles=[-3, -3]") == ("output_layer", "poles", [-3, -3])
    assert parse_change("output_layer.reach=none") == ("output_layer", "reach", None)
    for bad in ("gain=2", "output_layer.gain", "output_layer.law=anticipating"):
        with pytest.raises(ConfigurationError, match="variants"):
            parse_change(bad)
    with pytest.raises(ConfigurationError, match="number"):
        parse_change("output_layer.c0=true", scale=True)
    with pytest.raises(ConfigurationError, match="no 'c9'"):
        apply_changes({"output_layer": {}}, scales=[("output_layer", "c9", 2.0)])


def test_a_short_variant_run_counts_failures_and_ratios(tmp_path: Path, capsys) -> None:
    text = fc.bundled_scenario("double_integrator").read_text()
    path = tmp_path / "short.toml"
    path.write_text(re.sub(r"(?m)^t_final\s*=.*$", "t_final = 0.5", text))
    cache = tmp_path / "nmpc.json"
    base = score_variant(path, [(7, 2)], cache=cache)
    assert cache.is_file()
    seed = base["seeds"]["7"]
    assert len(seed["ratios"]) == 2 and all(r is not None and r > 0 for r in seed["ratios"])
    assert base["pooled"]["median"] == pytest.approx(seed["median"])
    # a barrier this soft and target this slow still runs; the cached NMPC records are reused
    main([str(path), "--draws", "7:2", "--cache", str(cache), "--scale", "output_layer.c0=0.5"])
    printed = capsys.readouterr().out
    assert "seed 7: lost" in printed and "pooled:" in printed
    # the NMPC's records taken from a family record instead give the same scores
    stored = json.loads(cache.read_text())
    per_draw = [{"seed": 7, "index": int(k.split(":")[2]), "nmpc": v} for k, v in stored.items()]
    family = tmp_path / "family.json"
    family.write_text(json.dumps({"per_draw": per_draw}))
    again = score_variant(path, [(7, 2)], cache=tmp_path / "unused.json", nmpc_from=family)
    assert again["seeds"]["7"]["ratios"] == seed["ratios"]
    assert not (tmp_path / "unused.json").exists()
    with pytest.raises(ConfigurationError, match="no NMPC record of draws"):
        score_variant(path, [(7, 3)], cache=cache, nmpc_from=family)
