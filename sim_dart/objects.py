"""Object categories: families of peg-hole instances described by parameters in a YAML file.

The built-in file is ``sim_dart/objects.yaml``; ``--objects FILE`` replaces it with a user's own in
the same format. Files are read with ``yaml.safe_load`` and validated; any problem is an
``ObjectsError`` with a one-line message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

BUILTIN_OBJECTS = Path(__file__).with_name("objects.yaml")
SHAPES = {"square": ("side",), "round": ("diameter",), "rect": ("x", "y")}
SPLITS = ("train", "heldout")


class ObjectsError(ValueError):
    pass


@dataclass(frozen=True)
class Instance:
    category: str
    instance_id: str
    geometry: dict  # derived sizes: peg_* and hole_* cross-section, peg_length, depth, chamfer, fixture_size
    friction: float
    density: float
    perceive_peg: bool
    split: str = "train"
    params: dict = field(default_factory=dict)  # the instance's entry as written in the file

    def as_metadata(self) -> dict:
        return {"category": self.category, "instance_id": self.instance_id, "split": self.split,
                "friction": self.friction, "density": self.density, "perceive_peg": self.perceive_peg,
                **{k: v for k, v in self.geometry.items()}}


def _positive(where: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or value != value:
        raise ObjectsError(f"{where}: '{name}' must be a positive number in metres, got {value!r}")
    return float(value)


def _derive(where: str, shape: str, entry: dict, clearance: float, chamfer: float) -> dict:
    length = _positive(where, "length", entry.get("length"))
    depth = _positive(where, "depth", entry.get("depth"))
    if depth >= length - 0.01:
        raise ObjectsError(f"{where}: the peg (length {length}) must stick out at least 10 mm beyond the hole depth {depth}")
    if shape == "round":
        d = _positive(where, "diameter", entry.get("diameter"))
        geometry = {"peg_d": d, "hole_d": d + clearance}
        span = d
    else:
        if shape == "square":
            x = y = _positive(where, "side", entry.get("side"))
        else:
            x, y = _positive(where, "x", entry.get("x")), _positive(where, "y", entry.get("y"))
        geometry = {"peg_x": x, "peg_y": y, "hole_x": x + clearance, "hole_y": y + clearance}
        span = max(x, y)
    geometry.update(shape=shape, peg_length=length, depth=depth, clearance=clearance, chamfer=chamfer,
                    fixture_size=span + 2 * chamfer + 0.12)  # a plate that reaches 6 cm past the rim: the search starts on it
    return geometry


def load_categories(path: str | Path | None = None) -> dict[str, list[Instance]]:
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
    categories: dict[str, list[Instance]] = {}
    for name, cat in doc["categories"].items():
        where = f"{path.name}: category '{name}'"
        if not isinstance(cat, dict) or not isinstance(cat.get("instances"), list) or not cat["instances"]:
            raise ObjectsError(f"{where} needs a non-empty 'instances' list")
        friction = _positive(where, "friction", cat.get("friction", 0.4))
        density = _positive(where, "density", cat.get("density", 1200.0))
        clearance = float(cat.get("clearance", 0.0))
        if clearance < 0:
            raise ObjectsError(f"{where}: 'clearance' must not be negative")
        instances, seen = [], set()
        for i, entry in enumerate(cat["instances"]):
            if not isinstance(entry, dict) or not isinstance(entry.get("id"), str):
                raise ObjectsError(f"{where}: instance #{i} needs an 'id' string")
            iwhere = f"{where}, instance '{entry['id']}'"
            if entry["id"] in seen:
                raise ObjectsError(f"{iwhere}: duplicate id")
            seen.add(entry["id"])
            shape = entry.get("shape")
            if shape not in SHAPES:
                raise ObjectsError(f"{iwhere}: 'shape' must be one of {', '.join(SHAPES)}, got {shape!r}")
            chamfer = float(entry.get("chamfer", cat.get("chamfer", 0.0)))
            if chamfer < 0:
                raise ObjectsError(f"{iwhere}: 'chamfer' must not be negative")
            split = entry.get("split", "train")
            if split not in SPLITS:
                raise ObjectsError(f"{iwhere}: 'split' must be one of {', '.join(SPLITS)}")
            geometry = _derive(iwhere, shape, entry, float(entry.get("clearance", clearance)), chamfer)
            instances.append(Instance(name, entry["id"], geometry, friction, density,
                                      bool(cat.get("perceive_peg", True)), split, dict(entry)))
        categories[name] = instances
    return categories
