"""``nidaqmx.errors`` as the real package shapes it: ``Error`` is the base of ``DaqError``
(raised by DAQmx calls, with ``error_code``; the message ends with the status code as the real
class adds it) and ``DaqNotFoundError`` (no NI-DAQmx driver)."""


class Error(Exception):
    pass


class DaqNotFoundError(Error):
    pass


class DaqFunctionNotSupportedError(Error):
    pass


class DaqError(Error):
    def __init__(self, message, error_code, task_name=""):
        self._error_code = int(error_code)
        if task_name:
            message = f"{message}\n\nTask Name: {task_name}"
        if str(self._error_code) not in message:
            message = f"{message}\n\nStatus Code: {self._error_code}"
        super().__init__(message)

    @property
    def error_code(self):
        return self._error_code


class DaqWarning(Warning):
    def __init__(self, message, error_code):
        super().__init__(f"\nWarning {error_code} occurred.\n\n{message}")
        self._error_code = int(error_code)

    @property
    def error_code(self):
        return self._error_code
