"""
Gains that would make the robot fall are refused (pure: no DDS).

* the check's spectral radius is the closed loop's own (``analysis.closed_loop``, an eigenvalue
  problem without the balancing the check uses), and an unstable verdict is confirmed by the
  linear loop itself diverging from a small initial tilt;
* a stable loop refused for its margin: the disk margin equals ``control.disk_margins`` on the
  loop transfer function built independently;
* every shipped preset and default passes at every IMU rate the nodes design for;
* every gain a scheme declares has a finite bound.
"""

from dataclasses import fields
import math

import control
from flexbalance.analysis.closed_loop import closed_loop, discrete_plant
from flexbalance.errors import SchemeParameterError
from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes.registry import make_scheme, scheme_class, scheme_names
from flexbalance.tuning.stability import (
    check_stable_with_margin,
    MIN_DISK_MARGIN,
    stability_margins,
)
import numpy as np
import pytest

PLANT = PlantParameters()


@pytest.mark.parametrize('k_p', [3.0e4, 1.0e5])
def test_a_destabilising_gain_is_refused_with_the_spectral_radius(k_p):
    scheme = make_scheme('pd_plus', PLANT, overrides={'k_p': k_p})
    cl = closed_loop(scheme)
    assert stability_margins(scheme).spectral_radius == pytest.approx(cl.spectral_radius, rel=1e-9)
    # the loop itself: a 0.01 rad tilt grows instead of decaying
    z = np.zeros(cl.A.shape[0])
    z[1] = 0.01
    for _ in range(20000):  # 20 s at 1 kHz
        z = cl.A @ z
    assert abs(z[1]) > 1.0
    with pytest.raises(SchemeParameterError) as err:
        check_stable_with_margin(scheme)
    text = str(err.value)
    assert text.startswith('pd_plus: refused') and 'spectral radius' in text
    assert f'{cl.spectral_radius:.6g}' in text


def test_a_stable_loop_without_margin_is_refused_with_the_disk_margin():
    scheme = make_scheme('pd_plus', PLANT, overrides={'k_p': 600.0, 'k_d': 50.0})
    assert closed_loop(scheme).is_stable
    Ad, bu, _, Cp, _ = discrete_plant(PLANT)
    A_l, B_l, C_l, D_l = scheme.linear_form()
    plant_ss = control.ss(Ad, bu[:, None], Cp, np.zeros((3, 1)), PLANT.sample_period)
    ctrl_ss = control.ss(A_l, B_l[:, :3], C_l[None, :], D_l[None, :3], PLANT.sample_period)
    omega = 2 * np.pi * np.geomspace(0.01, 490.0, 6000)
    alpha, _, _ = control.disk_margins(-ctrl_ss * plant_ss, omega, skew=0.0)
    margins = stability_margins(scheme)
    assert margins.disk_margin == pytest.approx(alpha, rel=5e-3)
    assert alpha < MIN_DISK_MARGIN
    with pytest.raises(SchemeParameterError, match='disk margin'):
        check_stable_with_margin(scheme)


@pytest.mark.parametrize('rate_hz', [1000.0, 200.0])
def test_every_shipped_preset_passes(rate_hz):
    plant = PLANT.replace(sample_period=1.0 / rate_hz)
    for name in scheme_names():
        cls = scheme_class(name)
        for preset in cls.presets:
            margins = check_stable_with_margin(cls(plant, cls.preset_parameters(preset)))
            assert margins.spectral_radius < 1.0 and margins.disk_margin >= MIN_DISK_MARGIN


def test_gains_so_large_that_the_loop_overflows_are_refused_not_raised():
    cls = scheme_class('pd_plus')
    scheme = cls(PLANT, cls.Parameters())
    object.__setattr__(scheme, 'linear_form', lambda: tuple(
        m * 1e300 if m.size else m for m in cls(PLANT, cls.Parameters()).linear_form()
    ))
    margins = stability_margins(scheme)
    assert not margins.spectral_radius < 1.0 and math.isnan(margins.disk_margin)
    assert 'unstable' in margins.refusal()


def _is_gain(f):
    """Tell a feedback gain or design weight: tuned, or a torque per signal (N·m/…)."""
    unit = f.metadata.get('unit', '')
    return f.metadata.get('tunable') or unit.startswith('N·m') or 'weight' in f.name


@pytest.mark.parametrize('name', scheme_names())
def test_every_gain_has_a_finite_bound(name):
    for f in fields(scheme_class(name).Parameters):
        if not _is_gain(f) or f.metadata.get('unit') == 'rad/s':
            continue  # filter frequencies: bounded by the Nyquist frequency at design
        maximum = f.metadata.get('max')
        assert maximum is not None and math.isfinite(maximum), f'{name}.{f.name}'
        with pytest.raises(SchemeParameterError, match=f.name):
            bad = 2 * maximum
            default = f.default
            value = tuple(bad for _ in default) if isinstance(default, tuple) else bad
            scheme_class(name).Parameters().replace(**{f.name: value})
