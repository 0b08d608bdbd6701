"""softmpc core: the science (physics, plants, data, learning, control, experiments).

Never imports :mod:`app`.
"""

from core.version import __version__, code_revision

__all__ = ["__version__", "code_revision"]
