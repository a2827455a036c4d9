"""The paper's two cases as arrays (the same geometry as scenarios/*.toml)."""

import numpy as np

from fcfca_uav.core import FormationParams

SIX_SLOTS = np.array([[0, -1000], [0, 0], [0, 1000], [-1000, -1000], [-1000, 0], [-1000, 1000]], float)


def six_missile(lateral_only=True, corridor=True):
    p = FormationParams(sigma_m=(176.8,) * 6, k_c=1.0, d_s_m=650.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                        lateral_only=lateral_only, corridor_m=3000.0 if corridor else None,
                        corridor_center_m=(-500.0, 0.0))
    tgt = SIX_SLOTS.copy()
    tgt[[1, 4]] = tgt[[4, 1]]        # v2 and v5 exchange slots (indices 1 and 4)
    return p, SIX_SLOTS.copy(), tgt


def outfield(lateral_only=True):
    p = FormationParams(sigma_m=(5.0, 5.0), k_c=1.0, d_s_m=26.0, mu_m=60.0, t_c_s=0.02, k_qp=0.4,
                        lateral_only=lateral_only)
    return p, np.array([[0.0, 0.0], [-60.0, 0.0]]), np.array([[0.0, 0.0], [100.0, 0.0]])
