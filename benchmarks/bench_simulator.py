#!/usr/bin/env python3
"""
Benchmark: simulated seconds per wall second of the offline closed loop (the simulator).

Compares, in one run on this machine:
  * flexbalance's compiled sample loop and its Python reference loop (``engine='reference'``),
    one plant through the 5 s step scenario, every scheme;
  * the adaptive schemes on a 30 s white disturbance, long enough for their estimator's frames,
    fits and retunes (which stay Python on both engines; the 5 s scenario ends before the
    first frame);
  * the compiled loop on 100 plant variants at once against one plant alone (cost per variant),
    and the reference loop on 11 variants;
  * the first call in a fresh process: loading the on-disk cache, and compiling without one;
  * scipy.integrate.solve_ivp integrating the same nonlinear plant sample by sample (RK45,
    rtol 1e-8) with the same PD+ scheme object between samples;
  * python-control's input_output_response on the continuous nonlinear plant closed with a
    continuous PD+ (python-control cannot mix a discrete controller with a continuous plant;
    this is the same physical loop without the ZOH).
Figures are ratios measured in this run (the machine is shared and noisy); the load is printed.

Goals: one plant, any scheme, ≥ 1000× real time and ≥ 20× the reference loop; 100 variants at
once ≥ 10× cheaper per variant than one plant; the first call in a fresh process ≤ 3 s.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

FIRST_CALL = (
    'import time; from flexbalance.model import nominal_parameters; '
    'from flexbalance.schemes import make_scheme; '
    'from flexbalance.simulation import simulate, step_scenario; '
    'p = nominal_parameters(); s = make_scheme("pd_plus", p); sc = step_scenario(observe=0.1); '
    't = time.perf_counter(); simulate(p, s, sc); print(time.perf_counter() - t)'
)


def sc_duration(observe):
    """Return the simulated seconds of the step scenario observed ``observe`` s after the step."""
    from flexbalance.model import nominal_parameters
    from flexbalance.simulation import step_scenario

    return step_scenario(observe=observe).n_samples * nominal_parameters().sample_period


def ours(n_variants, observe, scheme='pd_plus', engine=None, repeats=3):
    """Return the best simulated seconds per wall second of the loop (all variants together)."""
    from flexbalance.model import nominal_parameters
    from flexbalance.schemes import make_scheme
    from flexbalance.simulation import simulate, step_scenario

    p = nominal_parameters()
    sc = step_scenario(observe=observe)
    params = (
        p
        if n_variants == 1
        else [
            p.replace(length=p.length * (0.8 + 0.4 * i / (n_variants - 1)))
            for i in range(n_variants)
        ]
    )
    best = min(
        simulate(params, make_scheme(scheme, p), sc, seed=0, engine=engine).wall_time
        for _ in range(repeats)
    )
    return sc.n_samples * p.sample_period / best


def first_call(cache_dir=None):
    """Return the first simulate call's wall time (s) in a fresh process."""
    env = dict(os.environ)
    if cache_dir is not None:
        env['NUMBA_CACHE_DIR'] = cache_dir
    out = subprocess.run(
        [sys.executable, '-c', FIRST_CALL], env=env, capture_output=True, text=True, check=True
    )
    return float(out.stdout.split()[-1])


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


def noise_draws(n_variants, observe, repeats=3):
    """Return the best wall time (s) of the IMU noise a run of ``n_variants`` plants draws."""
    from flexbalance.model import ImuErrorModel, nominal_parameters
    from flexbalance.simulation import step_scenario

    p, n = nominal_parameters(), step_scenario(observe=observe).n_samples
    best = np.inf
    for _ in range(repeats):
        imu = ImuErrorModel(p.imu, seed=0, n_variants=None if n_variants == 1 else n_variants)
        start = time.perf_counter()
        imu.noise_samples(n)
        best = min(best, time.perf_counter() - start)
    return best


def load():
    """Return the 1-minute load average (the machine is shared)."""
    return os.getloadavg()[0]


def scheme_rows(observe):
    """Print every scheme's compiled and reference loop, one plant; return the worst ratios."""
    from flexbalance.schemes.registry import BUILTIN_SCHEMES

    print(f'{"one plant, 5 s step":28s} {"compiled x RT":>14s} {"reference x RT":>15s} '
          f'{"ratio":>7s}  load')
    worst_rt, worst_ratio = np.inf, np.inf
    for cls in BUILTIN_SCHEMES:
        fast = ours(1, observe, cls.name)
        slow = ours(1, observe, cls.name, engine='reference')
        print(f'{cls.name:28s} {fast:14.0f} {slow:15.1f} {fast / slow:6.1f}x  {load():.1f}')
        worst_rt, worst_ratio = min(worst_rt, fast), min(worst_ratio, fast / slow)
    return worst_rt, worst_ratio


