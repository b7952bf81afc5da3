"""
``flexbalance autotune BAG``: from a robot's recording to a verified controller for it.

1. identify the plant (:func:`~flexbalance.recording.identify.identify_bag`: ``plant.yaml``,
   ``identify.json``, ``identify.png``);
2. the tuning box from the data (:func:`~flexbalance.tuning.plant_box.box_from_identification`:
   per field the calibrated interval with the model-error floor, prior-wide where a field is
   not identified);
3. the goals for this robot (:func:`~flexbalance.tuning.robot_goals.robot_goals`: SPEC §3's
   impulse scaled to its I_0, unless the goals file sets the scenarios) and each scheme's mode
   filter ranges from the box (:func:`~flexbalance.tuning.robot_goals.derived_ranges`);
4. every scheme asked for tuned over the box by the robust tuner
   (:func:`~flexbalance.tuning.tuner.robust_tune`, from its default and from its default with
   the mode filters on the identified resonances), verified on the nonlinear, noisy,
   saturating simulator;
5. every registered scheme's default designed on the identified plant, measured over the box
   (the comparison, and whether a default is safe on this robot at all);
6. the recommendation: the tuned scheme that meets every hard goal and the box check, with the
   lowest worst first-mode ``|G_d|`` peak over the box (else the one that misses least).

Exit code (:attr:`AutotuneResult.exit_code`): 0 verified, 3 best found but goals missed.
A recording that cannot be identified raises
:class:`~flexbalance.analysis.plant_identification.IdentificationRefused` (the command's 2).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
import time
from typing import Dict, List, Optional

import numpy as np
import yaml

from .identify import identify_bag, IdentifyOptions
from ..files import write_atomic
from ..model.linear import one_blas_thread
from ..model.parameters import nominal_parameters, PlantParameters
from ..schemes.base import SchemeParameterError
from ..schemes.registry import scheme_class, scheme_names
from ..tuning.goals import load_goals
from ..tuning.joint import box_measures, robustness_summary
from ..tuning.plant_box import box_from_identification, PlantBox
from ..tuning.robot_goals import derived_ranges, mode_placed_start, robot_goals
from ..tuning.tuner import robust_tune, TuneResult

DEFAULT_SCHEMES = ('pd_notch',)
COMPARISON_DRAWS = 300  # box draws of each default's comparison
REPORT_DRAWS = 1000  # box draws of the tuned scheme's robustness (its predicted worst peak)


@dataclass(frozen=True)
class AutotuneOptions:
    """
    What autotune does.

    Attributes
    ----------
    identify : IdentifyOptions
        How the bag is read (topics, plane, IMU mounting).
    schemes : tuple of str
        The schemes tuned (default :data:`DEFAULT_SCHEMES`).
    goals_path : str or None
        The goals file (default ``config/tune_goals.yaml``, scaled to the robot).
    prior : PlantParameters or None
        The identification's prior (default nominal LOLA).
    fast, seed, progress
        As :func:`~flexbalance.tuning.tuner.tune` (``fast``: small budget, no sweeps).
    report_draws : int
        Box draws of the tuned schemes' robustness.

    """

    identify: IdentifyOptions = IdentifyOptions()
    schemes: tuple = DEFAULT_SCHEMES
    goals_path: Optional[str] = None
    prior: Optional[PlantParameters] = None
    fast: bool = False
    seed: int = 0
    progress: bool = True
    report_draws: int = REPORT_DRAWS


@dataclass
class AutotuneResult:
    """Everything autotune found; :meth:`as_dict` is ``autotune.json`` without the paths."""

    plant: PlantParameters
    box: PlantBox
    identify: dict
    goals: object
    tuned: Dict[str, TuneResult]
    defaults: Dict[str, dict]
    recommended: str
    plane: str = 'frontal'
    wall_time_s: float = 0.0
    paths: Dict[str, str] = field(default_factory=dict)

    @property
    def best(self) -> TuneResult:
        return self.tuned[self.recommended]

    @property
    def verified(self) -> bool:
        return verified(self.best)

    @property
    def exit_code(self) -> int:
        return 0 if self.verified else 3

    def predicted(self, name: Optional[str] = None) -> dict:
        """Return the tuned scheme's verified nominal step and its worst peaks over the box."""
        return predicted(self.tuned[name or self.recommended])

    def as_dict(self) -> dict:
        best = self.best
        return {
            'scheme': self.recommended,
            'verified': self.verified,
            'params': best.params.to_dict(),
            'predicted': self.predicted(),
            'goals': best.goals,
            'violated_goals': missed_goals(best),
            'box': self.box.as_dict(),
            'scenarios': dict(self.goals.scenarios),
            'goals_file': self.goals.source,
            'schemes': {n: scheme_summary(r, self.defaults.get(n)) for n, r in self.tuned.items()},
            'defaults': self.defaults,
            'plane': self.plane,
            'wall_time_s': self.wall_time_s,
            'identify_wall_time_s': self.identify.get('wall_time_s'),
        }


