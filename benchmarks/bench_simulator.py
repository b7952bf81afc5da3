#!/usr/bin/env python3
"""
Benchmark: simulated seconds per wall second of the PD+ closed loop (issue: foundation).

Compares, in one run on this machine:
  * flexbalance's sampled simulator, one plant and 11 plant variants at once (vectorised);
  * scipy.integrate.solve_ivp integrating the same nonlinear plant sample by sample (RK45,
    rtol 1e-8) with the same PD+ scheme object between samples;
  * python-control's input_output_response on the continuous nonlinear plant closed with a
    continuous PD+ (python-control cannot mix a discrete controller with a continuous plant;
    this is the same physical loop without the ZOH).
Figures are ratios measured in this run (the machine is shared and noisy).

Goals: ≥ 100× real time for one variant; per-variant cost ≥ 4× lower with 11 variants.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def ours(n_variants, duration):
    from flexbalance.model import nominal_parameters
    from flexbalance.schemes import make_scheme
    from flexbalance.simulation import simulate, step_scenario

    p = nominal_parameters()
    sc = step_scenario(observe=duration - 1.0)
    params = (
        p
        if n_variants == 1
        else [p.replace(length=p.length * (0.8 + 0.4 * i / 10)) for i in range(n_variants)]
    )
    res = simulate(params, make_scheme('pd_plus', p), sc, seed=0)
    return sc.n_samples * p.sample_period / res.wall_time


def solve_ivp_loop(duration):
    from flexbalance.model import ContinuousPlant, ImuErrorModel, nominal_parameters
    from flexbalance.schemes import make_scheme
    from scipy.integrate import solve_ivp

    p = nominal_parameters()
    cp = ContinuousPlant(p)
    imu = ImuErrorModel(p.imu, seed=0)
    scheme = make_scheme('pd_plus', p)
    x = np.zeros(9)
    n = int(duration / p.sample_period)
    ref = np.array([np.radians(1.0), 0.0])
    scheme.reset(imu.measure(cp.outputs(x)))
    start = time.perf_counter()
    for _ in range(n):
        y = imu.measure(cp.outputs(x))
        u = scheme.step(y, ref)
        sol = solve_ivp(
            lambda t, s: cp.derivatives(s, u, 0.0),
            (0.0, p.sample_period),
            x,
            rtol=1e-8,
            atol=1e-10,
        )
        x = sol.y[:, -1]
    return n * p.sample_period / (time.perf_counter() - start)


def python_control_loop(duration):
    import control
    from flexbalance.model import ContinuousPlant, nominal_parameters
    from flexbalance.schemes.pd_plus import PdPlusParameters

    p = nominal_parameters()
    cp = ContinuousPlant(p)
    gains = PdPlusParameters()
    plant = control.nlsys(
        lambda t, x, u, params: cp.derivatives(x, u[0], 0.0),
        lambda t, x, u, params: cp.outputs(x, u[0], 0.0),
        inputs=['u'],
        outputs=['phi_m', 'dphi_m', 'a_m'],
        states=9,
        name='plant',
    )

    def pd(t, x, u, params):
        phi_m, dphi_m, _, phi_des = u
        return [
            gains.k_p * (phi_des - phi_m)
            - gains.k_d * dphi_m
            - p.gravity_torque_gain * np.sin(phi_m)
        ]

    ctrl = control.nlsys(
        None, pd, inputs=['phi_m', 'dphi_m', 'a_m', 'phi_des'], outputs=['u'], name='pd_plus'
    )
    loop = control.interconnect(
        [plant, ctrl], inplist=['pd_plus.phi_des'], outlist=['plant.phi_m']
    )
    t = np.arange(0.0, duration, p.sample_period)
    r = np.full_like(t, np.radians(1.0))
    start = time.perf_counter()
    control.input_output_response(loop, t, r, np.zeros(9))
    return duration / (time.perf_counter() - start)


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        '--duration', type=float, default=6.0, help='simulated seconds for our simulator'
    )
    ap.add_argument(
        '--peer-duration', type=float, default=0.5, help='simulated seconds for the peers'
    )
    args = ap.parse_args(argv)
    single = ours(1, args.duration)
    batch = ours(11, args.duration)
    ivp = solve_ivp_loop(args.peer_duration)
    pc = python_control_loop(args.peer_duration)
    rows = [
        ('flexbalance, 1 variant', single, single),
        ('flexbalance, 11 variants (per variant)', batch * 11, batch * 11),
        ('scipy solve_ivp per sample (RK45)', ivp, ivp),
        ('python-control input_output_response', pc, pc),
    ]
    print(f'{"closed loop (PD+ nominal, step)":42s} {"sim s / wall s":>15s} {"vs solve_ivp":>13s}')
    for name, rt, _ in rows:
        print(f'{name:42s} {rt:15.1f} {rt / ivp:12.1f}x')
    print()
    print(
        f'11 variants at once: {batch:.1f}x real time for all, per-variant cost '
        f'{batch * 11 / single:.2f}x lower than one variant alone (goal ≥ 4x)'
    )
    print(f'one variant: {single:.1f}x real time (goal ≥ 100x)')


if __name__ == '__main__':
    main()
