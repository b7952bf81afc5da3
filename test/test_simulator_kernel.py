"""
The compiled sample loop against the Python reference loop: the same trajectory for a seed.

Second method: the reference path (``engine='reference'``), the per-sample Python objects of the
plant, the IMU model and the scheme engine, run on the same inputs and seed.
"""

import copy
import pickle

from flexbalance.analysis.robustness import plant_variants
from flexbalance.analysis.signals import (
    disturbance_sweep_scenario,
    reference_sweep_scenario,
    walking_scenario,
)
from flexbalance.errors import NonFiniteInputError
from flexbalance.model import nominal_parameters
from flexbalance.schemes import make_scheme
from flexbalance.schemes.registry import BUILTIN_SCHEMES
from flexbalance.simulation import compiled, impulse_scenario, simulate, step_scenario
import numpy as np
import pytest

P = nominal_parameters()
SCHEMES = [cls.name for cls in BUILTIN_SCHEMES]
FIXED = [cls.name for cls in BUILTIN_SCHEMES if not getattr(cls, 'adapts_online', False)]
KINDS = ['step', 'impulse', 'reference_sweep', 'disturbance_sweep', 'walking']
WINDOW = 1500  # samples of a sweep or of the walking scenario compared (1.5 s)
RELATIVE = 1e-9  # of each signal's largest magnitude


def _window(scenario, start):
    """Return the signals of ``WINDOW`` samples of ``scenario`` from ``start`` (s)."""
    k = int(round(start / scenario.dt))
    return {
        'n_samples': WINDOW,
        'reference': scenario.reference[k: k + WINDOW],
        'disturbance': scenario.disturbance[k: k + WINDOW],
    }


def _signals(kind):
    """Return ``(plants, simulate keyword arguments)`` of one scenario kind."""
    if kind == 'step':
        return P, {'scenario': step_scenario(observe=1.0)}
    if kind == 'impulse':
        return P, {'scenario': impulse_scenario(observe=1.0)}
    if kind == 'reference_sweep':
        return P, _window(reference_sweep_scenario(), 20.0)
    if kind == 'disturbance_sweep':  # the report's batch: the nominal plant and ten variants
        return list(plant_variants(P).values()), _window(disturbance_sweep_scenario(), 20.0)
    return P, _window(walking_scenario(seed=4), 3.0)


def assert_same_trajectory(a, b):
    """Every recorded signal of ``a`` within ``RELATIVE`` of ``b``'s largest magnitude."""
    for name in ('x', 'y_ideal', 'y', 'u'):
        got, want = getattr(a, name), getattr(b, name)
        assert got.shape == want.shape, name
        scale = np.max(np.abs(want), axis=0)
        assert np.all(np.abs(got - want) <= RELATIVE * scale + 1e-300), name
    assert a.scheme_names == b.scheme_names


# the adaptive schemes' runs that reach their analysis and retuning: the tests below
@pytest.mark.parametrize('name, kind', [(n, k) for n in FIXED for k in KINDS] + [
    (n, 'step') for n in SCHEMES if n not in FIXED
])
def test_compiled_loop_gives_the_reference_trajectory(name, kind):
    plants, signals = _signals(kind)
    runs = [
        simulate(plants, make_scheme(name, P), seed=7, engine=engine, **signals)
        for engine in ('compiled', 'reference')
    ]
    assert np.all(np.isfinite(runs[1].x))
    assert_same_trajectory(*runs)


def test_a_long_noisy_batch_stays_on_the_reference_trajectory():
    """
    The report's longest run: the 42.5 s disturbance sweep on eleven plants, quantised IMU.

    A quantiser amplifies a last-bit difference to a whole interval; the compiled loop forms the
    sums as the reference does, so even this run gives the same trajectory.
    """
    plants = list(plant_variants(P).values())
    sweep = disturbance_sweep_scenario()
    runs = [
        simulate(plants, make_scheme('pd_plus', P), sweep, seed=3, engine=engine)
        for engine in ('compiled', 'reference')
    ]
    assert_same_trajectory(*runs)


@pytest.mark.parametrize('copy_scheme', [
    copy.deepcopy, lambda scheme: pickle.loads(pickle.dumps(scheme))
], ids=['deepcopy', 'pickle'])
def test_a_copied_scheme_runs_the_compiled_loop_s_sums(copy_scheme):
    """The report runs copies (and pickles them to its workers); they sum as the original."""
    plants = list(plant_variants(P).values())[:3]
    for plant in (P, plants):
        runs = [
            simulate(plant, copy_scheme(make_scheme('pd_resonant', P)), n_samples=300, seed=1,
                     disturbance=np.full(300, 5.0), engine=engine)
            for engine in ('compiled', 'reference')
        ]
        np.testing.assert_array_equal(runs[0].u, runs[1].u)


def test_every_builtin_scheme_compiles():
    for name in SCHEMES:
        assert compiled.compiles(make_scheme(name, P)), name


