"""``nidaqmx.system.Device``: the device properties pneumo checks before a run."""

from nidaqmx import _bench_of
from nidaqmx.constants import AcquisitionType, ProductCategory


class _PhysicalChannels:
    def __init__(self, names):
        self.channel_names = list(names)


class Device:
    def __init__(self, name):
        self._name = name

    @property
    def name(self):
        return self._name

    def _spec(self):
        return _bench_of().device(self._name)

    @property
    def product_category(self):
        return ProductCategory[self._spec().product_category]

    @property
    def compact_daq_chassis_device(self):
        spec = self._spec()
        if spec.chassis is None:
            raise _bench_of().error("Specified property is not supported by the device or is not applicable to the task.",
                                    -200197)
        return Device(spec.chassis)

    @property
    def ai_physical_chans(self):
        return _PhysicalChannels(self._spec().ai_channels)

    @property
    def ao_physical_chans(self):
        return _PhysicalChannels(self._spec().ao_channels)

    @property
    def ai_samp_modes(self):
        modes = [AcquisitionType.FINITE, AcquisitionType.CONTINUOUS]
        return modes + ([AcquisitionType.HW_TIMED_SINGLE_POINT] if self._spec().hwtsp else [])

    @property
    def ao_samp_modes(self):
        return self.ai_samp_modes
