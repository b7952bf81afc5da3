"""
The main job (``make run`` → ``flexbalance demo``).

1. The offline comparison report of every scheme (SPEC §3 scenarios, §4 measures, robustness)
   into ``<out>/report``.
2. The default scheme's closed loop over real DDS — plant node → controller node → plant node,
   in lockstep in one process — through the step and impulse scenarios, printed next to the
   offline simulator's prediction for the same seed, with an overlay figure.

Only step 2 imports rclpy; the report runs without ROS.
"""

from __future__ import annotations

import math
from pathlib import Path
import time

import numpy as np

from .analysis import impulse_metrics, step_metrics
from .analysis.requirements import REQUIREMENTS
from .files import write_json_atomic
from .model.parameters import default_config_dir, load_ros_parameters, nominal_parameters
from .report.report import build_report
from .schemes import make_scheme
from .simulation import impulse_scenario, simulate, step_scenario
from .tuning.joint import preset_robustness


def _say(text=''):
    print(text, flush=True)


def _fmt(v, digits=3):
    if v is None:
        return '—'
    if isinstance(v, bool):
        return 'yes' if v else 'NO'
    if isinstance(v, float):
        if not math.isfinite(v):
            return '∞' if v > 0 else '−∞'
        return f'{v:.{digits}f}'
    return str(v)


def summary_table(results: dict) -> str:
    """One line per scheme with the SPEC §4 headline measures."""
    head = (
        f'{"scheme":34s} {"T5% s":>7s} {"Δh %":>6s} {"φmax °":>7s} {"φmin °":>7s} '
        f'{"ωc Hz":>6s} {"|Gd| peaks dB (mode 1/2/3)":>28s}  req'
    )
    lines = [head, '-' * len(head)]
    for name, r in results.get('schemes', results).items():
        if not isinstance(r, dict) or 'settling_time_s' not in r:
            continue
        peaks = r.get('resonance_peaks_db') or r.get('resonance_peaks_db_analytic') or []
        peaks_s = ' / '.join(_fmt(p, 1) for p in peaks)
        lines.append(
            f'{name:34s} {_fmt(r["settling_time_s"]):>7s} {_fmt(r["overshoot_pct"], 1):>6s} '
            f'{_fmt(r["impulse_max_deg"]):>7s} {_fmt(r["impulse_min_deg"]):>7s} '
            f'{_fmt(r.get("bandwidth_hz"), 2):>6s} {peaks_s:>28s}  '
            f'{_fmt(r.get("requirements_met"))}'
        )
    return '\n'.join(lines)


def _measures(result, scenario, plant):
    phi = result.y_ideal[:, 0]
    if scenario.name == 'step':
        m = step_metrics(result.t, phi, scenario.event_time, phi[0], phi[0] + scenario.amplitude)
    else:
        m = impulse_metrics(result.t, phi, result.u, scenario.event_time, plant.torque_max, phi[0])
    return m.as_dict()


def _overlay_figure(runs, path):
    from .report.figures import plt, save_figure  # matplotlib: only when plotting

    fig, axes = plt.subplots(len(runs), 2, figsize=(11, 3.2 * len(runs)), squeeze=False)
    for row, (name, offline, ros) in enumerate(runs):
        ax = axes[row][0]
        ax.plot(
            offline.t,
            np.degrees(offline.y_ideal[:, 0]),
            lw=2.2,
            alpha=0.6,
            label='offline simulator',
        )
        ax.plot(
            ros.t, np.degrees(ros.y_ideal[:, 0]), lw=1.0, ls='--', label='ROS 2 nodes over DDS'
        )
        ax.set_ylabel('φ_m [deg]')
        ax.set_title(f'{name}: IMU angle (ideal)')
        ax.legend(fontsize=8)
        ax = axes[row][1]
        ax.plot(offline.t, offline.u, lw=2.2, alpha=0.6, label='offline')
        ax.plot(ros.t, ros.u, lw=1.0, ls='--', label='ROS')
        ax.set_ylabel('u [N·m]')
        ax.set_title(f'{name}: torque request')
        for a in axes[row]:
            a.grid(True, alpha=0.3)
            a.set_xlabel('time [s]')
    fig.tight_layout()
    save_figure(fig, path)