def _adapting_runs(plants, n_samples, name='pd_adaptive_notch'):
    """Both engines on white disturbance torque long enough to fit, adopt, retune and ramp."""
    V = len(plants) if isinstance(plants, list) else None
    rng = np.random.default_rng(5)
    d = 2.0 * rng.standard_normal((n_samples,) + ((V,) if V else ()))
    runs, schemes = [], []
    for engine in ('compiled', 'reference'):
        schemes.append(make_scheme(name, P))
        runs.append(simulate(plants, schemes[-1], n_samples=n_samples, disturbance=d, seed=3,
                             engine=engine))
    return runs, schemes


def test_an_adapting_scheme_follows_the_reference_through_its_retunes():
    """
    Run 24 s on a plant 10 % shorter than the design's.

    The estimator's frames, its fits, the retunes to the estimates and the damping's ramp all
    happen inside the run.
    """
    runs, schemes = _adapting_runs(P.replace(length=0.72), 24000)
    assert_same_trajectory(*runs)
    compiled_diagnostics, reference_diagnostics = (s.diagnostics() for s in schemes)
    assert all(reference_diagnostics['confident'])  # the run reached the adapted design
    assert reference_diagnostics['damping_gain'] > 0.0
    np.testing.assert_equal(compiled_diagnostics, reference_diagnostics)
    a, b = schemes
    np.testing.assert_array_equal(a.state, b.state)
    assert a.last_command == b.last_command
    assert a.tracker.revision == b.tracker.revision
    np.testing.assert_array_equal(a.notch_omegas, b.notch_omegas)


def test_an_adapting_batch_runs_one_estimator_per_variant_as_the_reference():
    variants = [P.replace(length=0.72), P, P.replace(length=0.86)]
    runs, schemes = _adapting_runs(variants, 12000, 'pd_adaptive_notch_daf')
    assert_same_trajectory(*runs)
    np.testing.assert_equal(schemes[0].diagnostics(), schemes[1].diagnostics())
    np.testing.assert_array_equal(schemes[0].last_command, schemes[1].last_command)


def test_ideal_sensor_and_an_initial_tilt_agree_with_the_reference():
    sc = step_scenario(observe=1.0)
    runs = [
        simulate(P, make_scheme('kalman_lqr', P), sc, ideal_sensor=True, initial_tilt=0.02,
                 engine=engine)
        for engine in ('compiled', 'reference')
    ]
    assert_same_trajectory(*runs)


def test_switches_and_progress_agree_with_the_reference():
    sc = step_scenario(observe=1.5)
    runs, seen = [], {}
    for engine in ('compiled', 'reference'):
        first = make_scheme('pd_plus', P, 'nominal')
        switches = [(0.8, make_scheme('kalman_lqr', P)), (1.6, make_scheme('pd_notch', P))]
        seen[engine] = []
        runs.append(simulate(P, first, sc, seed=2, switches=switches, engine=engine,
                             progress=seen[engine].append))
    assert [n for _, n in runs[0].scheme_names] == ['pd_plus', 'kalman_lqr', 'pd_notch']
    assert_same_trajectory(*runs)
    assert seen['compiled'] == pytest.approx(seen['reference'])


def test_the_scheme_objects_end_in_the_reference_state():
    sc = step_scenario(observe=0.5)
    variants = [P, P.replace(length=0.72)]
    for plants in (P, variants):
        schemes = [make_scheme('kalman_pd', P) for _ in range(2)]
        for scheme, engine in zip(schemes, ('compiled', 'reference')):
            simulate(plants, scheme, sc, seed=1, engine=engine)
        a, b = schemes
        np.testing.assert_allclose(a.state, b.state, rtol=RELATIVE, atol=1e-12)
        np.testing.assert_allclose(a.last_command, b.last_command, rtol=RELATIVE)
        np.testing.assert_allclose(a._offset, b._offset, rtol=RELATIVE, atol=1e-15)


def test_parameter_candidates_side_by_side_equal_their_single_runs():
    """Noise-free, the batch of candidates (different orders, padded) is each candidate alone."""
    sc = impulse_scenario(observe=1.0)
    candidates = [
        ('pd_plus', 'nominal'), ('pd_plus', 'aggressive'), ('kalman_lqr', None), ('pd_notch', None)
    ]

    def schemes():
        return [make_scheme(name, P, preset) for name, preset in candidates]

    batch = simulate(P, schemes(), sc, ideal_sensor=True)
    assert batch.u.shape == (sc.n_samples, len(candidates))
    for i, scheme in enumerate(schemes()):
        alone = simulate(P, scheme, sc, ideal_sensor=True, engine='reference')
        scale = np.max(np.abs(alone.u))
        assert np.max(np.abs(batch.u[:, i] - alone.u)) <= RELATIVE * scale
    noisy = [simulate(P, schemes(), sc, seed=5, engine=e) for e in ('compiled', 'reference')]
    assert_same_trajectory(*noisy)


