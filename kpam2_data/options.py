"""``KEY=VALUE`` command-line options (``--agent-option``, ``--option``), values read as YAML scalars
through ``yaml.safe_load`` (``6`` is an int, ``0.5`` a float, ``[64, 128]`` a list, ``true`` a bool)."""

from __future__ import annotations


def parse_key_value(text: str, flag: str):
    """``(key, value)``; raises ``ValueError`` with a one-line message naming ``flag``."""
    import yaml

    if "=" not in text:
        raise ValueError(f"{flag} '{text}' is not KEY=VALUE")
    key, value = text.split("=", 1)
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError:
        raise ValueError(f"{flag} '{text}': cannot read the value") from None
