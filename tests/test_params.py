import math

import pytest

from furutagen.core.errors import InputError
from furutagen.model.params import (PARAM_NAMES, PRESETS, Params, bar_inertia_about_centre,
                              bar_inertia_about_end, load_params, parse_set, read_toml)


def test_paper_preset_is_table_2():
    p = PRESETS["paper"]
    assert (p.g, p.L0, p.l1, p.L1, p.m1, p.I0, p.I1) == (9.81, 0.201, 0.154985, 0.30997, 0.2866,
                                                          0.0052, 0.0023)
    assert p.I1n == p.I1 and p.I1r == 0 and p.b0 == p.b1 == 0


def test_vector_order_is_param_names():
    p = PRESETS["paper"]
    assert p.vector() == [getattr(p, n) for n in PARAM_NAMES]


def test_eq_37_bar_inertia_matches_table_2_within_rounding():
    # Table 2's I1 = 0.0023 is eq. (37) for the pendulum's mass and length, rounded.
    p = PRESETS["paper"]
    assert float(f"{bar_inertia_about_centre(p.m1, p.L1):.2g}") == p.I1
    assert bar_inertia_about_end(3.0, 2.0) == pytest.approx(4.0)


@pytest.mark.parametrize("name", ["g", "L0", "l1", "L1", "m1", "I0", "I1"])
def test_non_positive_rejected(name):
    with pytest.raises(InputError, match=name):
        PRESETS["paper"].replace(**{name: 0.0})


@pytest.mark.parametrize("name", ["I1n", "I1r", "b0", "b1"])
def test_negative_rejected_zero_allowed(name):
    PRESETS["paper"].replace(**{name: 0.0})
    with pytest.raises(InputError, match=name):
        PRESETS["paper"].replace(**{name: -1e-3})


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected(value):
    with pytest.raises(InputError, match="finite"):
        PRESETS["paper"].replace(m1=value)


def test_com_beyond_pendulum_rejected():
    with pytest.raises(InputError, match="l1"):
        PRESETS["paper"].replace(l1=0.4)


def test_unknown_name_lists_known():
    with pytest.raises(InputError, match="known parameters: g, L0"):
        parse_set(["mass=1"])


def test_set_syntax():
    assert parse_set(["m1=0.3", " b0 = 1e-3 "]) == {"m1": 0.3, "b0": 1e-3}
    with pytest.raises(InputError, match="NAME=VALUE"):
        parse_set(["m1"])
    with pytest.raises(InputError, match="not a number"):
        parse_set(["m1=heavy"])


def test_toml_then_set_last_wins(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[parameters]\nm1 = 0.5\nb0 = 0.01\n")
    p = load_params("paper", f, ["m1=0.4"])
    assert p.m1 == 0.4 and p.b0 == 0.01 and p.L0 == 0.201


@pytest.mark.parametrize("text, message", [
    ("[parameters\nm1 = 1", "malformed TOML"),
    ("[other]\nm1 = 1", "unknown key or table"),
    ("[parameters]\nmass = 1", "unknown parameter 'mass'"),
    ("[parameters]\nm1 = 'heavy'", "must be a number"),
])
def test_bad_toml(tmp_path, text, message):
    f = tmp_path / "p.toml"
    f.write_text(text)
    with pytest.raises(InputError, match=message):
        read_toml(f)


def test_unknown_preset():
    with pytest.raises(InputError, match="known presets: paper"):
        load_params("nope")


def test_params_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        PRESETS["paper"].m1 = 1.0  # type: ignore[misc]


def test_bool_is_not_a_number():
    with pytest.raises(InputError):
        Params(g=True, L0=1, l1=0.5, L1=1, m1=1, I0=1, I1=1)
