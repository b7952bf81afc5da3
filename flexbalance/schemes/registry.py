"""Schemes by name: the one table the simulator, the command line and the controller node use."""

from __future__ import annotations

from typing import Dict, Mapping, Type

from .base import Scheme, SchemeParameterError
from .builtin import BUILTIN_SCHEMES
from .shipped import shipped_preset_path, shipped_presets
from ..model.parameters import default_config_dir, load_ros_parameters, PlantParameters

_REGISTRY: Dict[str, Type[Scheme]] = {}


def register(cls: Type[Scheme]) -> Type[Scheme]:
    """
    Add a scheme class to the registry under ``cls.name``, with its shipped presets.

    The tuner's preset of the scheme, if the package ships one (:mod:`.shipped`), joins
    ``cls.presets`` as ``robust``; a default preset that is missing is an error here, at import,
    not at the first use.
    """
    if not cls.name:
        raise ValueError(f'{cls.__name__} has no name')
    shipped = shipped_presets(cls.name)
    if shipped:
        cls.presets = {**cls.presets, **shipped}
    for preset in (cls.default_preset, cls.hand_preset):
        if preset is not None and preset not in cls.presets:
            raise SchemeParameterError(
                f'{cls.name}: preset {preset!r} is not defined (shipped file '
                f'{shipped_preset_path(cls.name)} missing?); valid: {sorted(cls.presets)}')
    _REGISTRY[cls.name] = cls
    return cls


def scheme_names():
    """Return the registered scheme names, in registration order."""
    return list(_REGISTRY)


def scheme_class(name: str) -> Type[Scheme]:
    """Return the class registered as ``name``; unknown names list the valid ones."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise SchemeParameterError(
            f'scheme: unknown scheme {name!r}; valid: {", ".join(_REGISTRY)}'
        ) from None


def make_scheme(
    name: str,
    plant: PlantParameters,
    preset: str | None = None,
    overrides: Mapping[str, object] | None = None,
) -> Scheme:
    """
    Build and design scheme ``name`` for ``plant``.

    Parameters
    ----------
    name : str
        Registered scheme name (see :func:`scheme_names`).
    plant : PlantParameters
        Nominal plant the design uses.
    preset : str, optional
        A named gain set of the scheme (default: the scheme's default preset).
    overrides : mapping, optional
        Parameter values replacing the preset's, one by one.

    """
    cls = scheme_class(name)
    params = cls.preset_parameters(preset if preset is not None else cls.default_preset)
    if overrides:
        params = params.replace(**dict(overrides))
    return cls(plant, params)


def scheme_parameters_from_config(name: str, path=None, node: str = 'controller'):
    """
    Return the parameter set of scheme ``name`` from a ROS parameter file.

    The file defaults to ``config/controller.yaml``; the set is the ``<name>`` mapping under
    ``ros__parameters``.

    Keys the scheme does not have are an error naming them (catches typos); keys left out
    keep the scheme's default preset values.
    """
    cls = scheme_class(name)
    path = path or (default_config_dir() / 'controller.yaml')
    section = load_ros_parameters(path, node).get(name, {}) or {}
    unknown = sorted(set(section) - set(cls.Parameters.names()))
    if unknown:
        raise SchemeParameterError(
            f'{path}: {name}: unknown parameter(s) {unknown}; valid: {cls.Parameters.names()}'
        )
    return cls.preset_parameters(cls.default_preset).replace(**section)


for _cls in BUILTIN_SCHEMES:
    register(_cls)
