"""The paper's outfield parameters as a formation file's ``[params]`` table, for the
tests that write a companion or ground-station configuration of their own (d_s 26 m,
sigma 5 m, k_c 1, mu 60 m, t_c 0.02 s, k_qp 0.4 /s, lateral only: Section IV.B and
scenarios/formations/outfield_swap.toml)."""

PAPER_PARAMS_TOML = """\
[params]
sigma_m = 5.0
k_c = 1.0
d_s_m = 26.0
mu_m = 60.0
t_c_s = 0.02
k_qp = 0.4
lateral_only = true
"""
