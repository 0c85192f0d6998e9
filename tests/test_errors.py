"""Heron's exceptions form one family: each is a HeronError (or a declared control-flow signal), and no two
share a name."""

import importlib
import inspect
import pkgutil

from models.errors import HeronError
from service.cancel import Cancelled
from service.daemon.run import Stopped

SIGNALS = {Cancelled, Stopped}  # an operator's STOP or ABORT reaching a wait: control flow, not an error


def heron_exceptions() -> set[type[BaseException]]:
    found = set()
    for package in ("models", "service", "ioc_sim"):
        for info in pkgutil.walk_packages(importlib.import_module(package).__path__, f"{package}."):
            if info.name.endswith("__main__"):
                continue
            module = importlib.import_module(info.name)
            found |= {c for _, c in inspect.getmembers(module, inspect.isclass)
                      if issubclass(c, BaseException) and c.__module__.split(".")[0] == package}
    return found


def test_every_exception_heron_declares_is_a_heron_error_or_a_signal():
    exceptions = heron_exceptions()
    assert len(exceptions) >= 15  # the walk found them: config, machine, store, access, models, start
    assert {c.__name__ for c in exceptions if not issubclass(c, HeronError) and c not in SIGNALS} == set()
    assert not any(issubclass(s, HeronError) for s in SIGNALS)  # `except HeronError` never swallows an ABORT


def test_no_two_exceptions_share_a_name():
    names = sorted(c.__name__ for c in heron_exceptions())
    assert [n for n in names if names.count(n) > 1] == []

