"""
The presets the package ships from the tuner: ``presets/<scheme>/<scheme>.yaml`` (package data).

Each file is what ``flexbalance tune <scheme> --out flexbalance/schemes/presets/<scheme>``
writes (``make presets`` regenerates all of them, docs/TUNING.md); next to it are the tuner's
``tune.json`` (the verified goals, the joint robustness and the parametric margin) and
``tune.md``.  A scheme adds the file's parameter set as its preset :data:`ROBUST`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

from .base import Scheme
from ..errors import SchemeParameterError

ROBUST = 'robust'
PRESETS_DIR = Path(__file__).resolve().parent / 'presets'


class ShippedTunedScheme(Scheme):
    """
    A scheme whose default is the tuner's result, shipped as the preset :data:`ROBUST`.

    Its hand-tuned preset ``'tuned'`` is where the tuner starts and what it is compared with
    (docs/TUNING.md).
    """

    default_preset = ROBUST
    hand_preset = 'tuned'


def shipped_preset_path(name: str) -> Path:
    """Return the path of scheme ``name``'s shipped preset file (it may be missing)."""
    return PRESETS_DIR / name / f'{name}.yaml'


def shipped_presets(name: str) -> Dict[str, Dict[str, Any]]:
    """
    Return ``{'robust': fields}`` from scheme ``name``'s shipped file, or ``{}`` if none.

    Raises
    ------
    SchemeParameterError
        If the file exists but is not a tuner parameter file of ``name``.

    """
    import yaml

    path = shipped_preset_path(name)
    if not path.is_file():
        return {}
    try:
        data = yaml.safe_load(path.read_text())
        section = data['controller']['ros__parameters'][name]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise SchemeParameterError(
            f'{path}: expected a parameter file with controller.ros__parameters.{name} '
            f'({exc})') from None
    if not isinstance(section, dict):
        raise SchemeParameterError(f'{path}: {name}: expected a mapping of parameters')
    return {ROBUST: dict(section)}


__all__ = ['PRESETS_DIR', 'ROBUST', 'shipped_preset_path', 'shipped_presets']