def verified(result: TuneResult) -> bool:
    """Return True if every hard goal is met and the box check found no plant missing one."""
    return bool(result.feasible and result.robust.get('box_goals_met', True))


def missed_goals(result: TuneResult) -> List[str]:
    """List the hard goals missed, and ``box`` when the box check found a violating plant."""
    out = list(result.violated)
    if not result.robust.get('box_goals_met', True):
        out.append('box (a plant of the tuning box violates a hard goal)')
    return out


def predicted(result: TuneResult) -> dict:
    """Return the verified nominal step and impulse, the worst peaks over the box."""
    by_name = {g['name']: g['value'] for g in result.goals}
    joint = result.robust.get('joint_robustness') or {}
    mc = joint.get('monte_carlo') or {}
    worst = []
    for i, verified_peak in enumerate(result.robust_peaks(result.verification)):
        drawn = (mc.get(f'peak_{i + 1}_db') or {}).get('worst')
        values = [v for v in (verified_peak, drawn) if v is not None and math.isfinite(v)]
        worst.append(max(values) if values else None)
    return {
        'settling_time_s': by_name.get('settling_time_s'),
        'overshoot_pct': by_name.get('overshoot_pct'),
        'impulse_max_deg': by_name.get('impulse_max_deg'),
        'impulse_min_deg': by_name.get('impulse_min_deg'),
        'disk_margin_min': (mc.get('disk_margin') or {}).get('worst'),
        'worst_peak_1_db': worst[0],
        'worst_peak_2_db': worst[1],
        'worst_peak_3_db': worst[2],
        'unstable_draws': mc.get('unstable'),
        'draws': mc.get('draws'),
    }


def scheme_summary(result: TuneResult, default: Optional[dict]) -> dict:
    """One tuned scheme: verified?, what it missed, its prediction, against its default."""
    out = {'verified': verified(result), 'violated_goals': missed_goals(result),
           'params': result.params.to_dict(), 'predicted': predicted(result),
           'wall_time_s': result.wall_time_s}
    if default and default.get('worst_peak_1_db') is not None:
        tuned = out['predicted']['worst_peak_1_db']
        out['worst_peak_1_below_default_db'] = (
            None if tuned is None else default['worst_peak_1_db'] - tuned)
    return out