def adapting(name, duration, engine=None):
    """Return simulated s per wall s of ``name`` adapting on white disturbance torque (2 N·m)."""
    from flexbalance.model import nominal_parameters
    from flexbalance.schemes import make_scheme
    from flexbalance.simulation import simulate

    p = nominal_parameters()
    n = int(round(duration / p.sample_period))
    d = 2.0 * np.random.default_rng(0).standard_normal(n)
    res = simulate(p.replace(length=0.72), make_scheme(name, p), n_samples=n, disturbance=d,
                   seed=0, engine=engine)
    return duration / res.wall_time


def adapting_rows(duration):
    """Print the adaptive schemes through their analysis and retunes, both engines."""
    print(f'{f"adapting, {duration:.0f} s, l = 0.72 m":28s} {"compiled x RT":>14s} '
          f'{"reference x RT":>15s} {"ratio":>7s}  load')
    for name in ('pd_adaptive_notch', 'pd_adaptive_notch_daf'):
        fast, slow = adapting(name, duration), adapting(name, duration, 'reference')
        print(f'{name:28s} {fast:14.0f} {slow:15.1f} {fast / slow:6.1f}x  {load():.1f}')


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        '--observe', type=float, default=4.0,
        help='seconds observed after the step at 1 s (4: the 5 s scenario)',
    )
    ap.add_argument(
        '--adapting-duration', type=float, default=30.0,
        help='simulated seconds of the adaptive schemes adapting',
    )
    ap.add_argument(
        '--peer-duration', type=float, default=0.5, help='simulated seconds for the peers'
    )
    args = ap.parse_args(argv)
    cached = first_call()  # the cache as this checkout has it (compiled by an earlier run)
    with tempfile.TemporaryDirectory() as empty:
        cold = first_call(empty)
    print(f'load average {load():.1f}')
    print(f'first call in a fresh process: {cached:.2f} s from the cache, {cold:.2f} s '
          f'compiling (goal ≤ 3 s)')
    print()
    worst_rt, worst_ratio = scheme_rows(args.observe)
    print()
    adapting_rows(args.adapting_duration)
    print()
    single = ours(1, args.observe)
    batch = ours(100, args.observe)
    ref_single = ours(1, args.observe, engine='reference')
    ref_batch = ours(11, args.observe, engine='reference', repeats=1)
    ivp = solve_ivp_loop(args.peer_duration)
    pc = python_control_loop(args.peer_duration)
    rows = [
        ('compiled, 1 variant', single),
        ('compiled, 100 variants (per variant)', batch * 100),
        ('reference, 1 variant', ref_single),
        ('reference, 11 variants (per variant)', ref_batch * 11),
        ('scipy solve_ivp per sample (RK45)', ivp),
        ('python-control input_output_response', pc),
    ]
    print(f'{"closed loop (PD+, step)":42s} {"sim s / wall s":>15s} {"vs solve_ivp":>13s}'
          f'  load {load():.1f}')
    for name, rt in rows:
        print(f'{name:42s} {rt:15.1f} {rt / ivp:12.1f}x')
    print()
    print(f'one plant, every scheme: ≥ {worst_rt:.0f}x real time (goal ≥ 1000x), '
          f'≥ {worst_ratio:.1f}x the reference loop (goal ≥ 20x)')
    print(f'100 variants at once: per-variant cost {batch * 100 / single:.2f}x lower than one '
          f'plant (goal ≥ 10x); reference, 11 variants: {ref_batch * 11 / ref_single:.2f}x')
    duration = sc_duration(args.observe)
    noise_1, noise_100 = noise_draws(1, args.observe), noise_draws(100, args.observe)
    print(f"of which the IMU noise (the reference's generator calls, the same stream): one plant "
          f'{1e3 * noise_1:.2f} ms of {1e3 * duration / single:.2f} ms, 100 variants '
          f'{1e3 * noise_100:.1f} ms of {1e3 * duration / batch:.1f} ms  load {load():.1f}')


if __name__ == '__main__':
    main()
