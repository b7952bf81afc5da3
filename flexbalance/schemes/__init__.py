"""Balance-control schemes (SPEC §2): one interface, a registry by name."""

from .base import ControllerCore, Scheme, SchemeParameterError, SchemeParameters
from .registry import (
    make_scheme,
    register,
    scheme_class,
    scheme_names,
    scheme_parameters_from_config,
)

__all__ = [
    'ControllerCore',
    'Scheme',
    'SchemeParameterError',
    'SchemeParameters',
    'make_scheme',
    'register',
    'scheme_class',
    'scheme_names',
    'scheme_parameters_from_config',
]
