"""The comparison report: files, strict JSON with the documented keys, CLI, comparisons."""

import json

from flexbalance import cache
from flexbalance.analysis.performance import EvaluationSettings, versus_baseline
from flexbalance.analysis.requirements import REQUIREMENTS
from flexbalance.analysis.signals import DISTURBANCE_SWEEP, REFERENCE_SWEEP, WalkingSettings
from flexbalance.cli import main
from flexbalance.report.report import build_report, FIGURES, scheme_rows
import pytest

REQUIRED_KEYS = [
    'settling_time_s',
    'overshoot_pct',
    'impulse_max_deg',
    'impulse_min_deg',
    'bandwidth_hz',
    'resonance_peaks_db',
    'resonance_peaks_db_analytic',
    'robust_peaks_db_max',
    'unstable_variants',
    'requirements_met',
]
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(autouse=True)
def own_cache_dir(tmp_path, monkeypatch):
    """Keep the joint robustness of the command line's reports out of the user's cache."""
    monkeypatch.setenv(cache.DIRECTORY_VARIABLE, str(tmp_path / 'cache'))


def _strict_load(path):
    def reject(token):
        raise ValueError(f'non-strict JSON constant {token}')

    return json.loads(path.read_text(), parse_constant=reject)


def _check_output_dir(out, labels):
    assert (out / 'report.md').is_file()
    results = _strict_load(out / 'results.json')
    expected = set(FIGURES.values()) - (
        {FIGURES['bode_grid']} if results['meta']['fast'] else set()
    )
    assert set(results['meta']['figures'].values()) == expected
    for name in expected:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000, name
    assert set(labels) <= set(results['schemes'])
    for label in labels:
        entry = results['schemes'][label]
        for key in REQUIRED_KEYS:
            assert key in entry, (label, key)
        assert len(entry['resonance_peaks_db']) == 3
        assert len(entry['resonance_peaks_db_analytic']) == 3
        assert len(entry['robust_peaks_db_max']) == 3
        assert isinstance(entry['requirements_met'], bool)
        assert isinstance(entry['unstable_variants'], list)
    text = (out / 'report.md').read_text()
    for label in labels:
        assert label in text
    return results, text


@pytest.mark.slow
def test_cli_fast_report_writes_files(tmp_path, capsys):
    out = tmp_path / 'fast'
    rc = main(
        [
            'report',
            '--schemes',
            'pd_plus/aggressive',
            '--fast',
            '--out',
            str(out),
            '--quiet',
            '--workers',
            '1',
        ]
    )
    assert rc == 0
    results, text = _check_output_dir(out, ['pd_plus/aggressive'])
    entry = results['schemes']['pd_plus/aggressive']
    assert results['meta']['fast'] is True and entry['identified'] is False
    # fast mode reports the analytic values in the identified slots
    assert entry['resonance_peaks_db'] == entry['resonance_peaks_db_analytic']
    assert entry['bandwidth_hz'] == entry['bandwidth_hz_analytic']
    # the baseline compared with itself is at least as good everywhere, difference 0
    assert all(
        v['at_least_as_good'] and v['difference'] == 0 for v in entry['versus_baseline'].values()
    )
    assert 'wrote' in capsys.readouterr().out


@pytest.mark.slow
def test_full_report_with_short_sweeps_two_workers(tmp_path):
    """The identification path end to end, in parallel, with short runs to keep it cheap."""
    short = {'duration_s': 6.0, 'f_start_hz': 0.5, 'f_stop_hz': 20.0}
    settings = EvaluationSettings(
        reference_sweep=REFERENCE_SWEEP.replace(**short),
        disturbance_sweep=DISTURBANCE_SWEEP.replace(**short),
        walking=WalkingSettings(duration_s=2.0, settle_s=0.5),
        step_observe_s=3.0,
        impulse_observe_s=3.0,
    )
    out = tmp_path / 'full'
    returned = build_report(
        out, schemes=['pd_plus'], seed=3, progress=False, workers=2, settings=settings
    )
    results, text = _check_output_dir(out, ['pd_plus/nominal', 'pd_plus/aggressive'])
    assert returned['schemes'].keys() == results['schemes'].keys()
    for label, entry in results['schemes'].items():
        assert entry['identified'] is True
        assert set(entry['walking_rmse']) >= {'phi_m_deg', 'dphi_m_deg_s', 'a_m_m_s2'}
        assert len(entry['robust_peaks_db']) == 11
        assert entry['requirements'].keys() == REQUIREMENTS.keys()
    # nominal PD+ is softer than aggressive PD+: slower, larger impulse deflection
    vb = results['schemes']['pd_plus/nominal']['versus_baseline']
    assert not vb['impulse_max_deg']['at_least_as_good']
    assert vb['impulse_max_deg']['difference'] > 0
    assert 'Who wins what' in text and 'Robustness' in text


