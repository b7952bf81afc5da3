"""Registers the built-in schemes, in the order of SPEC §2."""

from .pd_plus import PdPlus
from .registry import register

register(PdPlus)
