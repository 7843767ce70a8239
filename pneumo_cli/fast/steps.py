"""A third-party controller's compiled step, as the kernel calls it (docs/fast-path.md).

The kernel takes the step as a numba first-class function of one fixed type,
:data:`STEP_SIGNATURE`, so one compiled (and cached) kernel calls any controller's step: a new
controller costs the compilation of its own step only, never the kernel's. A step is handed to
the kernel wrapped in :class:`CompiledStep`, whose numba type is a function type (a plain
dispatcher would be typed by its identity, and the kernel compiled again for each controller).
"""

from __future__ import annotations

import warnings

import numpy as np
from numba import njit, types
from numba.core.dispatcher import Dispatcher
from numba.core.errors import NumbaExperimentalFeatureWarning
from numba.core.types import WrapperAddressProtocol

# numba marks first-class function types experimental; the kernel relies on them on purpose, and the
# warning would otherwise be printed by every process that loads the kernel.
warnings.filterwarnings("ignore", message="First-class function type feature is experimental",
                        category=NumbaExperimentalFeatureWarning)

_ARRAY = types.float64[::1]
#: ``step(params, state, t, y_d, v_d, a_d, j_d, y, v, a, pa, pb, out) -> None``
STEP_SIGNATURE = types.void(_ARRAY, _ARRAY, types.float64, types.float64, types.float64, types.float64,
                            types.float64, types.float64, types.float64, types.float64, types.float64,
                            types.float64, _ARRAY)


#: What the kernel calls: the same arguments, and False when the step raised. Called through its
#: C wrapper, an exception could not reach the kernel (numba would print it, once per tick, and go
#: on), so each step is wrapped in a guard that catches it and the kernel stops the run.
KERNEL_SIGNATURE = types.boolean(*STEP_SIGNATURE.args)


class StepError(Exception):
    """A controller's ``fast_step`` cannot be the kernel's step (not compiled, or of another type)."""


class KernelStep(WrapperAddressProtocol):
    """A numba dispatcher compiled for :data:`KERNEL_SIGNATURE`, typed as that first-class function."""

    def __init__(self, kernel_step, dispatcher=None):
        result = kernel_step.get_compile_result(KERNEL_SIGNATURE)
        self.kernel_step = kernel_step  # keeps the compiled code alive as long as the address is used
        self.dispatcher = dispatcher or kernel_step  # the plugin's own function (what a batch groups by)
        self._address = result.library.get_pointer_to_function(result.fndesc.llvm_cfunc_wrapper_name)

    def __wrapper_address__(self) -> int:
        return self._address

    def signature(self):
        return KERNEL_SIGNATURE


class CompiledStep(KernelStep):
    """A controller's ``fast_step`` checked against :data:`STEP_SIGNATURE` and guarded."""

    def __init__(self, dispatcher):
        if not isinstance(dispatcher, Dispatcher):
            raise StepError("is not a numba @njit function")
        try:
            dispatcher.get_compile_result(STEP_SIGNATURE)
        except Exception as exc:  # a typing error, a wrong argument count, compilation disabled…
            raise StepError(f"does not compile as step{_PARAMETERS} -> None: {_first_line(exc)}") from None
        super().__init__(_guarded(dispatcher), dispatcher)


def _guarded(step):
    @njit(nogil=True)
    def guarded(params, state, t, ry, rv, ra, rj, y, v, a, pa, pb, out):
        try:
            step(params, state, t, ry, rv, ra, rj, y, v, a, pa, pb, out)
        except Exception:
            return False
        return True

    return guarded


_PARAMETERS = "(params, state, t, y_d, v_d, a_d, j_d, y, v, a, pa, pb, out)"


def _first_line(exc: Exception) -> str:
    """The informative line of a numba error (its first line only names the compiler stage)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    for i, line in enumerate(lines):
        if not line.startswith(("Failed in ", "During: ", "File ")):
            if line.endswith(":") and i + 1 < len(lines):  # "…found for signature:" then the signature
                line = f"{line} {lines[i + 1].lstrip('>').strip()}"
            return f"{type(exc).__name__}: {line}"
    return type(exc).__name__


@njit(cache=True, nogil=True)
def no_step(params, state, t, ry, rv, ra, rj, y, v, a, pa, pb, out):
    """The step passed with a built-in controller: never called (the kernel's own laws run)."""
    return True


NO_STEP = KernelStep(no_step)


def no_controller() -> tuple:
    """The kernel's third-party controller argument for a run of a built-in controller."""
    return (NO_STEP, np.zeros(0), np.zeros(0))