def test_versus_baseline_directions():
    base = {
        'settling_time_s': 1.0,
        'overshoot_pct': 20.0,
        'impulse_max_deg': 1.5,
        'impulse_min_deg': -0.3,
        'bandwidth_hz': 1.4,
        'resonance_peaks_db': [-87, -103, -113],
    }
    better = {
        'settling_time_s': 0.8,
        'overshoot_pct': 10.0,
        'impulse_max_deg': 1.2,
        'impulse_min_deg': -0.1,
        'bandwidth_hz': 2.0,
        'resonance_peaks_db': [-95, -103, -110],
    }
    v = versus_baseline(better, base)
    assert all(
        v[k]['at_least_as_good']
        for k in (
            'settling_time_s',
            'overshoot_pct',
            'impulse_max_deg',
            'impulse_min_deg',
            'bandwidth_hz',
            'resonance_peak_1_db',
            'resonance_peak_2_db',
        )
    )
    assert not v['resonance_peak_3_db']['at_least_as_good']
    assert v['resonance_peak_3_db']['difference'] == pytest.approx(3.0)
    worse = versus_baseline(base, better)
    assert not worse['impulse_min_deg']['at_least_as_good']  # −0.3° swings back further
    assert not worse['bandwidth_hz']['at_least_as_good']


def test_scheme_rows_selection():
    rows = scheme_rows(['pd_plus/nominal'])
    assert rows == [('pd_plus', 'nominal'), ('pd_plus', 'aggressive')]  # baseline added
    assert scheme_rows(['pd_plus']) == [('pd_plus', 'nominal'), ('pd_plus', 'aggressive'),
                                        ('pd_plus', 'robust')]  # the shipped tuner preset
    everything = scheme_rows(None)
    assert ('pd_plus', 'aggressive') in everything and ('pd_plus', 'nominal') in everything
    assert len(set(everything)) == len(everything)
    with pytest.raises(ValueError, match='preset'):
        scheme_rows(['pd_plus/nonexistent'])
    with pytest.raises(ValueError):
        scheme_rows(['no_such_scheme'])


JOINT_SUMMARY = {}  # a small real joint robustness, which the forked workers inherit


def joint_of_row(name, preset, plant):
    """Return a stand-in for the joint robustness: a small real one, marked with its row."""
    return {**JOINT_SUMMARY, 'row': f'{name}/{preset}',
            'plant': None if plant is None else plant.length}


def test_joint_robustness_and_figures_in_two_workers_equal_one(tmp_path):
    """The pool's figures are the serial ones to the byte, the rows keep their joint entries."""
    from flexbalance.model.parameters import nominal_parameters
    from flexbalance.schemes import make_scheme
    from flexbalance.tuning.joint import robustness_summary

    plant = nominal_parameters()
    JOINT_SUMMARY.update(robustness_summary(make_scheme('pd_notch', plant), plant, draws=40,
                                            margin=False))
    written = {}
    for workers in (1, 2):
        out = tmp_path / f'workers{workers}'
        build_report(out, schemes=['pd_notch/robust'], fast=True, progress=False,
                     workers=workers, joint=joint_of_row)
        results = _strict_load(out / 'results.json')
        for label, entry in results['schemes'].items():
            assert entry['joint_robustness'] == {**JOINT_SUMMARY, 'row': label, 'plant': None}
        for key in ('wall_time_s', 'evaluation_wall_time_s'):
            results['meta'].pop(key)
        written[workers] = (results, (out / 'report.md').read_text().splitlines()[3:],
                            {name: (out / name).read_bytes()
                             for name in results['meta']['figures'].values()})
    assert written[1] == written[2]
