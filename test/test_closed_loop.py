"""The linear closed loop of a scheme and the plant, against a loop built by hand."""

from flexbalance.analysis.closed_loop import closed_loop_eigenvalues
from flexbalance.model.linear import linear_model, zoh
from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes import make_scheme
import numpy as np

PLANT = PlantParameters()


def test_closed_loop_eigenvalues_of_pd_plus_match_hand_built_loop():
    scheme = make_scheme('pd_plus', PLANT, 'aggressive')
    lm = linear_model(PLANT)
    Ad, Bd = zoh(lm.A, lm.B, PLANT.sample_period)
    k_p, k_d = scheme.params.k_p, scheme.params.k_d
    # u = −(K_P + m g l) φ_m − K_D φ̇_m   (sin linearised)
    gain = np.array([k_p + PLANT.gravity_torque_gain, k_d, 0.0])
    A_cl = Ad - np.outer(Bd[:, 0], gain @ lm.C)
    want = np.sort_complex(np.linalg.eigvals(A_cl))
    got = np.sort_complex(closed_loop_eigenvalues(scheme))
    assert np.allclose(got, want, atol=1e-10)
