"""What every service of the virtual Pepper shares: the ``naoqi`` method decorator,
calls that end later (``Action``), NAOqi-like errors, argument checks, and the
ALModule / ALExtractor methods every module has.

Every call goes to the journal; calls that take time on a robot return a
``qi.Future`` set by the robot's clock, so that no libqi thread sleeps and a
long ``say`` never delays ``ALMemory``. Errors are failed futures whose text
reads like NAOqi's (``ALMemory::getData\\n\\tData value "X" does not exist``).

Only the public methods of the service classes are NAOqi methods: libqi binds
every callable attribute, even ``_private`` ones, so the logic lives on
``Robot`` and its parts, not on the service classes.

NAOqi documents these base methods in "ALModule API"
(http://doc.aldebaran.com/2-5/naoqi/core/almodule-api.html, ``ping``,
``version``) and "ALExtractor API"
(http://doc.aldebaran.com/2-5/naoqi/core/alextractor-api.html,
``subscribe(name)``, ``subscribe(name, period, precision)``, ``unsubscribe``,
``getSubscribersInfo``, ``getCurrentPeriod``): an extractor works only while
it has subscribers, and a subscription outlives the client that made it.
"""

from __future__ import annotations

import functools
import threading
import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import qi

if TYPE_CHECKING:
    from ..clock import Timer
    from .robot import Robot

__all__ = [
    "NAOQI_VERSION",
    "Action",
    "Extractor",
    "NaoqiError",
    "Service",
    "as_flag",
    "as_number",
    "as_text",
    "as_texts",
    "failed",
    "naoqi",
]

NAOQI_VERSION = "2.5.5.5"


class NaoqiError(Exception):
    """Raised by a service method: returned to the client as a failed future."""


def failed(message: str) -> qi.Future:
    promise = qi.Promise()
    promise.setError(message)
    return promise.future()


class Action:
    """A call that ends later: its ``qi.Future``, set once by ``resolve`` or ``fail``."""

    def __init__(self) -> None:
        self._promise = qi.Promise()
        self._lock = threading.Lock()
        self._done = False
        self._callbacks: list[Callable[[str | None], object]] = []
        self.timer: Timer | None = None

    def future(self) -> qi.Future:
        return self._promise.future()

    @property
    def done(self) -> bool:
        return self._done

    def then(self, callback: Callable[[str | None], object]) -> None:
        """``callback(error_or_None)`` once the action is over (at once if it is)."""
        with self._lock:
            if not self._done:
                self._callbacks.append(callback)
                return
        callback(None)

    def resolve(self, value: Any = None) -> bool:
        return self._finish(value, None)

    def fail(self, message: str) -> bool:
        return self._finish(None, message)

    def _finish(self, value: Any, error: str | None) -> bool:
        with self._lock:
            if self._done:
                return False
            self._done = True
            callbacks, self._callbacks = self._callbacks, []
        if self.timer is not None:
            self.timer.cancel()
        for callback in callbacks:
            callback(error)
        if error is None:
            self._promise.setValue(value)
        else:
            self._promise.setError(error)
        return True


def _arity(signature: str) -> int:
    """The number of top-level types in a qi signature body (``"s[s]b"`` is 3)."""
    depth = count = 0
    for char in signature:
        if char in "[{(<":
            if depth == 0:
                count += 1
            depth += 1
        elif char in "]})>":
            depth -= 1
        elif depth == 0:
            count += 1
    return count


def naoqi(returns: str = "v", params: str = "", name: str | None = None) -> Callable[[Callable], Callable]:
    """Make a method a NAOqi method: qi signature ``name::(params)`` returning ``returns``, journaled.

    The method may return a value, an ``Action`` (its future is what the
    client waits for) or raise ``NaoqiError`` (a failed future with text
    ``Service::method\\n\\t<message>``).
    """

    def decorate(function: Callable) -> Callable:
        method = name or function.__name__
        wanted = function.__code__.co_argcount - 1
        if _arity(params) != wanted:
            raise TypeError(f"{function.__qualname__}: signature ({params}) does not fit {wanted} arguments")

        @functools.wraps(function)
        def wrapper(self: Service, *args: Any) -> Any:
            robot = self._robot
            service = self._service
            call = robot.journal.record(service, method, args)
            try:
                result = function(self, *args)
            except NaoqiError as exc:
                message = f"{service}::{method}\n\t{exc}"
                robot.journal.finish(call, message)
                return failed(message)
            except Exception as exc:  # a bug of the virtual Pepper: say so, loudly
                traceback.print_exc()
                message = f"{service}::{method}\n\tvirtual Pepper internal error: {exc!r}"
                robot.journal.finish(call, message)
                return failed(message)
            if isinstance(result, Action):
                result.then(lambda error: robot.journal.finish(call, error))
                return result.future()
            robot.journal.finish(call)
            return result

        del wrapper.__wrapped__  # libqi must see (self, *args), not the original arguments
        # libqi reads these to register the method under NAOqi's name and signature.
        setattr(wrapper, "__qi_name__", method)  # noqa: B010
        setattr(wrapper, "__qi_signature__", f"({params})")  # noqa: B010
        setattr(wrapper, "__qi_return_signature__", returns)  # noqa: B010
        return wrapper

    return decorate


# --- argument checks (libqi converts little for Python services) ---------------------


def as_text(value: Any, what: str) -> str:
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if not isinstance(value, str):
        raise NaoqiError(f"{what} must be a string, got {type(value).__name__} {value!r}")
    return value


def as_texts(value: Any, what: str) -> list[str]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise NaoqiError(f"{what} must be a list of strings, got {value!r}")
    return [as_text(v, what + " item") for v in value]


def as_number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise NaoqiError(f"{what} must be a number, got {value!r}")
    return float(value)


def as_flag(value: Any, what: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return bool(value)
    raise NaoqiError(f"{what} must be a boolean, got {value!r}")


class Service:
    """Base of every service: the ALModule methods every NAOqi module has."""

    _service = "ALModule"

    def __init__(self, robot: Robot) -> None:
        self._robot = robot

    @naoqi("b")
    def ping(self) -> bool:
        return True

    @naoqi("s")
    def version(self) -> str:
        return NAOQI_VERSION


class Extractor(Service):
    """ALExtractor's subscribe / unsubscribe; subscribers survive their client, as on a robot."""

    @naoqi("v", "s")
    def subscribe(self, name: Any) -> None:
        with self._robot.lock:
            self._robot.extractors[self._service][as_text(name, "name")] = [30.0, 0.0]

    @naoqi("v", "sif", name="subscribe")
    def subscribe_period(self, name: Any, period: Any, precision: Any) -> None:
        entry = [as_number(period, "period"), as_number(precision, "precision")]
        with self._robot.lock:
            self._robot.extractors[self._service][as_text(name, "name")] = entry

    @naoqi("v", "s")
    def unsubscribe(self, name: Any) -> None:
        with self._robot.lock:
            self._robot.extractors[self._service].pop(as_text(name, "name"), None)

    @naoqi("m")
    def getSubscribersInfo(self) -> list[list[Any]]:
        with self._robot.lock:
            return [[name, p, q] for name, (p, q) in self._robot.extractors[self._service].items()]

    @naoqi("i")
    def getCurrentPeriod(self) -> int:
        with self._robot.lock:
            periods = [p for p, _q in self._robot.extractors[self._service].values()]
        return int(min(periods, default=0))
