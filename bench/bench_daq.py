"""Per-tick driver cost of the NI-DAQmx path: the stream reader/writer the backend uses against the
baseline ``Task.read()`` / ``Task.write()``, both in the real ``nidaqmx`` package, in the same run.

No board is needed: real ``nidaqmx.Task`` objects are built on a counting stand-in for the
package's driver interpreter (the layer that calls the C library), so what is measured is the
Python the package runs per tick and the number of driver calls it makes; the C calls themselves
cost nothing here. On a board each driver call adds its own time, which makes the call count the
number that matters most.

    python bench/bench_daq.py [--ticks 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import Counter

import numpy as np

INPUTS = ["Dev1/ai0", "Dev1/ai1", "Dev1/ai2"]
OUTPUTS = ["Dev1/ao0", "Dev1/ao1", "Dev1/ao2", "Dev1/ao3"]


class CountingInterpreter:
    """Answers what ``Task.read``/``write`` and the stream reader/writer ask the driver for, and
    counts every call. Attribute ids are NI-DAQmx's (NIDAQmx.h)."""

    def __init__(self):
        from nidaqmx.constants import ChannelType, UsageTypeAI, UsageTypeAO

        self.calls: Counter = Counter()
        self._chan_type = {"ai": ChannelType.ANALOG_INPUT.value, "ao": ChannelType.ANALOG_OUTPUT.value}
        self._usage_ai = UsageTypeAI.VOLTAGE.value
        self._usage_ao = UsageTypeAO.VOLTAGE.value

    def _count(self, name):
        self.calls[name] += 1

    @staticmethod
    def kind(handle):
        return "ai" if handle == 1 else "ao"

    def get_task_attribute_string(self, handle, attribute):
        self._count("get_task_attribute_string")
        return f"task{handle}"

    def get_task_attribute_uint32(self, handle, attribute):
        self._count("get_task_attribute_uint32")
        return 3 if self.kind(handle) == "ai" else 4

    def get_read_attribute_string(self, handle, attribute):
        self._count("get_read_attribute_string")
        return ", ".join(INPUTS)

    def get_write_attribute_string(self, handle, attribute):
        self._count("get_write_attribute_string")
        return ", ".join(OUTPUTS)

    def get_read_attribute_uint32(self, handle, attribute):
        self._count("get_read_attribute_uint32")
        return 3 if attribute == 0x217B else 1  # DAQmx_Read_NumChans

    def get_write_attribute_uint32(self, handle, attribute):
        self._count("get_write_attribute_uint32")
        return 4

    def get_timing_attribute_int32(self, handle, attribute):
        self._count("get_timing_attribute_int32")
        from nidaqmx.constants import SampleTimingType

        return SampleTimingType.ON_DEMAND.value

    def get_chan_attribute_int32(self, handle, channel, attribute):
        self._count("get_chan_attribute_int32")
        if attribute == 0x187F:  # DAQmx_ChanType
            return self._chan_type[self.kind(handle)]
        return self._usage_ai if self.kind(handle) == "ai" else self._usage_ao

    def get_task_attribute_string_array(self, handle, attribute):  # pragma: no cover - older paths
        self._count("get_task_attribute_string_array")
        return INPUTS if self.kind(handle) == "ai" else OUTPUTS

    def read_analog_f64(self, handle, num_samps_per_chan, timeout, fill_mode, data):
        self._count("read_analog_f64")
        data[...] = 1.0
        return data, 1

    def write_analog_f64(self, handle, num_samps_per_chan, auto_start, timeout, data_layout, data):
        self._count("write_analog_f64")
        return 1

    def __getattr__(self, name):
        raise AttributeError(f"the counting interpreter does not answer {name}: extend it")


def real_task(handle: int, interpreter):
    """A real ``nidaqmx.Task`` on the counting interpreter (no driver is loaded)."""
    from nidaqmx import Task

    task = Task.__new__(Task)
    task._handle = handle
    task._interpreter = interpreter
    task._close_on_exit = False
    task._grpc_options = None
    task._initialize(handle, interpreter)
    return task


def per_tick(step, ticks: int) -> float:
    start = time.perf_counter()
    for _ in range(ticks):
        step()
    return (time.perf_counter() - start) / ticks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()

    from nidaqmx.stream_readers import AnalogMultiChannelReader
    from nidaqmx.stream_writers import AnalogMultiChannelWriter

    interpreter = CountingInterpreter()
    ai, ao = real_task(1, interpreter), real_task(2, interpreter)
    reader = AnalogMultiChannelReader(ai.in_stream)
    writer = AnalogMultiChannelWriter(ao.out_stream, auto_start=False)
    # As the backend does: the buffers' shapes are fixed and checked once, not on every tick.
    reader.verify_array_shape = writer.verify_array_shape = False
    buffer_in, buffer_out = np.zeros(3), np.zeros(4)
    command = [1.0, 2.0, 3.0, 4.0]

    def baseline_tick():
        pa, pb, y = ai.read(timeout=1.0)
        ao.write(command, auto_start=False, timeout=1.0)

    def stream_tick():
        reader.read_one_sample(buffer_in, timeout=1.0)
        pa, pb, y = buffer_in.tolist()
        buffer_out[0], buffer_out[1], buffer_out[2], buffer_out[3] = command
        writer.write_one_sample(buffer_out, timeout=1.0)

    counts = {}
    for name, step in (("Task.read/write", baseline_tick), ("stream reader/writer", stream_tick)):
        interpreter.calls.clear()
        step()
        counts[name] = sum(interpreter.calls.values()), dict(interpreter.calls)

    times = {"Task.read/write": [], "stream reader/writer": []}
    for _ in range(args.repeat):  # interleaved, so both see the same machine load
        times["Task.read/write"].append(per_tick(baseline_tick, args.ticks))
        times["stream reader/writer"].append(per_tick(stream_tick, args.ticks))
    base = statistics.median(times["Task.read/write"])
    print(f"per tick (read 3 inputs + write 4 outputs), median of {args.repeat} x {args.ticks} ticks")
    for name, samples in times.items():
        median = statistics.median(samples)
        total, detail = counts[name]
        print(f"  {name:<22} {median * 1e6:7.2f} us   ratio {median / base:5.3f}   driver calls {total}: {detail}")


if __name__ == "__main__":
    main()
