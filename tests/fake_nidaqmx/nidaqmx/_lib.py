"""``nidaqmx._lib``: the package's loader of the NI-DAQmx C library. The stand-in's library has
the real-time functions pneumo calls directly, with the C signatures (status codes returned)."""

from nidaqmx import _bench_of, rig
from nidaqmx.errors import DaqError, DaqFunctionNotSupportedError, DaqNotFoundError


class _Library:
    def DAQmxWaitForNextSampleClock(self, task_handle, timeout, is_late):
        try:
            status, late = _bench_of().wait_for_next_sample_clock(task_handle, float(getattr(timeout, "value", timeout)))
        except DaqError as exc:
            return exc.error_code
        is_late._obj.value = int(late)
        return status

    def DAQmxSetRealTimeConvLateErrorsToWarnings(self, task_handle, data):
        try:
            _bench_of().set_late_errors_to_warnings(task_handle, bool(getattr(data, "value", data)))
        except DaqError as exc:
            return exc.error_code
        return 0

    def DAQmxGetErrorString(self, error_code, buffer, size):
        text = b"stand-in error string"
        buffer.value = text[: int(getattr(size, "value", size)) - 1]
        return 0


class _LibraryWithoutRealTime:
    """A driver library without the DAQmx real-time functions, as the package reports it."""

    def __getattr__(self, function):
        raise DaqFunctionNotSupportedError(f"The NI-DAQmx function \"{function}\" is not supported in this version of "
                                           "NI-DAQmx. Visit ni.com/downloads to upgrade.")


class DaqLibImporter:
    @property
    def windll(self):
        if not rig.__dict__.get("driver", True):
            raise DaqNotFoundError("Could not find an installation of NI-DAQmx.")
        return _Library() if _bench_of().wfnsc else _LibraryWithoutRealTime()

    cdll = windll


lib_importer = DaqLibImporter()
