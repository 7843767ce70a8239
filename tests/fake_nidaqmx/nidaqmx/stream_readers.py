"""``nidaqmx.stream_readers``: the one reader pneumo uses."""

from nidaqmx import _bench_of


class AnalogMultiChannelReader:
    def __init__(self, task_in_stream):
        self._task = task_in_stream._task
        self.verify_array_shape = True

    def read_one_sample(self, data, timeout=10):
        values = _bench_of().read(self._task._handle, timeout)
        if len(data) < len(values):
            raise _bench_of().error("The array is too small for the samples (stand-in).", -200229)
        data[: len(values)] = values
