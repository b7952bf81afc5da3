"""
The plant sets a scheme is tuned on: SPEC §4's ±20 % variants, random draws, or a user file.

Every set starts with the nominal plant (the one the scheme is designed for).

* ``spec`` — :func:`flexbalance.analysis.robustness.plant_variants`: nominal + ten variants;
* ``nominal`` — the nominal plant alone;
* ``random:N`` or ``random:N:V`` — nominal + N draws; each draw scales the five groups of the
  SPEC study (all structural frequencies, the first pair, all damping ratios, ``l``,
  ``I_CoG``) by independent uniform factors in ``[1 − V, 1 + V]`` (V = 0.2 by default),
  seeded;
* ``joint:N`` or ``joint:N:V`` — nominal + N joint draws over the box of SPEC §6, its seven
  groups (:mod:`flexbalance.tuning.joint`: the five above, mass and actuator time constant),
  seeded;
* ``robust`` — what ``flexbalance tune`` uses by default: the ten SPEC variants and joint
  draws, grown by the worst plants the worst-case search finds (:mod:`flexbalance.tuning.robust`;
  as a fixed set here: its first round);
* a YAML file ``variants: [{name: ..., scale: {field: factor}, set: {field: value}}, ...]``
  with :class:`~flexbalance.model.parameters.PlantParameters` field names.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict

import numpy as np

from .joint import joint_variants, scaled_plant
from ..analysis.robustness import NOMINAL, plant_variants, VARIATION
from ..model.parameters import ParameterError, PlantParameters

ROBUST_VARIANTS = 'robust'


def random_variants(nominal: PlantParameters, n: int, variation=VARIATION, seed=0):
    """Nominal + ``n`` random draws (see the module docstring)."""
    if n < 1:
        raise ValueError(f'variants: random:N needs N ≥ 1, got {n}')
    if not 0.0 < variation < 1.0:
        raise ValueError(f'variants: the spread must be in (0, 1), got {variation}')
    rng = np.random.default_rng(seed)
    out = {NOMINAL: nominal}
    for i in range(n):  # the five groups of the SPEC study; mass and actuator lag nominal
        k = rng.uniform(1.0 - variation, 1.0 + variation, 5)
        out[f'random{i + 1}'] = scaled_plant(nominal, k)
    return out


def variants_from_file(nominal: PlantParameters, path) -> Dict[str, PlantParameters]:
    """Nominal + the variants of a YAML file (see the module docstring)."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f'variants file {path}: {exc}') from None
    entries = data.get('variants') if isinstance(data, dict) else None
    if not isinstance(entries, list) or not entries:
        raise ValueError(f'variants file {path}: expected a non-empty list under "variants"')
    out = {NOMINAL: nominal}
    base = nominal.to_dict()
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or set(entry) - {'name', 'scale', 'set'}:
            raise ValueError(f'variants file {path}: variants[{i}]: expected name, scale, set')
        name = str(entry.get('name', f'variant{i + 1}'))
        if name in out:
            raise ValueError(f'variants file {path}: variant name {name!r} is repeated')
        values = dict(base)
        for key, factor in (entry.get('scale') or {}).items():
            if key not in values or key == 'imu':
                raise ValueError(f'variants file {path}: {name}: cannot scale {key!r}')
            v = values[key]
            values[key] = [x * factor for x in v] if isinstance(v, list) else v * factor
        values.update(entry.get('set') or {})
        try:
            out[name] = PlantParameters.from_dict(values)
        except (ParameterError, TypeError) as exc:
            raise ValueError(f'variants file {path}: {name}: {exc}') from None
    return out


def variant_set(spec, nominal: PlantParameters, seed: int = 0) -> Dict[str, PlantParameters]:
    """Return the plant set named by ``spec`` (``None``: ``spec``), nominal first."""
    spec = 'spec' if spec in (None, '') else str(spec)
    if spec == 'spec':
        return plant_variants(nominal)
    if spec == 'nominal':
        return {NOMINAL: nominal}
    if spec == ROBUST_VARIANTS:
        from .robust import robust_plants

        return robust_plants(nominal, seed=seed)
    if spec.startswith('joint:'):
        n, spread = _count_and_spread(spec, 'joint')
        if n < 1:
            raise ValueError(f'variants: joint:N needs N ≥ 1, got {n}')
        return joint_variants(nominal, n, spread, seed)
    if spec.startswith('random:'):
        return random_variants(nominal, *_count_and_spread(spec, 'random'), seed)
    if Path(spec).is_file():
        return variants_from_file(nominal, spec)
    raise ValueError(f'variants: expected robust, spec, nominal, random:N[:SPREAD], '
                     f'joint:N[:SPREAD] or a YAML file, '
                     f'got {spec!r}')


__all__ = ['ROBUST_VARIANTS', 'random_variants', 'variant_set', 'variants_from_file']


def _count_and_spread(spec: str, kind: str):
    """Return ``(N, SPREAD)`` of ``KIND:N`` or ``KIND:N:SPREAD`` (SPREAD default ±20 %)."""
    parts = spec.split(':')
    try:
        return int(parts[1]), (float(parts[2]) if len(parts) > 2 else VARIATION)
    except (IndexError, ValueError):
        raise ValueError(
            f'variants: expected {kind}:N or {kind}:N:SPREAD, got {spec!r}'
        ) from None
