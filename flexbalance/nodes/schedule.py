"""
:class:`~flexbalance.topics.Schedule` moved to :mod:`flexbalance.topics` (the topic contract).

Re-exported here for the modules that still import it from this one.
"""

from ..topics import Schedule

__all__ = ['Schedule']