def default_on_box(name: str, plant: PlantParameters, box: PlantBox, seed: int = 0) -> dict:
    """Measure the scheme's default designed on ``plant``: nominal and over the box (linear)."""
    cls = scheme_class(name)
    try:
        scheme = cls(plant, cls.preset_parameters(cls.default_preset))
        nominal = box_measures(scheme.linear_form(), [plant])
        summary = robustness_summary(scheme, plant, draws=COMPARISON_DRAWS, seed=seed,
                                     margin=False, plant_box=box)
    except (SchemeParameterError, np.linalg.LinAlgError, ValueError) as exc:
        return {'preset': cls.default_preset, 'designable': False, 'reason': str(exc),
                'safe': False}
    mc, worst = summary['monte_carlo'], summary['worst_case']
    stable = bool(nominal['spectral_radius'][0] < 1.0)
    safe = stable and mc['unstable'] == 0 and not worst['unstable']
    peak = (mc['peak_1_db'] or {}).get('worst')
    return {
        'preset': cls.default_preset,
        'designable': True,
        'nominal_stable': stable,
        'nominal_peak_1_db': _finite(nominal['resonance_peak_1_db'][0]),
        'nominal_disk_margin': _finite(nominal['disk_margin'][0]),
        'unstable_draws': mc['unstable'],
        'draws': mc['draws'],
        'worst_case_unstable': worst['unstable'],
        'disk_margin_min': (mc['disk_margin'] or {}).get('worst'),
        'worst_peak_1_db': peak,
        'safe': safe,
    }


def _finite(value):
    value = float(value)
    return value if math.isfinite(value) else None


def write_plane_section(out: Path, plane: str) -> None:
    """Give ``plant.yaml`` the section the controller reads for the plane (sagittal)."""
    if plane != 'sagittal':
        return
    path = out / 'plant.yaml'
    data = yaml.safe_load(path.read_text())
    data['plant_sagittal'] = data['plant']
    header = ''.join(line + '\n' for line in path.read_text().splitlines()
                     if line.startswith('#'))
    write_atomic(path, header + '# plant_sagittal: the same model, the section a sagittal '
                 'controller reads.\n' + yaml.safe_dump(data, sort_keys=False))


def _recommend(tuned: Dict[str, TuneResult]) -> str:
    """Return the verified scheme of the lowest worst first peak; else the one missing least."""
    def key(name):
        r = tuned[name]
        peak = predicted(r)['worst_peak_1_db']
        return (not verified(r), len(missed_goals(r)), math.inf if peak is None else peak)

    return min(tuned, key=key)


def autotune(bag, out_dir, options: AutotuneOptions = AutotuneOptions()) -> AutotuneResult:
    """
    Run autotune on ``bag`` and write its outputs to ``out_dir`` (see the module docstring).

    Raises
    ------
    BagError, IdentificationRefused
        The recording cannot be read or identified (the message says why).
    ValueError
        An unknown scheme or a bad goals file.

    """
    from .autotune_report import write_autotune

    started = time.perf_counter()
    for name in options.schemes:
        scheme_class(name)  # an unknown name fails before the identification
    goals = load_goals(options.goals_path)
    out = Path(out_dir)
    summary = identify_bag(bag, out, options.prior or nominal_parameters(), options.identify)
    write_plane_section(out, options.identify.plane)
    plant = PlantParameters.from_yaml(out / 'plant.yaml')
    box = box_from_identification(summary['parameters'], plant)
    goals = robot_goals(goals, plant)
    tuned = {}
    with one_blas_thread():
        defaults = {n: default_on_box(n, plant, box, options.seed) for n in scheme_names()}
        for name in options.schemes:
            cls = scheme_class(name)
            tuned[name] = robust_tune(
                name, derived_ranges(cls, box, goals), plant, fast=options.fast,
                seed=options.seed, progress=options.progress, plant_box=box,
                starts=(mode_placed_start(cls, plant),), joint_draws_report=options.report_draws)
    result = AutotuneResult(plant, box, summary, goals, tuned, defaults, _recommend(tuned),
                            options.identify.plane)
    result.wall_time_s = time.perf_counter() - started
    result.paths = write_autotune(result, out, options)
    return result


__all__ = ['AutotuneOptions', 'AutotuneResult', 'DEFAULT_SCHEMES', 'autotune', 'default_on_box',
           'predicted', 'write_plane_section']
