"""Analysis runners: one module per analysis, all implementing :class:`Runner`.

Every module in this package is imported on first use of :func:`registry`, so a
new runner only needs a module here with a ``@register``-ed class.
"""

from .base import Runner, StageContext, metric, register, registry, table

__all__ = ["Runner", "StageContext", "metric", "register", "registry", "table"]