@pytest.mark.parametrize('engine', ['compiled', 'reference'])
def test_a_run_needs_a_sample(engine):
    with pytest.raises(ValueError, match='at least one sample'):
        simulate(P, make_scheme('pd_plus', P), n_samples=0, engine=engine)


def test_candidates_must_match_the_plant_variants():
    with pytest.raises(ValueError, match='2 schemes for 3 plant variants'):
        simulate([P] * 3, [make_scheme('pd_plus', P)] * 2, n_samples=10)


@pytest.mark.parametrize('engine', ['compiled', 'reference'])
def test_a_non_finite_input_is_refused_on_both_paths(engine):
    disturbance = np.zeros(200)
    disturbance[120:] = np.nan  # the ideal sensor passes it on to the scheme
    for plants in (P, [P, P]):
        for name in ('pd_plus', 'pd_adaptive_notch'):
            with pytest.raises(NonFiniteInputError, match='non-finite input'):
                simulate(plants, make_scheme(name, P), n_samples=200,
                         disturbance=disturbance, ideal_sensor=True, engine=engine)


def test_an_adapting_scheme_with_its_own_hook_runs_the_reference_loop():
    """A subclass that changes the per-sample hook is not the hook the compiled loop knows."""
    from flexbalance.schemes.pd_adaptive_notch import PdAdaptiveNotch

    class Counting(PdAdaptiveNotch):
        calls = 0

        def _after_step(self, y, u):
            type(self).calls += 1
            super()._after_step(y, u)

    scheme = Counting(P)
    assert not compiled.compiles(scheme)
    simulate(P, scheme, n_samples=50, seed=1)
    assert Counting.calls == 50


def test_a_refused_sample_leaves_the_adapting_scheme_as_the_reference_does():
    disturbance = np.zeros(300)
    disturbance[250:] = np.nan
    schemes = []
    for engine in ('compiled', 'reference'):
        schemes.append(make_scheme('pd_adaptive_notch', P))
        with pytest.raises(NonFiniteInputError):
            simulate(P, schemes[-1], n_samples=300, disturbance=disturbance, ideal_sensor=True,
                     engine=engine)
    a, b = schemes
    np.testing.assert_array_equal(a.compiled_form().z, b.compiled_form().z)
    assert a.last_command == b.last_command
    np.testing.assert_equal(a.diagnostics(), b.diagnostics())


def test_a_switch_to_an_adapting_scheme_and_back_follows_the_reference():
    sc = step_scenario(observe=1.5)
    runs = []
    for engine in ('compiled', 'reference'):
        switches = [(0.7, make_scheme('pd_adaptive_notch', P)), (1.9, make_scheme('pd_notch', P))]
        runs.append(simulate([P, P.replace(length=0.72)], make_scheme('pd_plus', P), sc,
                             seed=4, switches=switches, engine=engine))
    assert [n for _, n in runs[0].scheme_names] == ['pd_plus', 'pd_adaptive_notch', 'pd_notch']
    assert_same_trajectory(*runs)


def test_the_environment_selects_the_reference_path(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError('the compiled loop ran')

    monkeypatch.setattr(compiled, '_Loop', refuse)
    monkeypatch.setenv(compiled.ENGINE_VARIABLE, 'reference')
    simulate(P, make_scheme('pd_plus', P), n_samples=50)
    monkeypatch.setenv(compiled.ENGINE_VARIABLE, 'fast')
    with pytest.raises(ValueError, match='simulator engine'):
        simulate(P, make_scheme('pd_plus', P), n_samples=50)


def test_without_a_writable_cache_directory_the_loop_compiles_uncached(monkeypatch):
    """Numba refuses ``cache=True`` when neither the package nor the user cache is writable."""
    kernel = compiled._kernel()
    real, options = kernel.numba.njit, []

    def njit(*function, **given):
        if function:  # numba's own modules decorate directly
            return real(*function, **given)
        options.append(given)
        if given.get('cache'):
            raise RuntimeError('cannot cache function: no locator available')
        return real(**given)

    def add_one(x):
        return x + 1

    monkeypatch.setattr(kernel.numba, 'njit', njit)
    assert kernel._compile(add_one)(1) == 2
    assert [o.get('cache', False) for o in options] == [True, False]


def test_the_noise_drawn_at_once_is_the_noise_drawn_sample_by_sample():
    from flexbalance.model import ImuErrorModel

    for variants in (None, 4):
        by_sample = ImuErrorModel(P.imu, seed=9, n_variants=variants)
        at_once = ImuErrorModel(P.imu, seed=9, n_variants=variants)
        n = 2 * ImuErrorModel._BLOCK + 17  # across two block boundaries
        first = at_once.noise()  # a block drawn, part-used
        head = at_once.noise_samples(100)  # within that block
        rest = at_once.noise_samples(n - 101)  # its rest, then beyond it
        expected = np.array([by_sample.noise() for _ in range(n)])
        assert np.array_equal(np.concatenate([first[None], head, rest]), expected)
        assert np.array_equal(at_once.noise(), by_sample.noise())  # the streams go on alike
