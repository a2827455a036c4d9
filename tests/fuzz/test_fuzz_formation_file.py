"""Fuzz the formation-file loader: any text either loads or raises ParameterError.

Bounded (hypothesis example counts) so it runs in the quick suite.
"""

from pathlib import Path

from hypothesis import HealthCheck, given, settings, strategies as st

from fcfca_uav.core import ParameterError
from fcfca_uav.core.formation_file import Formation, parse_formation

ROOT = Path(__file__).resolve().parents[2]
GOOD = [(ROOT / "scenarios" / "formations" / f).read_text() for f in ("outfield_swap.toml", "six_missile_swap.toml")]


def load(text: str) -> None:
    try:
        out = parse_formation(text)
    except ParameterError as exc:
        assert exc.key and exc.reason
        return
    assert isinstance(out, Formation)
    assert out.positions_m.shape == out.targets_m.shape == (len(out.ids), 2)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=400))
def test_arbitrary_text_never_crashes_the_loader(text):
    load(text)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(GOOD), st.integers(0, 10_000), st.integers(1, 8), st.binary(min_size=1, max_size=8))
def test_mutated_good_files_load_or_fail_with_a_named_key(good, where, length, junk):
    i = where % len(good)
    text = good[:i] + junk.decode("latin-1") + good[i + length:]
    load(text)


values = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                   st.booleans(), st.text(max_size=5), st.lists(st.floats(-1e4, 1e4), max_size=3))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(GOOD), st.sampled_from(["sigma_m", "k_c", "d_s_m", "mu_m", "t_c_s", "k_qp",
                                               "heading_deg", "corridor_width_m", "lateral_only",
                                               "position_m", "target_m", "id"]), values)
def test_any_value_for_any_key_loads_or_names_the_key(good, key, value):
    rendered = repr(value).replace("True", "true").replace("False", "false").replace("'", '"')
    rendered = rendered.replace("nan", "nan").replace("inf", "inf")
    lines = good.splitlines()
    for n, ln in enumerate(lines):
        if ln.strip().startswith(f"{key} ="):
            lines[n] = f"{key} = {rendered}"
            break
    load("\n".join(lines))
