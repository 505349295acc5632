"""The compiled-kernel declarations live in :mod:`gaitflow.kin.jit` (the numerical library,
which the framework itself does not use); ``from gaitflow.jit import kernel`` keeps working."""
import sys

from .kin import jit as _jit

sys.modules[__name__] = _jit
