"""Reading an objects file: every category of ``sim_dart/objects.yaml`` (or a user's own file in the same
format, ``--objects FILE``) parsed by its task's registered parser into ``sim_dart.objects.Instance``s.

Here rather than in ``sim_dart.objects``: reading needs every task's parser registered, and the tasks
import ``sim_dart.objects`` for the instance type, so this module sits above both.
"""

from __future__ import annotations

from pathlib import Path

import yaml

import sim_dart.tasks  # noqa: F401  (registers the tasks' category parsers)
from sim_dart.objects import BUILTIN_OBJECTS, DEFAULT_TASK, PARSERS, Instance, ObjectsError


def load_all_categories(path: str | Path | None = None) -> dict[str, dict[str, list[Instance]]]:
    """Every category of the file, validated: task -> category -> instances."""
    path = Path(path) if path is not None else BUILTIN_OBJECTS
    try:
        text = path.read_text()
    except OSError as err:
        raise ObjectsError(f"cannot read objects file {path}: {err.strerror or err}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ObjectsError(f"objects file {path} is not valid YAML: {str(err).splitlines()[0]}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("categories"), dict) or not doc["categories"]:
        raise ObjectsError(f"objects file {path} needs a non-empty 'categories' mapping")
    by_task: dict[str, dict[str, list[Instance]]] = {}
    for name, cat in doc["categories"].items():
        where = f"{path.name}: category '{name}'"
        if not isinstance(cat, dict) or not isinstance(cat.get("instances"), list) or not cat["instances"]:
            raise ObjectsError(f"{where} needs a non-empty 'instances' list")
        task = cat.get("task", DEFAULT_TASK)
        if task not in PARSERS:
            raise ObjectsError(f"{where}: unknown task {task!r} (known: {', '.join(sorted(PARSERS))})")
        by_task.setdefault(task, {})[name] = PARSERS[task](where, name, cat)
    return by_task


def load_categories(path: str | Path | None = None, task: str = DEFAULT_TASK) -> dict[str, list[Instance]]:
    """The categories of one task (all categories of the file are validated)."""
    return load_all_categories(path).get(task, {})
