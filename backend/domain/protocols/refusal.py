"""Refusing a session at ``create_run`` as a *parameter* error, so callers answer 422 rather than 500.

Some checks need the patient record (is there a maximal work rate? does the stored VO2 model give a controller
with a vector margin >= 0.5?), which only ``create_run`` sees.  We raise a pydantic ``ValidationError`` (a
``ValueError``) located at the parameter that would fix it: the API's validation handler then answers 422 with
``loc = ["body", "params", <param>]`` and ``rehabloop simulate`` prints ``error: param <param>: <message>``.
"""

from __future__ import annotations

from typing import NoReturn

from pydantic_core import PydanticCustomError, ValidationError


def refuse(protocol_id: str, param: str, message: str) -> NoReturn:
    """Raise a ``ValidationError`` for ``param`` with ``message`` (shown to the user as it is)."""
    raise ValidationError.from_exception_data(
        protocol_id,
        [
            {
                "type": PydanticCustomError("protocol_refused", "{reason}", {"reason": message}),
                "loc": (param,),
                "input": None,
            }
        ],
    )
