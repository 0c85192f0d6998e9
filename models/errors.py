"""Heron's error family: every error Heron raises on purpose is a :class:`HeronError`.

Its message names what is wrong and where (the file, field or PV), so that a command prints it as one
line and the daemon shows it in MSG; anything else that escapes is a defect and keeps its traceback.
Each floor derives its own: :class:`ModelError` here, the service's configuration, machine, store,
access and start errors beside the code that raises them. Control flow (an operator's STOP or ABORT
reaching a wait) is signalled by exceptions outside the family, since it is not an error.
"""


class HeronError(Exception):
    """An error Heron raises on purpose; the message names what is wrong and where."""


class ModelError(HeronError):
    """A model, a model file or a machine plugin that cannot be used."""
