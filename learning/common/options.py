"""``NAME=VALUE`` settings from a command line: split, and their values read."""

from collections.abc import Iterable


def split_assignments(items: Iterable[str], option: str) -> dict[str, str]:
    """``["w_speed=8", "sampler=dpm"]`` -> ``{"w_speed": "8", "sampler": "dpm"}``.

    An item without a name, an ``=`` or a value is a ValueError naming
    ``option`` and the item; a later item overrides an earlier one of its name.
    """
    values = {}
    for item in items:
        name, sep, value = item.strip().partition("=")
        if not (sep and name and value):
            raise ValueError(f"{option} takes NAME=VALUE, got {item!r}")
        values[name] = value
    return values


def read_value(text: str) -> bool | int | float | str:
    """``"3"`` -> 3, ``"0.5"`` -> 0.5, ``"true"``/``"false"`` (any case) -> a
    bool, anything else -> the text itself."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def read_assignments(
    items: Iterable[str], option: str
) -> dict[str, bool | int | float | str]:
    """:func:`split_assignments` with each value read by :func:`read_value`."""
    return {
        name: read_value(value)
        for name, value in split_assignments(items, option).items()
    }
