"""
The exceptions shared across layers, in the lowest layer so every module can raise them.

All are ``ValueError``s: each reports bad input (a parameter, a design request, a sample)
and its message names the offending quantity and the reason.  Hierarchy::

    ValueError
    ├── ParameterError          an invalid plant or IMU parameter (model)
    ├── SchemeParameterError    an invalid scheme parameter, or its design failed
    │   └── DesignError         a design step failed (design tools)
    ├── NonFiniteInputError     a measurement or reference given to a scheme is NaN/Inf
    └── SafetyError             an invalid safety or fault-injection configuration

``DesignError`` is a ``SchemeParameterError`` because a scheme's design runs when its
parameters are set: to whoever sets them (the node, the command line) a failed design is a
rejected parameter value.  Errors used inside one module only (``TrackerError``,
``ImuFrameError``, ``InProcessError``) stay with that module.
"""


class ParameterError(ValueError):
    """A parameter value is invalid.  The message names the field and the reason."""


class SchemeParameterError(ValueError):
    """A scheme parameter is invalid or its design failed; the message names the parameter."""


class DesignError(SchemeParameterError):
    """
    A design step failed.

    An uncontrollable/unobservable pair, poles that cannot be placed, a Riccati equation
    without a stabilising solution.  A :class:`SchemeParameterError`, hence a ``ValueError``;
    the message names the offending quantity.
    """


class NonFiniteInputError(ValueError):
    """A measurement or reference given to ``step`` is NaN or infinite."""


class SafetyError(ValueError):
    """An invalid safety or fault configuration (the message names the field)."""


__all__ = [
    'DesignError',
    'NonFiniteInputError',
    'ParameterError',
    'SafetyError',
    'SchemeParameterError',
]
