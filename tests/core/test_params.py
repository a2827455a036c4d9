import math

import numpy as np
import pytest

from fcfca_uav.core import FormationParams, ParameterError


def make(**kw):
    base = dict(sigma_m=(176.8,) * 6, k_c=1.0, d_s_m=650.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7)
    base.update(kw)
    return FormationParams(**base)


def test_paper_parameters_give_sigma_ij_250_and_m_089():
    p = make()
    assert p.sigma_ij_m[1, 4] == pytest.approx(250.0, abs=0.05)   # eq. (1): 176.8·√2
    assert p.m == pytest.approx(0.886)                               # eq. (13)
    assert p.formed_radius_m[0, 1] == pytest.approx(250.0, abs=0.05)


@pytest.mark.parametrize("t_c, k_qp", [(0.02, 50.0), (0.02, 100.0), (1.0, 1.0)])
def test_m_outside_open_unit_interval_is_refused_naming_k_qp(t_c, k_qp):
    with pytest.raises(ParameterError) as ei:
        make(t_c_s=t_c, k_qp=k_qp)
    assert ei.value.key == "k_qp"
    assert "(0, 1)" in str(ei.value)


def test_design_condition_mu_minus_kc_sigma_above_ds_is_enforced():
    with pytest.raises(ParameterError) as ei:
        make(mu_m=900.0)   # 900 − 250 = 650 ≤ 650
    assert ei.value.key == "mu_m"
    assert "pair (0, 1)" in str(ei.value)
    make(mu_m=900.1)


def test_per_pair_safe_distance_must_be_symmetric():
    ds = np.full((2, 2), 26.0)
    ds[0, 1] = 20.0
    with pytest.raises(ParameterError, match="symmetric"):
        FormationParams(sigma_m=(5, 5), k_c=1, d_s_m=tuple(map(tuple, ds)), mu_m=60, t_c_s=0.02, k_qp=0.4)


@pytest.mark.parametrize("key, value", [("k_c", -1.0), ("mu_m", math.nan), ("t_c_s", 0.0), ("d_s_m", -5.0)])
def test_bad_scalars_name_their_key(key, value):
    with pytest.raises(ParameterError) as ei:
        make(**{key: value})
    assert ei.value.key == key


def test_negative_sigma_names_the_vehicle():
    with pytest.raises(ParameterError) as ei:
        make(sigma_m=(1.0, -2.0, 1, 1, 1, 1))
    assert ei.value.key == "vehicle[1].sigma_m"


def test_targets_too_close_for_formed_pairs_are_refused_naming_the_vehicle():
    p = make()
    c = np.array([[0, -1000], [0, 0], [0, 800], [-1000, -1000], [-1000, 0], [-1000, 1000]], float)
    with pytest.raises(ParameterError) as ei:
        p.check_targets(c)   # 800 m − 250 m = 550 m ≤ 650 m
    assert "vehicles 1 and 2" in str(ei.value)
