"""``nidaqmx.stream_writers``: the one writer pneumo uses (``auto_start`` unset means True)."""

from nidaqmx import _bench_of


class AnalogMultiChannelWriter:
    def __init__(self, task_out_stream, auto_start=None):
        self._task = task_out_stream._task
        self.verify_array_shape = True
        self.auto_start = True if auto_start is None else auto_start

    def write_one_sample(self, data, timeout=10):
        return _bench_of().write(self._task._handle, list(data), self.auto_start, timeout)
