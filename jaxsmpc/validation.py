"""The one validation helper of the package's frozen config dataclasses.

Configs check themselves in ``__post_init__``, before anything is traced or compiled, with
``need = field_checker(self)`` and one ``need(ok, field, rule)`` per field: a failed check raises a
`ValueError` that names the class, the field, its value and the allowed range.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any


def field_checker(obj: Any) -> Callable[[bool, str, str], None]:
    """``need(ok, field, rule)`` for ``obj``: raises ValueError("Cls.field = value is out of range:
    must be rule") unless ``ok``."""
    name = type(obj).__name__

    def need(ok: bool, field: str, rule: str) -> None:
        if not ok:
            raise ValueError(f"{name}.{field} = {getattr(obj, field)!r} is out of range: must be {rule}")

    return need


def is_finite_number(v: Any) -> bool:
    """A real, finite int or float that is not a bool (True is an int in Python)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))
