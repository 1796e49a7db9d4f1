"""Job kinds. Each module provides a `Task`; register it in `TASKS` under its kind."""

from __future__ import annotations

import importlib

from app.core.errors import InputError
from app.jobs.base import Task

# kind -> module path holding `TASK`; imported lazily so the web process loads only what it runs.
TASKS: dict[str, str] = {
    "autolabel": "app.jobs.tasks.autolabel",
    "detect": "app.jobs.tasks.detect",
    "export": "app.jobs.tasks.export",
    "train": "app.jobs.tasks.train",
    "evaluate": "app.jobs.tasks.evaluate",
}


def get_task(kind: str) -> Task:
    module_path = TASKS.get(str(kind))
    if module_path is None:
        available = ", ".join(sorted(TASKS))
        raise InputError(
            f"job kind {kind!r} is not available in this build; use one of {available}", field="kind"
        )
    return importlib.import_module(module_path).TASK  # type: ignore[no-any-return]
