"""``nidaqmx.errors`` as the real package shapes it: ``Error`` is the base of ``DaqError``
(raised by DAQmx calls, with ``error_code``) and ``DaqNotFoundError`` (no NI-DAQmx driver)."""


class Error(Exception):
    pass


class DaqNotFoundError(Error):
    pass


class DaqError(Error):
    def __init__(self, message, error_code, task_name=""):
        if task_name:
            message = f"{message}\n\nTask Name: {task_name}"
        super().__init__(message)
        self._error_code = int(error_code)

    @property
    def error_code(self):
        return self._error_code
