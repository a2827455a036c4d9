"""Fuzz the formation-file loader: any text either loads or raises ParameterError.

Bounded (hypothesis example counts and a deadline, see fuzzkit.fuzz_settings) so it
runs in the quick suite; ``FCFCA_FUZZ_EXAMPLES`` raises the count for long runs.
"""

from hypothesis import given, strategies as st

from fcfca_uav.core.formation_file import Formation, parse_formation

from fuzzkit import fuzz_settings, load_or_named_error, shipped, toml_mutants

GOOD = shipped("formations/[!c]*.toml")          # the core formation files (not companion_*)


def check(out: Formation) -> None:
    assert isinstance(out, Formation)
    assert out.positions_m.shape == out.targets_m.shape == (len(out.ids), 2)


def load(text: str) -> None:
    load_or_named_error(parse_formation, text, check)


@fuzz_settings(300)
@given(st.text(max_size=400))
def test_arbitrary_text_never_crashes_the_loader(text):
    load(text)


@fuzz_settings(300)
@given(st.sampled_from(GOOD), st.integers(0, 10_000), st.integers(1, 8), st.binary(min_size=1, max_size=8))
def test_mutated_good_files_load_or_fail_with_a_named_key(good, where, length, junk):
    i = where % len(good)
    text = good[:i] + junk.decode("latin-1") + good[i + length:]
    load(text)


values = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                   st.booleans(), st.text(max_size=5), st.lists(st.floats(-1e4, 1e4), max_size=3))


@fuzz_settings(300)
@given(st.sampled_from(GOOD), st.sampled_from(["sigma_m", "k_c", "d_s_m", "mu_m", "t_c_s", "k_qp",
                                               "heading_deg", "corridor_width_m", "lateral_only",
                                               "position_m", "target_m", "id"]), values)
def test_any_value_for_any_key_loads_or_names_the_key(good, key, value):
    rendered = repr(value).replace("True", "true").replace("False", "false").replace("'", '"')
    lines = good.splitlines()
    for n, ln in enumerate(lines):
        if ln.strip().startswith(f"{key} ="):
            lines[n] = f"{key} = {rendered}"
            break
    load("\n".join(lines))


@fuzz_settings(150)
@given(toml_mutants(GOOD))
def test_structurally_mutated_files_load_or_name_the_key(text):
    load(text)
