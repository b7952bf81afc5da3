"""
Tuning goals: what a tuned scheme must do (hard goals) and what it should minimise (soft goals).

A goal names a measure of :data:`flexbalance.tuning.linear_evaluation.MEASURES`, where it is taken
(``over: nominal`` — the nominal plant —, ``over: variants`` — the worst case over the plants
of the set inside the ±20 % box — or ``over: margin_box`` — also over the plants the robust
tuner's box check found on the box scaled to the parametric-margin goal,
:data:`flexbalance.tuning.joint.SCALE_GOAL`) and either a limit or a direction:

* a **hard** goal is a constraint ``value <sense> limit``; the SPEC §4 requirements are
  referenced by name (``requirement: settling_time_s``) and take their sense and limit from
  :data:`flexbalance.analysis.requirements.REQUIREMENTS`, the only place they are stated;
* a **soft** goal is minimised (``minimize: true``) or maximised (``maximize: true``), with a
  ``weight``; a soft goal with a limit is a soft constraint (its weighted violation is
  minimised).

As MATLAB's ``systune`` separates them, hard goals are constraints and soft goals the
objective: a candidate that violates a hard goal is worse than every candidate that meets all
of them (:meth:`GoalSet.score`).  Violations are normalised by the goal's ``scale`` (default
``|limit|``).  ``margin`` tightens a hard limit in the linear search by that fraction of the
scale, so that the winner keeps a margin for what the linear model leaves out (noise,
quantisation, saturation); it never changes what "met" means.

A hard goal may take its limit relative to a reference (``relative_to``, one of
:data:`REFERENCES`): its ``limit`` is then an offset in the measure's unit, added to the
reference the tuner computes for the scheme before the search (:meth:`Goal.resolved`), e.g.
``relative_to: hand_preset_corners`` — the hand preset's worst value over the nominal plant and
report §5's ten one-at-a-time variants.

The file format is documented in docs/TUNING.md; ``config/tune_goals.yaml`` is the default.  A
goals file may start from another (``extends: FILE``, relative to it) and add goals.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional

import numpy as np

from .linear_evaluation import MEASURES
from ..analysis.requirements import Requirement, REQUIREMENTS

INFEASIBLE_OFFSET = 1.0e6  # every infeasible score is above every feasible one
VIOLATION_CAP = 1.0e3  # normalised violation of a NaN/inf value (a fall, no settling)
SENSES = ('<=', '<', '>=', '>')
OVER = ('nominal', 'variants', 'margin_box')
REFERENCES = ('hand_preset_corners',)
SCENARIO_KEYS = ('impulse_torque_nm',)  # the scenario sizes a goals file may set


class GoalError(ValueError):
    """A goals file or goal is invalid; the message names the goal and the key."""


@dataclass(frozen=True)
class Goal:
    """
    One tuning goal (see the module docstring).

    Attributes
    ----------
    name : str
    measure : str
    hard : bool
    over : str
        One of :data:`OVER`: ``'nominal'``, ``'variants'`` (worst case over the plant set
        inside the box) or ``'margin_box'`` (also over the plants of the scaled box).
    sense, limit : str, float or None
        The constraint; both None for a pure objective.
    objective : str or None
        ``'minimize'`` or ``'maximize'`` (soft goals only).
    weight, margin : float
    scale : float or None
        Normaliser of a violation (default ``|limit|``, or 1 for a zero limit).
    requirement : str or None
        The SPEC §4 requirement the sense and limit come from.
    relative_to : str or None
        One of :data:`REFERENCES`: ``limit`` is an offset from that reference until
        :meth:`resolved`.
    reference : float or None
        The reference's value, once resolved (the limit is then reference + offset).

    """

    name: str
    measure: str
    hard: bool
    over: str = 'nominal'
    sense: Optional[str] = None
    limit: Optional[float] = None
    objective: Optional[str] = None
    weight: float = 1.0
    margin: float = 0.0
    scale: Optional[float] = None
    requirement: Optional[str] = None
    relative_to: Optional[str] = None
    reference: Optional[float] = None

    @property
    def needs_reference(self) -> bool:
        return self.relative_to is not None and self.reference is None

    def _check_resolved(self) -> None:
        if self.needs_reference:
            raise GoalError(f'goal {self.name!r}: its limit is relative to {self.relative_to}; '
                            'resolve it first')

    def resolved(self, reference: float) -> 'Goal':
        """Return the goal with its limit ``reference + offset`` (the file's ``limit``)."""
        if not self.needs_reference:
            raise GoalError(f'goal {self.name!r}: has no reference to resolve')
        if reference is None or not math.isfinite(reference):
            raise GoalError(f'goal {self.name!r}: reference {self.relative_to} is not finite '
                            f'({reference}); the hand preset is unstable on every plant of it')
        return replace(self, limit=float(reference) + self.limit, reference=float(reference))

    @property
    def unit(self) -> str:
        return MEASURES[self.measure][0]

    @property
    def is_constraint(self) -> bool:
        return self.limit is not None

    @property
    def upper_bound(self) -> bool:
        """Return True if larger values are worse (a maximum, or a minimised measure)."""
        if self.sense is not None:
            return self.sense in ('<', '<=')
        return self.objective == 'minimize'

    @property
    def norm(self) -> float:
        if self.scale is not None:
            return self.scale
        return abs(self.limit) if self.limit else 1.0

    def as_requirement(self) -> Requirement:
        """Return the constraint as a :class:`Requirement` (its ``met`` is the one definition)."""
        if self.requirement is not None:
            return REQUIREMENTS[self.requirement]
        return Requirement(self.name, self.sense, float(self.limit), self.unit, self.name)

    def value(self, measures: Mapping[str, np.ndarray], box_plants: Optional[int] = None
              ) -> float:
        """
        Return the goal's value: nominal, or the worst over its plants (NaN if any is NaN).

        ``box_plants``: the plants of the set inside the box are its first ``box_plants``; the
        others (the scaled box's) count only for ``over: margin_box`` (None: all are inside).
        """
        values = np.asarray(measures[self.measure], dtype=float)
        if self.over == 'nominal':
            return float(values[0])
        if self.over == 'variants' and box_plants is not None:
            values = values[:box_plants]
        if np.any(np.isnan(values)):
            return math.nan
        return float(np.max(values) if self.upper_bound else np.min(values))

    def met(self, value: float) -> bool:
        """Return True if a constraint is satisfied by ``value`` (objectives: if finite)."""
        if not self.is_constraint:
            return value is not None and math.isfinite(value)
        self._check_resolved()
        return self.as_requirement().met(value)

    def violation(self, value: float, offset: float = 0.0) -> float:
        """
        Return how far ``value`` violates the searched limit, normalised (≥ 0).

        The limit is tightened by the margin and by ``offset`` (in the measure's unit); NaN or
        inf count :data:`VIOLATION_CAP`.
        """
        self._check_resolved()
        if value is None or not math.isfinite(value):
            return VIOLATION_CAP
        tighten = self.margin * self.norm + offset
        if self.upper_bound:
            excess = value - (self.limit - tighten)
        else:
            excess = (self.limit + tighten) - value
        strict = self.sense in ('<', '>')
        if excess < 0 or (excess == 0 and not strict):
            return 0.0
        return min(VIOLATION_CAP, excess / self.norm + (1e-9 if excess == 0 else 0.0))

    def objective_term(self, value: float) -> float:
        """Contribution of a soft goal to the objective."""
        if self.is_constraint:
            return self.weight * self.violation(value)
        if value is None or not math.isfinite(value):
            return self.weight * VIOLATION_CAP
        return self.weight * (value if self.objective == 'minimize' else -value)

    def describe(self) -> str:
        where = {'nominal': 'nominal plant', 'variants': 'worst over the plants',
                 'margin_box': 'worst over the plants and the scaled box plants'}[self.over]
        if self.needs_reference:
            return (f'{self.measure} {self.sense} {self.relative_to} {self.limit:+g} {self.unit}'
                    f' ({where})')
        if self.is_constraint:
            return f'{self.measure} {self.sense} {self.limit:g} {self.unit} ({where})'
        return f'{self.objective} {self.measure} [{self.unit}] ({where}), weight {self.weight:g}'


@dataclass(frozen=True)
class Score:
    """Scalar search score and its parts (see :meth:`GoalSet.score`)."""

    value: float
    feasible: bool
    violations: Dict[str, float]
    objective: float
    values: Dict[str, float]


@dataclass(frozen=True)
class GoalSet:
    """
    Goals, and optional per-scheme parameter boxes and search settings, from one file.

    Attributes
    ----------
    goals : list of Goal
    parameters : dict scheme → {field: box or False} (see :class:`ParameterSpace`)
    search : dict of search settings (keys of :class:`~flexbalance.tuning.search.SearchSettings`)
    scenarios : dict
        The scenarios' sizes where they are not SPEC §3's: ``impulse_torque_nm`` (N·m), as
        :mod:`flexbalance.tuning.robot_goals` scales them for another robot.
    source : str
        Where the goals came from.
    box_plants : int or None
        How many of the plant set's first plants lie inside the box (see :meth:`Goal.value`);
        None: all of them.

    """

    goals: List[Goal]
    parameters: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    search: Dict[str, Any] = field(default_factory=dict)
    source: str = ''
    scenarios: Dict[str, float] = field(default_factory=dict)
    box_plants: Optional[int] = None

    @property
    def hard(self) -> List[Goal]:
        return [g for g in self.goals if g.hard]

    @property
    def soft(self) -> List[Goal]:
        return [g for g in self.goals if not g.hard]

    @property
    def needs_time_on_variants(self) -> bool:
        from .linear_evaluation import TIME_MEASURES

        return any(g.over != 'nominal' and g.measure in TIME_MEASURES for g in self.goals)

    def value(self, goal: Goal, measures) -> float:
        """Return ``goal``'s value on ``measures`` of this set's plants."""
        return goal.value(measures, self.box_plants)

    def score(self, measures, offsets: Optional[Mapping[str, float]] = None) -> Score:
        """
        Score a candidate's measures.

        ``value`` is the soft objective if every hard goal is met (with margins and
        ``offsets``), else :data:`INFEASIBLE_OFFSET` + the sum of the normalised violations.
        """
        offsets = offsets or {}
        values = {g.name: self.value(g, measures) for g in self.goals}
        violations = {
            g.name: g.violation(values[g.name], offsets.get(g.name, 0.0)) for g in self.hard
        }
        objective = float(sum(g.objective_term(values[g.name]) for g in self.soft))
        total = sum(violations.values())
        feasible = total == 0.0
        value = objective if feasible else INFEASIBLE_OFFSET + total
        return Score(value, feasible, violations, objective, values)

    def with_goals(self, goals: List[Goal]) -> 'GoalSet':
        return replace(self, goals=goals)

    def with_box_plants(self, box_plants: Optional[int]) -> 'GoalSet':
        return replace(self, box_plants=box_plants)


_GOAL_KEYS = {
    'name', 'measure', 'requirement', 'hard', 'over', 'sense', 'limit', 'minimize', 'maximize',
    'weight', 'margin', 'scale', 'relative_to',
}


def goal_from_dict(entry: Mapping[str, Any], index: int = 0) -> Goal:
    """Build one :class:`Goal` from its mapping in a goals file (errors name the goal)."""
    if not isinstance(entry, Mapping):
        raise GoalError(f'goals[{index}]: expected a mapping, got {entry!r}')
    label = entry.get('name') or entry.get('requirement') or entry.get('measure') or index
    where = f'goal {label!r}'
    unknown = sorted(set(entry) - _GOAL_KEYS)
    if unknown:
        raise GoalError(f'{where}: unknown key(s) {unknown}; valid: {sorted(_GOAL_KEYS)}')
    req_name = entry.get('requirement')
    measure = entry.get('measure', req_name)
    if measure not in MEASURES:
        raise GoalError(f'{where}: unknown measure {measure!r}; valid: {sorted(MEASURES)}')
    sense, limit = entry.get('sense'), entry.get('limit')
    if req_name is not None:
        if req_name not in REQUIREMENTS:
            raise GoalError(
                f'{where}: unknown requirement {req_name!r}; valid: {sorted(REQUIREMENTS)}'
            )
        if sense is not None or limit is not None:
            raise GoalError(f'{where}: a requirement takes its sense and limit from '
                            'REQUIREMENTS; give no sense/limit')
        sense, limit = REQUIREMENTS[req_name].sense, REQUIREMENTS[req_name].limit
    objective = None
    if entry.get('minimize') and entry.get('maximize'):
        raise GoalError(f'{where}: minimize and maximize exclude each other')
    if entry.get('minimize'):
        objective = 'minimize'
    elif entry.get('maximize'):
        objective = 'maximize'
    hard = entry.get('hard', objective is None)
    if not isinstance(hard, bool):
        raise GoalError(f'{where}: hard must be true or false, got {hard!r}')
    if (sense is None) != (limit is None):
        raise GoalError(f'{where}: give both sense and limit (or a requirement)')
    if sense is not None and sense not in SENSES:
        raise GoalError(f'{where}: sense must be one of {SENSES}, got {sense!r}')
    if limit is not None:
        limit = _number(where, 'limit', limit)
    if objective is not None and limit is not None:
        raise GoalError(f'{where}: a goal has either a limit or minimize/maximize, not both')
    if limit is None and objective is None:
        raise GoalError(f'{where}: needs a limit (sense + limit, or requirement) or minimize')
    if hard and limit is None:
        raise GoalError(f'{where}: a hard goal needs a limit; minimize/maximize goals are soft')
    over = entry.get('over', 'nominal')
    if over not in OVER:
        raise GoalError(f'{where}: over must be one of {OVER}, got {over!r}')
    weight = _number(where, 'weight', entry.get('weight', 1.0), minimum=0.0)
    margin = _number(where, 'margin', entry.get('margin', 0.0), minimum=0.0)
    scale = entry.get('scale')
    scale = None if scale is None else _number(where, 'scale', scale, minimum=0.0, strict=True)
    relative_to = entry.get('relative_to')
    if relative_to is not None:
        if relative_to not in REFERENCES:
            raise GoalError(f'{where}: relative_to must be one of {REFERENCES}, got '
                            f'{relative_to!r}')
        if not hard or req_name is not None:
            raise GoalError(f'{where}: relative_to needs a hard goal with its own sense and '
                            'limit (the offset), not a requirement')
    name = str(entry.get('name') or measure)
    return Goal(name, measure, hard, over, sense, limit, objective, weight, margin, scale,
                req_name, relative_to)


def _number(where, key, value, minimum=None, strict=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GoalError(f'{where}: {key} must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise GoalError(f'{where}: {key} must be finite, got {value!r}')
    if minimum is not None and (value < minimum or (strict and value == minimum)):
        raise GoalError(f'{where}: {key} must be {">" if strict else "≥"} {minimum}, got {value}')
    return value


def goals_from_dict(data: Mapping[str, Any], source: str = '') -> GoalSet:
    """Build a :class:`GoalSet` from the mapping of a goals file."""
    if not isinstance(data, Mapping) or 'goals' not in data:
        raise GoalError(f'{source or "goals"}: expected a mapping with a goals list')
    unknown = sorted(set(data) - {'goals', 'parameters', 'search', 'scenarios'})
    if unknown:
        raise GoalError(f'{source}: unknown section(s) {unknown}; valid: goals, parameters, '
                        'search, scenarios (and extends, in a file)')
    entries = data['goals']
    if not isinstance(entries, list) or not entries:
        raise GoalError(f'{source}: goals must be a non-empty list')
    goals = [goal_from_dict(e, i) for i, e in enumerate(entries)]
    names = [g.name for g in goals]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise GoalError(f'{source}: goal names must be unique; repeated: {dup}')
    if not any(not g.hard for g in goals):
        raise GoalError(f'{source}: needs at least one soft goal (something to minimise)')
    parameters = data.get('parameters') or {}
    search = data.get('search') or {}
    if not isinstance(parameters, Mapping) or not isinstance(search, Mapping):
        raise GoalError(f'{source}: parameters and search must be mappings')
    return GoalSet(goals, {k: dict(v or {}) for k, v in parameters.items()}, dict(search),
                   source, scenarios=_scenarios(data.get('scenarios'), source))


def _scenarios(data, source):
    """Return the ``scenarios`` section: ``{impulse_torque_nm: N·m}`` (positive numbers)."""
    data = data or {}
    if not isinstance(data, Mapping) or set(data) - set(SCENARIO_KEYS):
        raise GoalError(f'{source}: scenarios must be a mapping of {SCENARIO_KEYS}')
    return {k: _number(f'{source}: scenarios', k, v, minimum=0.0, strict=True)
            for k, v in data.items()}


def default_goals_path() -> Path:
    """``config/tune_goals.yaml`` (found like the other parameter files)."""
    from ..model.parameters import default_config_dir

    return default_config_dir() / 'tune_goals.yaml'


def load_goals(path=None) -> GoalSet:
    """Read a goals file (default :func:`default_goals_path`), and the file it extends."""
    source = str(path) if path is not None else 'config/tune_goals.yaml (default)'
    path = Path(path) if path is not None else default_goals_path()
    data = _read_goals(path)
    base = data.get('extends') if isinstance(data, Mapping) else None
    if base is None:
        return goals_from_dict(data, source)
    parent = _read_goals(path.parent / str(base))
    if not isinstance(parent, Mapping) or 'extends' in parent:
        raise GoalError(f'goals file {path}: extends {base}, which must be a goals file that '
                        'extends none')
    merged = {
        'goals': list(parent.get('goals') or []) + list(data.get('goals') or []),
        'parameters': {**(parent.get('parameters') or {}), **(data.get('parameters') or {})},
        'search': {**(parent.get('search') or {}), **(data.get('search') or {})},
        'scenarios': {**(parent.get('scenarios') or {}), **(data.get('scenarios') or {})},
    }
    return goals_from_dict(merged, source)


def _read_goals(path: Path):
    import yaml

    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise GoalError(f'goals file {path}: {exc.strerror or exc}') from None
    except yaml.YAMLError as exc:
        raise GoalError(f'goals file {path}: not valid YAML ({exc})') from None


__all__ = [
    'Goal',
    'GoalError',
    'GoalSet',
    'INFEASIBLE_OFFSET',
    'OVER',
    'REFERENCES',
    'Score',
    'default_goals_path',
    'goal_from_dict',
    'goals_from_dict',
    'load_goals',
]
