"""Object categories: families of task instances described by parameters in a YAML file.

The built-in file is ``sim_dart/objects.yaml``; ``--objects FILE`` replaces it with a user's own in
the same format. A category's ``task`` (default ``peg_hole``) says which simulated task
(``sim_dart.tasks``) reads its instances; that task parses and validates them. ``sim_dart.catalog`` reads a
file, with ``yaml.safe_load``, and validates every category, whatever task runs; any problem is an
``ObjectsError`` with a one-line message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from kpam2_data.registry import register

BUILTIN_OBJECTS = Path(__file__).with_name("objects.yaml")
SPLITS = ("train", "heldout")
DEFAULT_TASK = "peg_hole"


class ObjectsError(ValueError):
    pass


@dataclass(frozen=True)
class Instance:
    category: str
    instance_id: str
    geometry: dict  # derived sizes (peg-hole: peg_* and hole_* cross-section, peg_length, depth, chamfer, fixture_size)
    friction: float
    density: float
    perceive_peg: bool  # the tool is detected by the camera (false: pre-fixed in the hand with a known pose)
    split: str = "train"
    params: dict = field(default_factory=dict)  # the instance's entry as written in the file

    def as_metadata(self) -> dict:
        return {"category": self.category, "instance_id": self.instance_id, "split": self.split,
                "friction": self.friction, "density": self.density, "perceive_peg": self.perceive_peg,
                **{k: v for k, v in self.geometry.items()}}


def positive(where: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or value != value:
        raise ObjectsError(f"{where}: '{name}' must be a positive number in metres, got {value!r}")
    return float(value)


def instance_entries(where: str, cat: dict):
    """``(iwhere, entry, split)`` for each instance of a category, with the checks every task shares:
    an ``id`` string, unique, and a known ``split``."""
    seen = set()
    for i, entry in enumerate(cat["instances"]):
        if not isinstance(entry, dict) or not isinstance(entry.get("id"), str):
            raise ObjectsError(f"{where}: instance #{i} needs an 'id' string")
        iwhere = f"{where}, instance '{entry['id']}'"
        if entry["id"] in seen:
            raise ObjectsError(f"{iwhere}: duplicate id")
        seen.add(entry["id"])
        split = entry.get("split", "train")
        if split not in SPLITS:
            raise ObjectsError(f"{iwhere}: 'split' must be one of {', '.join(SPLITS)}")
        yield iwhere, entry, split


#: task name -> parser(where, category name, category dict) -> instances; registered by sim_dart.tasks.
CategoryParser = Callable[[str, str, dict], list[Instance]]
PARSERS: dict[str, CategoryParser] = {}


def register_category_parser(task: str):
    def wrap(parse: CategoryParser) -> CategoryParser:
        register(PARSERS, task, parse, "category parser of task")
        return parse

    return wrap