def ros_versus_offline(out_dir: Path, scheme_name: str, preset, seed: int):
    """Run step and impulse over DDS and offline; print and return both sets of measures."""
    from .nodes.inprocess import run_closed_loop_inprocess  # rclpy: only for the ROS part

    plant = nominal_parameters()
    rows, runs, data = [], [], {}
    for scenario in (
        step_scenario(dt=plant.sample_period),
        impulse_scenario(dt=plant.sample_period),
    ):
        offline = simulate(plant, make_scheme(scheme_name, plant, preset), scenario, seed=seed)
        _say(
            f'  {scenario.name}: {scenario.n_samples} samples through plant → controller → plant '
            f'over DDS (lockstep) ...'
        )
        t0 = time.perf_counter()
        ros = run_closed_loop_inprocess(
            make_scheme(scheme_name, plant, preset), scenario, seed=seed
        )
        wall = time.perf_counter() - t0
        m_off, m_ros = _measures(offline, scenario, plant), _measures(ros, scenario, plant)
        n = min(len(offline.u), len(ros.u))
        max_du = float(np.max(np.abs(offline.u[:n] - ros.u[:n])))
        _say(
            f'    done in {wall:.1f} s '
            f'({scenario.n_samples * scenario.dt / wall:.1f}x real time); '
            f'largest command difference ROS vs offline {max_du:.3g} N·m'
        )
        for key in m_off:
            rows.append((scenario.name, key, m_off[key], m_ros[key]))
        runs.append((scenario.name, offline, ros))
        data[scenario.name] = {
            'offline': m_off,
            'ros': m_ros,
            'max_command_difference_nm': max_du,
            'ros_wall_time_s': wall,
        }
    _say()
    _say(f'{"scenario":9s} {"measure":22s} {"offline":>12s} {"ROS over DDS":>13s}')
    for sc, key, a, b in rows:
        _say(f'{sc:9s} {key:22s} {_fmt(a, 4):>12s} {_fmt(b, 4):>13s}')
    write_json_atomic(
        out_dir / 'ros_vs_offline.json',
        {'scheme': scheme_name, 'preset': preset, 'seed': seed, 'scenarios': data},
    )
    _overlay_figure(runs, out_dir / 'ros_vs_offline.png')
    return data


def run_demo(out_dir='out', fast=False, seed=0, scheme=None, preset=None, skip_ros=False) -> int:
    """Run the main job and return a process exit code."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if scheme is None:
        scheme = load_ros_parameters(default_config_dir() / 'controller.yaml', 'controller').get(
            'scheme', 'pd_plus'
        )
    t_start = time.perf_counter()
    _say("flexbalance demo — vibration-aware balance control of LOLA's flexible upper body")
    _say(
        f'[1/2] offline comparison report ({"fast, analytic" if fast else "full"}) '
        f'→ {out_dir / "report"}'
    )
    results = build_report(out_dir / 'report', fast=fast, seed=seed, progress=True,
                           joint=preset_robustness)
    _say()
    _say(summary_table(results))
    _say()
    _say(
        'requirements (SPEC §4): '
        + ', '.join(req.text() for req in REQUIREMENTS.values())
        + '; peaks: lower is less vibration'
    )
    if not skip_ros:
        _say()
        _say(
            f"[2/2] default scheme '{scheme}' over ROS 2 (real rclpy nodes, real DDS) "
            f'vs offline, seed {seed}'
        )
        ros_versus_offline(out_dir, scheme, preset, seed)
    _say()
    _say(f'finished in {time.perf_counter() - t_start:.0f} s. Files:')
    for path in sorted(out_dir.rglob('*')):
        if path.is_file():
            _say(f'  {path}')
    return 0
